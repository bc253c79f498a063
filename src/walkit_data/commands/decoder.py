"""Commands of the decoder stage: `walkit-data decoder train|evaluate|online|bench`.

torch is imported only when a command runs, so `walkit-data --help` works without the
`[decoder]` extra; without it the commands fail with one line naming the extra.
"""

from __future__ import annotations

import json
from enum import StrEnum
from pathlib import Path
from typing import Annotated, Any, Final

import typer
from rich.console import Console
from rich.markup import escape

from walkit_data.commands.options import DATASET, Quiet, folder_argument, out_option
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

RESULTS: Final = Path("results")

# The parameters several decoder commands take, declared once here.
_Dataset = Annotated[Path, folder_argument("The dataset folder (walkit-data build-balanced).")]
_Results = Annotated[Path, out_option("Results folder (metrics.json, plots).")]
_Checkpoint = Annotated[
    Path | None,
    typer.Option("--checkpoint", help="Checkpoint to use (default: OUT/checkpoints/best.pt)."),
]
_Threads = Annotated[int, typer.Option("--threads", help="torch CPU threads.")]
_Verify = Annotated[
    bool,
    typer.Option(
        "--verify/--no-verify",
        help="Check every dataset file read against manifest.json first (sizes, then sha256; "
        "hashes cached in OUT/cache) and refuse a changed dataset.",
    ),
]


def _show(title: str, payload: Any) -> None:
    _console.print(f"[bold]{title}[/]")
    _console.print_json(json.dumps(payload, default=str))


