"""Commands of the decoder stage: `walkit-data decoder train|evaluate|online|bench`.

torch is imported only when a command runs, so `walkit-data --help` works without the
`[decoder]` extra; without it the commands fail with one line naming the extra.
"""

from __future__ import annotations

import json
from enum import StrEnum
from pathlib import Path
from typing import Any

import typer
from rich.console import Console
from rich.markup import escape

from walkit_data.commands.options import Quiet
from walkit_data.stage_inputs import FolderKind, require_input


# Choices as enums: typer refuses a bad value before torch is imported. tests/decoder checks
# that they and the defaults below match decoder/'s (MODEL_NAMES, TrainOptions, InputSpec),
# which cannot be imported here without torch.
class ModelName(StrEnum):
    """The decoder architectures."""

    fast = "fast"
    resnet50 = "resnet50"


class InputName(StrEnum):
    """How a window of frames becomes an input: their sum or last minus first."""

    add = "add"
    dif = "dif"


class OptimizerName(StrEnum):
    """AdamW from scratch, or the study's SGD with Nesterov momentum."""

    adamw = "adamw"
    sgd = "sgd"


class ExportFormat(StrEnum):
    """Formats `decoder export` writes."""

    onnx = "onnx"


class FocusName(StrEnum):
    """Mask-guided training objectives (decoder/focus.py FOCUS_NAMES)."""

    none = "none"
    cam = "cam"


class SplitName(StrEnum):
    """The subject-wise splits (contracts.SPLITS)."""

    train = "train"
    val = "val"
    test = "test"


_console = Console()

decoder_app = typer.Typer(
    name="decoder",
    help="Train, evaluate (offline and online) and time the motion decoder on dataset/.",
    no_args_is_help=True,
)

_DATASET = typer.Argument(
    Path("dataset"),
    help="The dataset folder (walkit-data build-balanced).",
)
_OUT = typer.Option(Path("results"), "--out", "-o", help="Results folder (metrics.json, plots).")
_CHECKPOINT = typer.Option(
    None, "--checkpoint", help="Checkpoint to use (default: OUT/checkpoints/best.pt)."
)
_THREADS = typer.Option(2, "--threads", help="torch CPU threads.")
# A batch of one gains little from a second thread, and on a busy CPU two OpenMP threads spin
# (a 64x64 forward measured 129 ms with 2 threads beside another job, 4.4 ms with 1).
_ONLINE_THREADS = typer.Option(1, "--threads", help="torch CPU threads (1: steady when busy).")
_SYNCED = typer.Option(
    None,
    "--synced",
    help="synced/ folder whose index.parquet overrides trial speeds (default: info.json's).",
)
_VERIFY = typer.Option(
    True,
    "--verify/--no-verify",
    help="Check every dataset file read against manifest.json first (sizes, then sha256; "
    "hashes cached in OUT/cache) and refuse a changed dataset.",
)
_MODEL = typer.Option(ModelName.fast, "--model", help="The architecture.")
_INPUT = typer.Option(InputName.add, "--input", help="Window sum (add) or last minus first (dif).")
_OPTIMIZER = typer.Option(OptimizerName.adamw, "--optimizer", help="AdamW or SGD (Nesterov).")
_SPLIT = typer.Option(
    SplitName.test, "--split", help="'test', or 'val' to tune on untrimmed validation trials."
)
_BENCH_CHECKPOINT = typer.Option(
    None,
    "--checkpoint",
    help="Trained decoder to time (default: OUT/checkpoints/best.pt, else a fresh fast model).",
)

_FOCUS = typer.Option(
    FocusName.none,
    "--focus",
    help="Mask-guided objective: 'cam' supervises the class activation map with the human "
    "masks (soft Dice); 'none' trains on the labels alone.",
)
_ONLINE_ONNX = typer.Option(
    None,
    "--onnx",
    help="Run this ONNX export (decoder export) with onnxruntime instead of the checkpoint.",
)
_BENCH_ONNX = typer.Option(
    None, "--onnx", help="Also time the path with this ONNX export run by onnxruntime."
)
_EXPORT_FORMAT = typer.Option(ExportFormat.onnx, "--format", help="File format.")
_EXPORT_OUTPUT = typer.Option(
    None, "--output", help="The file to write (default: OUT/decoder.onnx)."
)


def _show(title: str, payload: Any) -> None:
    _console.print(f"[bold]{title}[/]")
    _console.print_json(json.dumps(payload, default=str))


