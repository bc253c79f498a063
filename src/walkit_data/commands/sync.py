"""Commands of the sync stage: `walkit-data sync [raw/] --out synced/`."""

from __future__ import annotations

from pathlib import Path
from typing import TYPE_CHECKING, Annotated

import typer

from walkit_data.commands.options import (
    DEFAULT_JOBS,
    RAW,
    SYNCED,
    Jobs,
    Quiet,
    Scheduler,
    folder_argument,
    force_option,
    out_option,
    per_trial_work,
)
from walkit_data.stage_inputs import FolderKind, require_input
from walkit_data.sync.clock import DEFAULT_FOLLOW_LAG_S
from walkit_data.sync.guards import MAX_DRIFT_PPM

if TYPE_CHECKING:
    from walkit_data.sync.pipeline import SyncSummary


def _print_summary(summary: SyncSummary) -> None:
    from rich.console import Console
    from rich.markup import escape
    from rich.table import Table

    console = Console(stderr=True)
    actions: dict[str, int] = {}
    for result in summary.results:
        actions[result.action] = actions.get(result.action, 0) + 1
    parts = ", ".join(f"{count} {action}" for action, count in sorted(actions.items()))
    colour = "green" if summary.all_ok else "yellow"
    console.print(
        f"[bold {colour}]sync:[/] {summary.ok} ok, {summary.failed} failed, "
        f"{summary.skipped} skipped ({parts}) -> {summary.out}",
        highlight=False,
    )
    if summary.pooled and summary.pooled.get("latency_ms") is not None:
        console.print(
            f"Xsens start latency after the trigger: {summary.pooled['latency_ms']:.2f} ms "
            f"({summary.pooled['latency_source']})",
            highlight=False,
        )
    for note in summary.pooled.get("notes", []) if summary.pooled else []:
        # e.g. recDate anchors not trusted: every trial's sync.json warns, say it once here
        console.print(f"[yellow]clock:[/] {escape(note)}", highlight=False, soft_wrap=True)
    renamed = [r for r in summary.results if r.renamed and r.status != "skipped"]
    if renamed:
        # Once per run: the canonical names later stages see, and where each came from.
        pairs = ", ".join(
            f"{r.source_subject}/{r.source_trial} -> {r.subject}/{r.trial}" for r in renamed
        )
        console.print(
            f"trial names: {pairs} (index.parquet: source_*)", highlight=False, soft_wrap=True
        )
    failed = [r for r in summary.results if r.status == "failed"]
    if failed:
        table = Table(title="failed trials", show_lines=False)
        table.add_column("trial", style="bold")
        table.add_column("reason", style="red", overflow="fold")
        for result in failed:
            # escaped: a reason may name a TOML table ([topics], [sync.waive])
            table.add_row(f"{result.subject}/{result.trial}", escape("; ".join(result.reasons)))
        console.print(table)


def register(app: typer.Typer) -> None:
    """Attach this stage's commands to the app."""

    @app.command("sync")
    def sync(
        raw: Annotated[
            Path, folder_argument("The raw acquisition folder (bag layout or WALKit export).")
        ] = RAW,
        out: Annotated[Path, out_option("The synced/ folder.")] = SYNCED,
        jobs: Jobs = DEFAULT_JOBS,
        force: Annotated[
            bool,
            force_option("a synced/ folder", "raw/", also="redo the trials that are up to date"),
        ] = False,
        follow_lag_ms: Annotated[
            float,
            typer.Option(
                "--follow-lag-ms",
                help="Pelvis lag behind the walker assumed when no recDate anchor fixes the "
                "Xsens latency.",
            ),
        ] = DEFAULT_FOLLOW_LAG_S * 1e3,
        allow_clock_drift_ppm: Annotated[
            float | None,
            typer.Option(
                "--allow-clock-drift-ppm",
                min=0.0,
                metavar="N",
                help=f"Accept an Xsens clock drift up to N ppm (default {MAX_DRIFT_PPM:g}: beyond "
                "it the recording is another trial's, or cut).",
            ),
        ] = None,
        allow_duration_mismatch: Annotated[
            bool,
            typer.Option(
                "--allow-duration-mismatch",
                help="Accept an Xsens recording whose length differs from the trial's by more "
                "than 2 % or 1 s (the larger); its stop trigger is then not used for the drift.",
            ),
        ] = False,
        quiet: Quiet = False,
        export_layout: Annotated[
            Path | None,
            typer.Option(
                "--export-layout",
                help="TOML file of [export] patterns for WALKit folder exports (overrides "
                "raw/acquisition.toml [export]).",
                exists=True,
                dir_okay=False,
            ),
        ] = None,
        scheduler: Scheduler = None,
    ) -> None:
        """Align the clocks and resample every trial onto its camera frames, as synced/.

        Exit status: 0 when every trial synced, 1 when some failed, 2 on usage errors.
        """
        require_input(raw, FolderKind.RAW, stage="sync")
        from walkit_data.sync.pipeline import sync_acquisition

        with per_trial_work(scheduler, inputs=[raw], outputs=[out]):
            summary = sync_acquisition(
                raw,
                out,
                jobs=jobs,
                force=force,
                show_progress=not quiet,
                follow_lag_s=follow_lag_ms / 1e3,
                max_drift_ppm=MAX_DRIFT_PPM
                if allow_clock_drift_ppm is None
                else allow_clock_drift_ppm,
                allow_duration_mismatch=allow_duration_mismatch,
                export_layout=export_layout,
            )
        _print_summary(summary)
        if not summary.all_ok:
            raise typer.Exit(1)
