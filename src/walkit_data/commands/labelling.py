"""Commands of the labelling stage: `walkit-data label-qc`."""

from __future__ import annotations

from enum import StrEnum
from pathlib import Path
from typing import Annotated

import typer

from walkit_data.commands.options import (
    DEFAULT_JOBS,
    REPORTS,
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


class FailOn(StrEnum):
    """The verdict from which label-qc exits 1."""

    warn = "warn"
    fail = "fail"


def label_qc_command(
    synced: Annotated[Path, folder_argument("Synced trials (from `walkit-data sync`).")] = SYNCED,
    out: Annotated[Path, out_option("Report folder.")] = REPORTS,
    jobs: Jobs = DEFAULT_JOBS,
    fail_on: Annotated[
        FailOn, typer.Option("--fail-on", help="Exit 1 when a trial is at least this.")
    ] = FailOn.fail,
    thresholds: Annotated[
        Path | None,
        typer.Option(
            "--thresholds",
            exists=True,
            dir_okay=False,
            help="TOML file overriding the shipped QC thresholds.",
        ),
    ] = None,
    thumbnails: Annotated[
        bool,
        typer.Option(
            "--thumbnails/--no-thumbnails", help="Decode camera frames at the transitions."
        ),
    ] = True,
    force: Annotated[
        bool,
        force_option("a reports/ folder", "synced/", also="redo the trials that are up to date"),
    ] = False,
    quiet: Quiet = False,
    scheduler: Scheduler = None,
) -> None:
    """Label every synced trial (JOY, VEL, Xsens, final) and write the QC report."""
    if thresholds is not None:  # a bad option file is named before the input is judged
        from walkit_data.labelling.qc import load_thresholds

        load_thresholds(thresholds)
    require_input(synced, FolderKind.SYNCED, stage="label-qc")
    from rich.console import Console
    from rich.markup import escape

    from walkit_data.labelling.pipeline import label_qc

    # Labelling writes labels.parquet and transitions.parquet into synced/ too.
    with per_trial_work(scheduler, inputs=[synced], outputs=[out, synced]):
        summary = label_qc(
            synced,
            out,
            jobs=jobs,
            fail_on=fail_on.value,
            thresholds=thresholds,
            thumbnails=thumbnails,
            force=force,
            show_progress=not quiet,
        )
    console = Console()
    counts = ", ".join(
        f"[{c}]{v} {summary.verdicts.get(v, 0)}[/]"
        for v, c in (("PASS", "green"), ("WARN", "yellow"), ("FAIL", "red"))
    )
    console.print(
        f"label-qc: {summary.ok} ok, {summary.failed} failed, {summary.reused} already done, "
        f"{summary.skipped} not synced, in {summary.seconds:.1f} s: {counts}",
        highlight=False,
    )
    colours = {"WARN": "yellow", "FAIL": "red"}
    for finding in summary.acquisition:  # stated once for the acquisition, not on each trial
        verdict = str(finding["verdict"])
        if verdict in colours:
            console.print(
                f"[{colours[verdict]}]acquisition {verdict}[/] {finding['check']}: "
                f"{escape(str(finding['message']))}",
                highlight=False,
                soft_wrap=True,
            )
    for error in summary.errors:
        console.print(f"[red]failed:[/] {escape(error)}", highlight=False, soft_wrap=True)
    console.print(f"report: {summary.index_html}  (qc.json, summary.md beside it)")
    raise typer.Exit(summary.exit_code(fail_on.value))


def register(app: typer.Typer) -> None:
    """Attach this stage's commands to the app."""
    app.command("label-qc")(label_qc_command)