@decoder_app.command("train")
def train_command(
    dataset: Path = _DATASET,
    out: Path = _OUT,
    model: ModelName = _MODEL,
    input_kind: InputName = _INPUT,
    crop: bool = typer.Option(True, "--crop/--no-crop", help="Crop to the reference ROI."),
    size: int = typer.Option(64, "--size", help="Input side in pixels (224 in the study)."),
    width: int = typer.Option(32, "--width", help="Channels of the fast model's first stage."),
    max_epochs: int = typer.Option(60, "--max-epochs", help="Stop after this many epochs."),
    max_minutes: float | None = typer.Option(
        None, "--max-minutes", help="Stop this run after about this many minutes."
    ),
    batch_size: int = typer.Option(64, "--batch-size"),
    lr: float = typer.Option(2e-3, "--lr", help="Initial learning rate."),
    optimizer: OptimizerName = _OPTIMIZER,
    patience: int = typer.Option(12, "--patience", help="Early stopping patience (epochs)."),
    no_augment: bool = typer.Option(False, "--no-augment", help="Train without augmentation."),
    colour_jitter: bool = typer.Option(
        True, "--colour-jitter/--no-colour-jitter", help="Random channel order and saturation."
    ),
    seed: int = typer.Option(0, "--seed", min=0),
    transitions: bool = typer.Option(
        True,
        "--transitions/--no-transitions",
        help="Also train on dataset/transitions/ (the frames around label changes).",
    ),
    focus: FocusName = _FOCUS,
    channels_last: bool = typer.Option(
        False, "--channels-last", help="NHWC memory format: faster on a CPU, other last bits."
    ),
    focus_weight: float = typer.Option(
        1.0, "--focus-weight", min=0.0, help="Weight of the focus term beside cross-entropy."
    ),
    threads: int = _THREADS,
    restart: bool = typer.Option(False, "--restart", help="Ignore an existing checkpoint."),
    verify: bool = _VERIFY,
    quiet: Quiet = False,
) -> None:
    """Train on the train split; checkpoint and early-stop on validation macro-F1; resumable."""
    from walkit_data.decoder.errors import require_torch

    require_torch()
    require_input(dataset, FolderKind.DATASET, stage="decoder train")
    from walkit_data.decoder.data import InputSpec
    from walkit_data.decoder.train import TrainOptions, train

    options = TrainOptions(
        model=model.value,
        width=width,
        input=InputSpec(kind=input_kind.value, crop=crop, size=size),
        max_epochs=max_epochs,
        max_minutes=max_minutes,
        batch_size=batch_size,
        lr=lr,
        optimizer=optimizer.value,
        patience=patience,
        augment=not no_augment,
        colour_jitter=colour_jitter,
        seed=seed,
        threads=threads,
        transitions=transitions,
        focus=focus.value,
        focus_weight=focus_weight,
        channels_last=channels_last,
    )
    summary = train(dataset, out, options, restart=restart, verify=verify, show_progress=not quiet)
    _console.print(
        f"trained {summary.epochs} epochs ({summary.stop_reason}) in {summary.train_seconds:.0f} s;"
        f" best validation macro-F1 {summary.best_val_f1:.4f} at epoch {summary.best_epoch};"
        f" checkpoint {out / 'checkpoints' / 'best.pt'}"
    )


@decoder_app.command("evaluate")
def evaluate_command(
    dataset: Path = _DATASET,
    out: Path = _OUT,
    checkpoint: Path | None = _CHECKPOINT,
    gradcam_max: int = typer.Option(
        2000, "--gradcam-max", help="At most this many windows per split for grad-CAM (0: all)."
    ),
    threads: int = _THREADS,
    verify: bool = _VERIFY,
    quiet: Quiet = False,
) -> None:
    """Macro accuracy/precision/recall/F1 and confusion matrices per split; grad-CAM focus."""
    from walkit_data.decoder.errors import require_torch

    require_torch()
    require_input(dataset, FolderKind.DATASET, stage="decoder evaluate")
    from walkit_data.decoder.evaluate import evaluate

    result = evaluate(
        dataset,
        out,
        checkpoint=checkpoint,
        gradcam_max=gradcam_max or None,
        threads=threads,
        verify=verify,
        show_progress=not quiet,
    )
    table = {
        split: {k: round(m[k], 4) for k in ("accuracy", "precision", "recall", "f1")}
        for split, m in result["offline"].items()
    }
    focus = {s: {k: f[k] for k in ("mean_dice", "mean_iou")} for s, f in result["focus"].items()}
    _show("offline (macro)", table)
    _show("grad-CAM focus", focus)
    _console.print(f"written {out / 'metrics.json'}")


