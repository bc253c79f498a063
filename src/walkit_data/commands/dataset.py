"""Commands of the dataset stage: `build-balanced`, `dataset verify` and `dataset push`.

The defaults are BuildOptions' and MaskOptions' own: a new build option is one field there, one
parameter here and one keyword in `_build_options`.
"""

from __future__ import annotations

from enum import StrEnum
from pathlib import Path
from typing import TYPE_CHECKING, Annotated

import typer
from rich.console import Console
from rich.markup import escape

from walkit_data.commands.options import (
    DATASET,
    DEFAULT_JOBS,
    DEFAULT_TEST,
    DEFAULT_VAL,
    SYNCED,
    Jobs,
    LegacyProgress,
    Quiet,
    Scheduler,
    TestSubjects,
    ValSubjects,
    folder_argument,
    force_option,
    out_option,
    parse_names,
    parse_subjects,
    per_trial_work,
    show_progress,
)
from walkit_data.dataset.options import BuildOptions, MaskOptions, empty_split_notes
from walkit_data.stage_inputs import FolderKind, require_input

if TYPE_CHECKING:
    from walkit_data.dataset.build import BuildSummary

_BUILD: BuildOptions = BuildOptions()
_MASKS: MaskOptions = MaskOptions()

_console = Console()


class MaskRoi(StrEnum):
    """Where the mask correction looks: the whole frame, or the study's reference crop."""

    full = "full"
    reference = "reference"


def _print_failures(failures: list[str]) -> None:
    for line in failures:
        _console.print(f"  [red]failed[/] {escape(line)}", highlight=False, soft_wrap=True)


def _build_options(
    *,
    seed: int,
    margin: int,
    min_margin: int,
    test_subjects: str,
    val_subjects: str,
    png_compression: int,
    untrimmed: bool,
    untrimmed_splits: str,
    transitions: float,
    embed_images: bool,
    mask_roi: MaskRoi,
    max_foreground: float,
) -> BuildOptions:
    """BuildOptions from the command line's values; a value it refuses is a usage error."""
    roi = None
    if mask_roi is MaskRoi.reference:
        from walkit_data.dataset.inputs import REFERENCE_ROI_480

        roi = REFERENCE_ROI_480
    try:
        return BuildOptions(
            seed=seed,
            margin_frames=margin,
            min_margin_frames=min_margin,
            test_subjects=parse_subjects(test_subjects),
            val_subjects=parse_subjects(val_subjects),
            png_compression=png_compression,
            untrimmed=untrimmed,
            untrimmed_splits=parse_names(untrimmed_splits),
            transitions_s=transitions,
            embed_images=embed_images,
            masks=MaskOptions(max_foreground=max_foreground, roi=roi),
        )
    except ValueError as exc:
        raise typer.BadParameter(str(exc)) from exc


