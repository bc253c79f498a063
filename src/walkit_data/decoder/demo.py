"""The decoder's part of `walkit-data demo`: a short training, then every evaluation."""

from __future__ import annotations

from pathlib import Path
from typing import Any

from walkit_data.dataset.files import UNTRIMMED_DIR
from walkit_data.decoder.data import InputSpec
from walkit_data.decoder.evaluate import evaluate
from walkit_data.decoder.latency import bench_latency
from walkit_data.decoder.online import online
from walkit_data.decoder.runtime import BEST_FILE, CHECKPOINT_DIR
from walkit_data.decoder.train import TrainOptions, train


def run_demo(
    dataset: Path,
    out: Path,
    *,
    epochs: int,
    size: int = 48,
    max_trials: int | None = 1,
    threads: int = 2,
    show_progress: bool = True,
) -> dict[str, Any]:
    """Train the fast decoder briefly, evaluate it offline and online, and time it.

    Args:
        dataset: a dataset/ folder (the demo's small one).
        out: the results folder (metrics.json and plots).
        epochs: at most this many epochs (early stopping may end sooner): a fixed amount of
            seeded work, so the figures do not depend on what else the machine is doing.
        size: input side (small, for speed).
        max_trials: untrimmed trials decoded online (None: all).
        threads: torch CPU threads.
        show_progress: draw progress bars.

    Returns:
        Headline figures: validation/test macro-F1, online averages, latency p95.
    """
    options = TrainOptions(
        input=InputSpec(size=size),
        max_epochs=epochs,
        threads=threads,
    )
    summary = train(dataset, out, options, show_progress=show_progress)
    offline = evaluate(dataset, out, gradcam_max=100, threads=threads, show_progress=show_progress)[
        "offline"
    ]
    headline: dict[str, Any] = {
        "epochs": summary.epochs,
        "train_seconds": summary.train_seconds,
        "val_f1": offline.get("val", {}).get("f1"),
        "test_f1": offline.get("test", {}).get("f1"),
    }
    if (dataset / UNTRIMMED_DIR).is_dir():
        section = online(
            dataset, out, max_trials=max_trials, threads=1, show_progress=show_progress
        )
        headline["online"] = section["average"]
    latency = bench_latency(
        checkpoint=out / CHECKPOINT_DIR / BEST_FILE,
        iterations=100,
        warmup=10,
        resnet_iterations=3,
        threads=threads,
        out=out,
    )
    headline["latency_p95_ms"] = latency["path"]["p95_ms"]
    return headline