@decoder_app.command("train")
def train_command(
    dataset: _Dataset = DATASET,
    out: _Results = RESULTS,
    model: Annotated[ModelName, typer.Option("--model", help="The architecture.")] = (
        ModelName.fast
    ),
    input_kind: Annotated[
        InputName, typer.Option("--input", help="Window sum (add) or last minus first (dif).")
    ] = InputName.add,
    crop: Annotated[
        bool, typer.Option("--crop/--no-crop", help="Crop to the reference ROI.")
    ] = True,
    size: Annotated[
        int, typer.Option("--size", help="Input side in pixels (224 in the study).")
    ] = 64,
    width: Annotated[
        int, typer.Option("--width", help="Channels of the fast model's first stage.")
    ] = 32,
    max_epochs: Annotated[
        int, typer.Option("--max-epochs", help="Stop after this many epochs.")
    ] = 60,
    max_minutes: Annotated[
        float | None,
        typer.Option("--max-minutes", help="Stop this run after about this many minutes."),
    ] = None,
    batch_size: Annotated[int, typer.Option("--batch-size")] = 64,
    lr: Annotated[float, typer.Option("--lr", help="Initial learning rate.")] = 2e-3,
    optimizer: Annotated[
        OptimizerName, typer.Option("--optimizer", help="AdamW or SGD (Nesterov).")
    ] = OptimizerName.adamw,
    patience: Annotated[
        int, typer.Option("--patience", help="Early stopping patience (epochs).")
    ] = 12,
    no_augment: Annotated[
        bool, typer.Option("--no-augment", help="Train without augmentation.")
    ] = False,
    colour_jitter: Annotated[
        bool,
        typer.Option(
            "--colour-jitter/--no-colour-jitter", help="Random channel order and saturation."
        ),
    ] = True,
    seed: Annotated[int, typer.Option("--seed", min=0)] = 0,
    transitions: Annotated[
        bool,
        typer.Option(
            "--transitions/--no-transitions",
            help="Also train on dataset/transitions/ (the frames around label changes).",
        ),
    ] = True,
    focus: Annotated[
        FocusName,
        typer.Option(
            "--focus",
            help="Mask-guided objective: 'cam' supervises the class activation map with the "
            "human masks (soft Dice); 'none' trains on the labels alone.",
        ),
    ] = FocusName.none,
    channels_last: Annotated[
        bool,
        typer.Option(
            "--channels-last", help="NHWC memory format: faster on a CPU, other last bits."
        ),
    ] = False,
    focus_weight: Annotated[
        float,
        typer.Option(
            "--focus-weight", min=0.0, help="Weight of the focus term beside cross-entropy."
        ),
    ] = 1.0,
    threads: _Threads = 2,
    restart: Annotated[
        bool, typer.Option("--restart", help="Ignore an existing checkpoint.")
    ] = False,
    verify: _Verify = True,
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
    dataset: _Dataset = DATASET,
    out: _Results = RESULTS,
    checkpoint: _Checkpoint = None,
    gradcam_max: Annotated[
        int,
        typer.Option(
            "--gradcam-max", help="At most this many windows per split for grad-CAM (0: all)."
        ),
    ] = 2000,
    threads: _Threads = 2,
    verify: _Verify = True,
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
    dataset: _Dataset = DATASET,
    out: _Results = RESULTS,
    checkpoint: _Checkpoint = None,
    stride: Annotated[int, typer.Option("--stride", help="Camera frames per prediction.")] = 2,
    min_action: Annotated[
        float, typer.Option("--min-action", help="Minimum action duration (s).")
    ] = 2.0,
    confirm: Annotated[
        int,
        typer.Option(
            "--confirm",
            min=1,
            help="Raw predictions in a row a new class needs (1: the study's).",
        ),
    ] = 1,
    stop_interrupts: Annotated[
        bool,
        typer.Option(
            "--stop-interrupts/--no-stop-interrupts",
            help="STOP may cut the minimum action short (--no-stop-interrupts: the study's rule).",
        ),
    ] = True,
    split: Annotated[
        SplitName,
        typer.Option("--split", help="'test', or 'val' to tune on untrimmed validation trials."),
    ] = SplitName.test,
    max_trials: Annotated[
        int | None, typer.Option("--max-trials", help="Only the first trials.")
    ] = None,
    synced: Annotated[
        Path | None,
        typer.Option(
            "--synced",
            help="synced/ folder whose index.parquet overrides trial speeds (default: "
            "info.json's).",
        ),
    ] = None,
    # A batch of one gains little from a second thread, and on a busy CPU two OpenMP threads
    # spin (a 64x64 forward measured 129 ms with 2 threads beside another job, 4.4 ms with 1).
    threads: Annotated[
        int, typer.Option("--threads", help="torch CPU threads (1: steady when busy).")
    ] = 1,
    verify: _Verify = True,
    onnx: Annotated[
        Path | None,
        typer.Option(
            "--onnx",
            help="Run this ONNX export (decoder export) with onnxruntime instead of the "
            "checkpoint.",
        ),
    ] = None,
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
    out: _Results = RESULTS,
    checkpoint: Annotated[
        Path | None,
        typer.Option(
            "--checkpoint",
            help="Trained decoder to time (default: OUT/checkpoints/best.pt, else a fresh fast "
            "model).",
        ),
    ] = None,
    iterations: Annotated[int, typer.Option("--iterations", help="Timed predictions.")] = 500,
    resnet_iterations: Annotated[int, typer.Option("--resnet-iterations")] = 30,
    frame_side: Annotated[
        int, typer.Option("--frame-side", help="Camera frame side in pixels.")
    ] = 480,
    threads: _Threads = 2,
    onnx: Annotated[
        Path | None,
        typer.Option("--onnx", help="Also time the path with this ONNX export run by onnxruntime."),
    ] = None,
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
    out: _Results = RESULTS,
    checkpoint: _Checkpoint = None,
    export_format: Annotated[
        ExportFormat, typer.Option("--format", help="File format.")
    ] = ExportFormat.onnx,
    output: Annotated[
        Path | None,
        typer.Option("--output", help="The file to write (default: OUT/decoder.onnx)."),
    ] = None,
    opset: Annotated[int, typer.Option("--opset", min=9, help="ONNX opset.")] = 17,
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