def build_balanced_command(
    synced: Annotated[Path, folder_argument("synced/ folder.")] = SYNCED,
    out: Annotated[Path, out_option("Dataset.")] = DATASET,
    jobs: Jobs = DEFAULT_JOBS,
    seed: Annotated[int, typer.Option(min=0, help="Seed of the STOP/WALK draw.")] = _BUILD.seed,
    margin: Annotated[
        int, typer.Option(help="Frames (15 Hz) kept from class boundaries.")
    ] = _BUILD.margin_frames,
    min_margin: Annotated[
        int, typer.Option(help="Smallest margin for short classes.")
    ] = _BUILD.min_margin_frames,
    test_subjects: TestSubjects = DEFAULT_TEST,
    val_subjects: ValSubjects = DEFAULT_VAL,
    png_compression: Annotated[
        int, typer.Option(min=0, max=9, help="PNG compression 0-9.")
    ] = _BUILD.png_compression,
    untrimmed: Annotated[
        bool, typer.Option(help="Write the test subjects' whole trials.")
    ] = _BUILD.untrimmed,
    untrimmed_splits: Annotated[
        str,
        typer.Option(
            help="Splits whose whole trials are written, comma-separated: add 'val' to tune "
            "online post-processing away from the test trials."
        ),
    ] = ",".join(_BUILD.untrimmed_splits),
    transitions: Annotated[
        float,
        typer.Option(
            "--transitions-s",
            help="Write train/val frames within this many seconds of every label change (0: no).",
        ),
    ] = _BUILD.transitions_s,
    mask_roi: Annotated[
        MaskRoi,
        typer.Option(help="ROI of the mask correction: 'full' frame or the study's 'reference'."),
    ] = MaskRoi.full if _MASKS.roi is None else MaskRoi.reference,
    max_foreground: Annotated[
        float,
        typer.Option(help="Foreground share that raises the floor tolerance (the study: 0.15)."),
    ] = _MASKS.max_foreground,
    plan_only: Annotated[bool, typer.Option(help="Only select and count; write nothing.")] = False,
    quiet: Quiet = False,
    progress: LegacyProgress = True,
    force: Annotated[bool, force_option("a dataset/ folder", "synced/")] = False,
    embed_images: Annotated[
        bool,
        typer.Option(
            "--embed-images",
            help="Also pack the PNG bytes into the data/ shards (the hub's Image feature).",
        ),
    ] = _BUILD.embed_images,
    scheduler: Scheduler = None,
) -> None:
    """Build the balanced frame dataset and the untrimmed test trials from synced/."""
    options = _build_options(
        seed=seed,
        margin=margin,
        min_margin=min_margin,
        test_subjects=test_subjects,
        val_subjects=val_subjects,
        png_compression=png_compression,
        untrimmed=untrimmed,
        untrimmed_splits=untrimmed_splits,
        transitions=transitions,
        embed_images=embed_images,
        mask_roi=mask_roi,
        max_foreground=max_foreground,
    )
    require_input(synced, FolderKind.SYNCED, stage="build-balanced")
    with per_trial_work(scheduler, inputs=[synced], outputs=[out]):
        summary = _build(
            synced,
            out,
            options,
            jobs=jobs,
            progress_bars=show_progress(quiet, progress),
            plan_only=plan_only,
            force=force,
        )
    _print_build(summary, out)
    for note in empty_split_notes(
        {split: entry["sequences"] for split, entry in summary.splits.items()},
        options.test_subjects,
        options.val_subjects,
    ):
        _console.print(f"  [yellow]note[/] {escape(note)}", highlight=False)
    if summary.failed:
        raise typer.Exit(1)


def _build(
    synced: Path,
    out: Path,
    options: BuildOptions,
    *,
    jobs: int,
    progress_bars: bool,
    plan_only: bool,
    force: bool,
) -> BuildSummary:
    """Run the build and print its first line (the trials ok, written, reused and failed)."""
    from walkit_data.dataset.build import build_balanced
    from walkit_data.dataset.errors import TrialsFailedError

    try:
        summary = build_balanced(
            synced,
            out,
            options=options,
            jobs=jobs,
            show_progress=progress_bars,
            plan_only=plan_only,
            force=force,
        )
    except TrialsFailedError as exc:
        _console.print(f"build-balanced: 0 trials ok, {len(exc.failures)} failed", highlight=False)
        _print_failures(exc.failures)
        raise
    _console.print(
        f"build-balanced: {summary.trials_ok} trials ok ({summary.trials_written} written, "
        f"{summary.trials_reused} already done), {len(summary.failed)} failed -> {out}",
        highlight=False,
    )
    return summary


def _print_build(summary: BuildSummary, out: Path) -> None:
    """The build's counts, then what was skipped, dropped and failed, one line each."""
    verb = "planned" if summary.planned_only else "built"
    _console.print(
        f"[bold green]{verb}[/] {summary.sequences} sequences, {summary.frames} frames "
        f"({', '.join(f'{k} {v}' for k, v in summary.per_class.items())}) in "
        f"{summary.elapsed_s:.1f} s"
    )
    for split, entry in summary.splits.items():
        _console.print(
            f"  {split}: {entry['sequences']} sequences, {entry['frames']} frames, "
            f"{entry['windows']} windows, subjects {', '.join(entry['subjects']) or '-'}"
        )
    if not summary.planned_only:
        balanced = summary.masks.get("balanced", {})
        _console.print(
            f"  trials written {summary.trials_written}, reused {summary.trials_reused}; "
            f"untrimmed {summary.untrimmed_trials} trials, {summary.untrimmed_frames} frames; "
            f"transitions {summary.transition_trials} trials, "
            f"{summary.transition_frames} frames; "
            f"masks flagged {balanced.get('flagged', 0)}/{balanced.get('frames', 0)}"
        )
    for item in summary.skipped:
        what = f" {item['class']}" if item["class"] else ""
        _console.print(
            f"  [yellow]skipped[/] {item['subject']}/{item['trial']}{what}: {item['reason']}",
            highlight=False,
        )
    for item in summary.dropped_for_balance:
        _console.print(
            f"  [yellow]dropped[/] {item['subject']}/{item['trial']} {item['class']}: "
            f"{item['reason']}",
            highlight=False,
        )
    if not summary.planned_only:
        _console.print(f"  dataset card: {out / 'README.md'}")
    _print_failures(summary.failed)


