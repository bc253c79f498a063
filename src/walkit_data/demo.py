"""The demo: every stage, in order, on the small embedded default acquisition."""

from __future__ import annotations

import time
from collections.abc import Callable
from dataclasses import dataclass, field
from pathlib import Path
from typing import Any

from walkit_data.extras import installed
from walkit_data.protocols import shipped_protocol_path

DEMO_SUBJECTS = 4  # 4 circuits each (protocols/demo.toml): 16 trials
DEMO_TEST_SUBJECTS = (4,)
DEMO_VAL_SUBJECTS = (3,)
# A fixed amount of seeded training, sized so that the whole demo takes about 3 minutes on an idle
# 2-core machine: only the times change with the machine's load, never the figures.
DEMO_DECODER_EPOCHS = 8
# Below this validation macro-F1 the demo fails: a decoder that learned nothing is no success.
DEMO_MIN_VAL_F1 = 0.6


@dataclass
class DemoResult:
    """What the demo made: one line per stage, and where everything is."""

    out: Path
    stages: list[tuple[str, float, str]] = field(default_factory=list)  # name, seconds, summary
    problems: list[str] = field(default_factory=list)  # one line each: what was expected

    def record(self, name: str, seconds: float, summary: str) -> None:
        self.stages.append((name, seconds, summary))

    @property
    def ok(self) -> bool:
        """True when every stage succeeded and the decoder learned (see DEMO_MIN_VAL_F1)."""
        return not self.problems


def stage_problem(name: str, failed: int, total: int) -> str | None:
    """The line saying a stage lost trials, or None when it lost none."""
    if failed == 0:
        return None
    return f"{name}: {failed} of {total} trials failed (expected none on the embedded default)"


def decoder_problem(val_f1: float | None, epochs: int) -> str | None:
    """The line saying the decoder did not learn, or None when its validation F1 is enough."""
    if val_f1 is not None and val_f1 >= DEMO_MIN_VAL_F1:
        return None
    shown = "missing" if val_f1 is None else f"{val_f1:.3f}"
    return (
        f"decoder: validation macro-F1 {shown} after {epochs} epochs, expected at least "
        f"{DEMO_MIN_VAL_F1:.2f}"
    )


def run_demo(
    out: Path,
    *,
    seed: int = 0,
    jobs: int = 2,
    decoder_epochs: int = DEMO_DECODER_EPOCHS,
    show_progress: bool = True,
    say: Callable[[str, bool], None] = lambda line, ok: print(line),
) -> DemoResult:
    """Simulate, sync, label and QC, build the dataset and (with the decoder extra) train on it.

    Args:
        out: the demo folder (raw/, synced/, reports/, dataset/, results/ inside).
        seed: the acquisition seed.
        jobs: worker processes for the stages.
        decoder_epochs: epochs of the short decoder run (a fixed amount of work).
        show_progress: draw progress bars.
        say: where the one-line stage summaries go, with whether the stage met its goal.

    Returns:
        The stages run, their times and summaries.
    """
    from walkit_data.acquisition.simulate import simulate
    from walkit_data.dataset.build import build_balanced
    from walkit_data.dataset.options import BuildOptions
    from walkit_data.labelling.pipeline import label_qc
    from walkit_data.sync.pipeline import sync_acquisition

    result = DemoResult(out=out)

    def done(name: str, started: float, summary: str, problem: str | None = None) -> None:
        result.record(name, time.perf_counter() - started, summary)
        say(summary, problem is None)
        if problem is not None:
            result.problems.append(problem)

    raw, synced, reports, dataset = (out / name for name in ("raw", "synced", "reports", "dataset"))

    started = time.perf_counter()
    simulated = simulate(
        raw,
        subjects=DEMO_SUBJECTS,
        seed=seed,
        jobs=jobs,
        protocol_path=shipped_protocol_path("demo"),
        show_progress=show_progress,
    )
    done(
        "simulate",
        started,
        f"{len(simulated.written)} trials written, {len(simulated.skipped)} already there, "
        f"{len(simulated.failed)} failed -> {raw}",
        stage_problem(
            "simulate",
            len(simulated.failed),
            len(simulated.written) + len(simulated.skipped) + len(simulated.failed),
        ),
    )

    started = time.perf_counter()
    synced_summary = sync_acquisition(raw, synced, jobs=jobs, show_progress=show_progress)
    done(
        "sync",
        started,
        f"{synced_summary.ok} trials synced, {synced_summary.failed} failed -> {synced}",
        stage_problem("sync", synced_summary.failed, synced_summary.ok + synced_summary.failed),
    )

    started = time.perf_counter()
    qc = label_qc(synced, reports, jobs=jobs, show_progress=show_progress)
    verdicts = ", ".join(f"{name} {count}" for name, count in sorted(qc.verdicts.items()))
    done(
        "label-qc",
        started,
        f"{qc.trials} trials ({qc.failed} failed): {verdicts} -> {qc.index_html}",
        stage_problem("label-qc", qc.failed, qc.trials),
    )

    started = time.perf_counter()
    options = BuildOptions(
        seed=seed, test_subjects=DEMO_TEST_SUBJECTS, val_subjects=DEMO_VAL_SUBJECTS
    )
    built = build_balanced(synced, dataset, options=options, jobs=jobs, show_progress=show_progress)
    per_class = ", ".join(f"{name} {count}" for name, count in built.per_class.items())
    done(
        "build-balanced",
        started,
        f"{built.sequences} sequences, {built.frames} frames ({per_class}), "
        f"{len(built.failed)} trials failed -> {dataset}",
        stage_problem("build-balanced", len(built.failed), built.trials_ok + len(built.failed)),
    )

    if not installed("torch"):
        skipped = "skipped: install the decoder extra (pip install -e '.[decoder]')"
        done("decoder", time.perf_counter(), skipped)
        return result

    from walkit_data.decoder.demo import run_demo as run_decoder_demo

    started = time.perf_counter()
    figures: dict[str, Any] = run_decoder_demo(
        dataset, out / "results", epochs=decoder_epochs, show_progress=show_progress
    )
    shown = ", ".join(
        f"{key} {value:.3g}" if isinstance(value, float) else f"{key} {value}"
        for key, value in figures.items()
        if isinstance(value, int | float | str)
    )
    val_f1 = figures.get("val_f1")
    done(
        "decoder",
        started,
        f"{shown} -> {out / 'results'}",
        decoder_problem(val_f1 if isinstance(val_f1, float) else None, decoder_epochs),
    )
    return result