@decoder_app.command("online")
def online_command(
    dataset: Path = _DATASET,
    out: Path = _OUT,
    checkpoint: Path | None = _CHECKPOINT,
    stride: int = typer.Option(2, "--stride", help="Camera frames per prediction."),
    min_action: float = typer.Option(2.0, "--min-action", help="Minimum action duration (s)."),
    confirm: int = typer.Option(
        1, "--confirm", min=1, help="Raw predictions in a row a new class needs (1: the study's)."
    ),
    stop_interrupts: bool = typer.Option(
        True,
        "--stop-interrupts/--no-stop-interrupts",
        help="STOP may cut the minimum action short (--no-stop-interrupts: the study's rule).",
    ),
    split: SplitName = _SPLIT,
    max_trials: int | None = typer.Option(None, "--max-trials", help="Only the first trials."),
    synced: Path | None = _SYNCED,
    threads: int = _ONLINE_THREADS,
    verify: bool = _VERIFY,
    onnx: Path | None = _ONLINE_ONNX,
    quiet: Quiet = False,
) -> None:
    """Decode the untrimmed test trials as a 30 Hz stream; IA, wIA, IP, cIP and delays."""
    from walkit_data.decoder.errors import require_torch

    require_torch()
    require_input(dataset, FolderKind.DATASET, stage="decoder online")
    if synced is not None:
        require_input(synced, FolderKind.SYNCED, stage="decoder online --synced")
    from walkit_data.decoder.online import online, results_name
    from walkit_data.decoder.postprocess import INTERRUPTING

    section = online(
        dataset,
        out,
        checkpoint=checkpoint,
        stride=stride,
        min_action_s=min_action,
        confirm_steps=confirm,
        interrupting=INTERRUPTING if stop_interrupts else (),
        split=split.value,
        max_trials=max_trials,
        synced=synced,
        threads=threads,
        verify=verify,
        show_progress=not quiet,
        onnx=onnx,
    )
    _show("online average over trials", section["average"])
    _show("transition delays (s)", section["delay_summary"])
    failed = [trial for trial in section["trials"] if "error" in trial]
    for trial in failed:
        name, error = f"{trial['subject']}/{trial['trial']}", str(trial["error"])
        message = error if error.startswith(f"{name}: ") else f"{name}: {error}"
        _console.print(f"[red]failed[/] {escape(message)}", highlight=False, soft_wrap=True)
    _console.print(f"written {out / 'metrics.json'} and {out / results_name(split.value)}/")
    if failed:
        # The others are decoded and scored; the run as a whole is not a success.
        _console.print(f"{len(failed)} of {len(section['trials'])} trials failed")
        raise typer.Exit(1)


@decoder_app.command("bench")
def bench_command(
    out: Path = _OUT,
    checkpoint: Path | None = _BENCH_CHECKPOINT,
    iterations: int = typer.Option(500, "--iterations", help="Timed predictions."),
    resnet_iterations: int = typer.Option(30, "--resnet-iterations"),
    frame_side: int = typer.Option(480, "--frame-side", help="Camera frame side in pixels."),
    threads: int = _THREADS,
    onnx: Path | None = _BENCH_ONNX,
) -> None:
    """Latency p50/p95 of the whole per-prediction path beside a ResNet-50 forward at 224²."""
    from walkit_data.decoder.errors import require_torch

    require_torch()
    from walkit_data.decoder.latency import bench_latency

    if checkpoint is None and (out / "checkpoints" / "best.pt").is_file():
        checkpoint = out / "checkpoints" / "best.pt"
    result = bench_latency(
        checkpoint=checkpoint,
        frame_shape=(frame_side, frame_side, 3),
        iterations=iterations,
        resnet_iterations=resnet_iterations,
        threads=threads,
        out=out,
        onnx=onnx,
    )
    path, resnet = result["path"], result["resnet50_forward"]
    _console.print(
        f"whole path ({path['model']}, {path['input']['size']}²): p50 {path['p50_ms']:.2f} ms,"
        f" p95 {path['p95_ms']:.2f} ms"
        f" (goal ≤ 15 ms: {'met' if result['meets_goal'] else 'MISSED'})"
        f"; ResNet-50 forward 224²: p50 {resnet['p50_ms']:.1f} ms;"
        f" ratio {result['speedup_p50']:.1f}×"
    )
    if "onnx_path" in result:
        onnx_path = result["onnx_path"]
        _console.print(
            f"whole path with onnxruntime: p50 {onnx_path['p50_ms']:.2f} ms,"
            f" p95 {onnx_path['p95_ms']:.2f} ms ({result['onnx_vs_torch_p95']:.2f}× torch's p95)"
        )


@decoder_app.command("export")
def export_command(
    out: Path = _OUT,
    checkpoint: Path | None = _CHECKPOINT,
    export_format: ExportFormat = _EXPORT_FORMAT,
    output: Path | None = _EXPORT_OUTPUT,
    opset: int = typer.Option(17, "--opset", min=9, help="ONNX opset."),
) -> None:
    """Write the trained model as ONNX, its input preprocessing in the file's metadata."""
    from walkit_data.decoder.errors import require_torch

    require_torch()
    from walkit_data.decoder.export import ONNX_FILE, export_onnx

    target = output or out / ONNX_FILE
    result = export_onnx(checkpoint or out / "checkpoints" / "best.pt", target, opset=opset)
    diff = result["check_max_abs_diff"]
    checked = (
        f"onnxruntime matches torch (max |diff| {diff:.1e})"
        if diff is not None
        else "not checked with onnxruntime (not installed)"
    )
    _console.print(f"written {target} ({export_format.value}, opset {opset}); {checked}")


def register(app: typer.Typer) -> None:
    """Attach this stage's commands to the app."""
    app.add_typer(decoder_app, name="decoder")
