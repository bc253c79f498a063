"""Commands of the dataset stage: `build-balanced`, `dataset verify` and `dataset push`."""

from __future__ import annotations

from dataclasses import replace
from pathlib import Path
from typing import TYPE_CHECKING

from walkit_data.commands.options import Scheduler, per_trial_work

if TYPE_CHECKING:
    import typer
    from rich.console import Console

DEFAULT_SYNCED = Path("synced")
DEFAULT_DATASET = Path("dataset")


def _subjects(text: str) -> tuple[int, ...]:
    import typer

    try:
        return tuple(int(part.strip().lstrip("Ss")) for part in text.split(",") if part.strip())
    except ValueError as exc:
        raise typer.BadParameter(f"expected subject numbers like 8,11,15, got {text!r}") from exc


def _print_failures(console: Console, failures: list[str]) -> None:
    from rich.markup import escape

    for line in failures:
        console.print(f"  [red]failed[/] {escape(line)}", highlight=False, soft_wrap=True)


def register(app: typer.Typer) -> None:
    """Attach this stage's commands to the app."""
    import typer
    from rich.console import Console

    from walkit_data.commands import input_folder

    console = Console()
    dataset_folder = input_folder("dataset", "build-balanced")

    @app.command("build-balanced")
    def build_balanced_command(
        synced: Path = typer.Argument(DEFAULT_SYNCED, help="synced/ folder."),  # noqa: B008
        out: Path = typer.Option(DEFAULT_DATASET, "--out", "-o", help="Dataset."),  # noqa: B008
        jobs: int = typer.Option(2, "--jobs", "-j", min=1, help="Worker processes."),
        seed: int = typer.Option(0, min=0, help="Seed of the STOP/WALK draw."),
        margin: int = typer.Option(8, help="Frames (15 Hz) kept from class boundaries."),
        min_margin: int = typer.Option(2, help="Smallest margin for short classes."),
        test_subjects: str = typer.Option("8,11,15", help="Test subjects, comma-separated."),
        val_subjects: str = typer.Option("5", help="Validation subjects, comma-separated."),
        png_compression: int = typer.Option(1, min=0, max=9, help="PNG compression 0-9."),
        untrimmed: bool = typer.Option(True, help="Write the test subjects' whole trials."),
        untrimmed_splits: str = typer.Option(
            "test",
            help="Splits whose whole trials are written, comma-separated: add 'val' to tune "
            "online post-processing away from the test trials.",
        ),
        transitions: float = typer.Option(
            2.0,
            "--transitions-s",
            help="Write train/val frames within this many seconds of every label change (0: no).",
        ),
        mask_roi: str = typer.Option(
            "full", help="ROI of the mask correction: 'full' frame or the study's 'reference'."
        ),
        max_foreground: float = typer.Option(
            0.25, help="Foreground share that raises the floor tolerance (the study: 0.15)."
        ),
        plan_only: bool = typer.Option(False, help="Only select and count; write nothing."),
        progress: bool = typer.Option(True, help="Show progress bars."),
        force: bool = typer.Option(
            False, "--force", help="Take over a dataset folder built from another synced/."
        ),
        embed_images: bool = typer.Option(
            False,
            "--embed-images",
            help="Also pack the PNG bytes into the data/ shards (the hub's Image feature).",
        ),
        scheduler: Scheduler = None,
    ) -> None:
        """Build the balanced frame dataset and the untrimmed test trials from synced/."""
        from walkit_data.dataset.build import build_balanced
        from walkit_data.dataset.errors import TrialsFailedError
        from walkit_data.dataset.options import BuildOptions, MaskOptions

        if mask_roi not in ("full", "reference"):
            raise typer.BadParameter("--mask-roi is 'full' or 'reference'")
        masks = MaskOptions(max_foreground=max_foreground)
        if mask_roi == "reference":
            masks = replace(masks, roi=(60, 450, 85, 365))
        try:
            options = BuildOptions(
                seed=seed,
                margin_frames=margin,
                min_margin_frames=min_margin,
                test_subjects=_subjects(test_subjects),
                val_subjects=_subjects(val_subjects),
                png_compression=png_compression,
                untrimmed=untrimmed,
                untrimmed_splits=tuple(
                    name.strip() for name in untrimmed_splits.split(",") if name.strip()
                ),
                transitions_s=transitions,
                embed_images=embed_images,
                masks=masks,
            )
        except ValueError as exc:
            raise typer.BadParameter(str(exc)) from exc
        with per_trial_work(scheduler, inputs=[synced], outputs=[out]):
            try:
                summary = build_balanced(
                    synced,
                    out,
                    options=options,
                    jobs=jobs,
                    show_progress=progress,
                    plan_only=plan_only,
                    force=force,
                )
            except TrialsFailedError as exc:
                console.print(
                    f"build-balanced: 0 trials ok, {len(exc.failures)} failed", highlight=False
                )
                _print_failures(console, exc.failures)
                raise
            console.print(
                f"build-balanced: {summary.trials_ok} trials ok ({summary.trials_written} written, "
                f"{summary.trials_reused} already done), {len(summary.failed)} failed -> {out}",
                highlight=False,
            )
        verb = "planned" if summary.planned_only else "built"
        console.print(
            f"[bold green]{verb}[/] {summary.sequences} sequences, {summary.frames} frames "
            f"({', '.join(f'{k} {v}' for k, v in summary.per_class.items())}) in "
            f"{summary.elapsed_s:.1f} s"
        )
        for split, entry in summary.splits.items():
            console.print(
                f"  {split}: {entry['sequences']} sequences, {entry['frames']} frames, "
                f"{entry['windows']} windows, subjects {', '.join(entry['subjects']) or '-'}"
            )
        if not summary.planned_only:
            balanced = summary.masks.get("balanced", {})
            console.print(
                f"  trials written {summary.trials_written}, reused {summary.trials_reused}; "
                f"untrimmed {summary.untrimmed_trials} trials, {summary.untrimmed_frames} frames; "
                f"transitions {summary.transition_trials} trials, "
                f"{summary.transition_frames} frames; "
                f"masks flagged {balanced.get('flagged', 0)}/{balanced.get('frames', 0)}"
            )
        for item in summary.skipped:
            what = f" {item['class']}" if item["class"] else ""
            console.print(
                f"  [yellow]skipped[/] {item['subject']}/{item['trial']}{what}: {item['reason']}",
                highlight=False,
            )
        for item in summary.dropped_for_balance:
            console.print(
                f"  [yellow]dropped[/] {item['subject']}/{item['trial']} {item['class']}: "
                f"{item['reason']}",
                highlight=False,
            )
        if not summary.planned_only:
            console.print(f"  dataset card: {out / 'README.md'}")
        _print_failures(console, summary.failed)
        if summary.failed:
            raise typer.Exit(1)

    dataset_app = typer.Typer(help="Dataset tools.", no_args_is_help=True)
    app.add_typer(dataset_app, name="dataset")

    @dataset_app.command("verify")
    def verify_command(
        root: Path = typer.Argument(  # noqa: B008
            DEFAULT_DATASET,
            callback=dataset_folder,
            help="The dataset folder.",
        ),
        decode: bool = typer.Option(True, help="Also decode every PNG and check shape/dtype."),
    ) -> None:
        """Recheck a dataset against its manifest and its recorded counts."""
        from walkit_data.dataset.manifest import verify_dataset

        report = verify_dataset(root, decode=decode)
        console.print(
            f"[bold green]ok[/] {report.files} files match the manifest; "
            f"{report.images_decoded} PNGs decode to the recorded shape and dtype; counts agree"
        )

    @dataset_app.command("push")
    def push_command(
        root: Path = typer.Argument(  # noqa: B008
            DEFAULT_DATASET,
            callback=dataset_folder,
            help="The dataset folder.",
        ),
        repo: str = typer.Option(..., "--repo", help="The hub dataset repository, ORG/NAME."),
        private: bool = typer.Option(False, help="Create the repository private."),
        revision: str | None = typer.Option(None, help="Branch to upload to."),
        endpoint: str | None = typer.Option(
            None, help="Hub endpoint (default: huggingface_hub's, HF_ENDPOINT)."
        ),
    ) -> None:
        """Verify a built dataset against its manifest and upload it to the Hugging Face hub."""
        from walkit_data.dataset.hub import push_dataset

        url = push_dataset(root, repo, private=private, endpoint=endpoint, revision=revision)
        console.print(f"[bold green]pushed[/] {root} to {url}", highlight=False, soft_wrap=True)