_DatasetRoot = Annotated[Path, folder_argument("The dataset folder.")]


def verify_command(
    root: _DatasetRoot = DATASET,
    decode: Annotated[
        bool, typer.Option(help="Also decode every PNG and check shape/dtype.")
    ] = True,
) -> None:
    """Recheck a dataset against its manifest and its recorded counts."""
    require_input(root, FolderKind.DATASET, stage="dataset verify")
    from walkit_data.dataset.manifest import verify_dataset

    report = verify_dataset(root, decode=decode)
    _console.print(
        f"[bold green]ok[/] {report.files} files match the manifest; "
        f"{report.images_decoded} PNGs decode to the recorded shape and dtype; counts agree"
    )


def _repo_id(repo: str) -> str:
    """A typer callback: `--repo` must be a hub repository id (else a usage error, exit 2)."""
    from walkit_data.dataset.hub_push import repo_problem

    problem = repo_problem(repo)
    if problem is not None:
        raise typer.BadParameter(problem.removeprefix("--repo "), param_hint="--repo")
    return repo


def push_command(
    repo: Annotated[
        str,
        typer.Option("--repo", callback=_repo_id, help="The hub dataset repository, ORG/NAME."),
    ],
    root: _DatasetRoot = DATASET,
    dry_run: Annotated[
        bool, typer.Option("--dry-run", help="List the files and bytes to upload; send nothing.")
    ] = False,
    private: Annotated[bool, typer.Option(help="Create the repository private.")] = False,
    revision: Annotated[str | None, typer.Option(help="Branch to upload to.")] = None,
    endpoint: Annotated[
        str | None, typer.Option(help="Hub endpoint (default: huggingface_hub's, HF_ENDPOINT).")
    ] = None,
) -> None:
    """Verify a built dataset against its manifest and upload it to the Hugging Face hub.

    A build without --embed-images is pushed as an embedded one: its shards are built at push
    time (in DATASET/.walkit-data-push/), so the upload stays a few dozen files.
    """
    require_input(root, FolderKind.DATASET, stage="dataset push")
    from walkit_data.dataset.hub_push import push_dataset

    result = push_dataset(
        root, repo, dry_run=dry_run, private=private, endpoint=endpoint, revision=revision
    )
    plan = result.plan
    if dry_run:
        for item in plan.files:
            note = "  (built at push: size planned)" if item.built else ""
            _console.print(
                f"  {item.bytes:>14,}  {escape(item.name)}{note}", highlight=False, soft_wrap=True
            )
    how = "resumable large-folder upload" if result.large else "one commit"
    what = (
        f"{len(plan.files)} files, {plan.total_bytes:,} bytes"
        f"{'' if plan.embedded else ', embedded shards built from the PNGs'}, {how}"
    )
    if result.url is None:
        _console.print(
            f"dry run: would push {what} to {escape(repo)}", highlight=False, soft_wrap=True
        )
        return
    _console.print(
        f"[bold green]pushed[/] {escape(str(root))} to {escape(result.url)}: {what}",
        highlight=False,
        soft_wrap=True,
    )


def register(app: typer.Typer) -> None:
    """Attach this stage's commands to the app."""
    app.command("build-balanced")(build_balanced_command)
    dataset_app = typer.Typer(help="Dataset tools.", no_args_is_help=True)
    dataset_app.command("verify")(verify_command)
    dataset_app.command("push")(push_command)
    app.add_typer(dataset_app, name="dataset")
