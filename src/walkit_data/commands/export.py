"""Commands of the exports: `walkit-data export lerobot` and `walkit-data export mcap`."""

from __future__ import annotations

from enum import StrEnum
from pathlib import Path
from typing import TYPE_CHECKING, Annotated

import typer

from walkit_data.commands.options import (
    DEFAULT_JOBS,
    DEFAULT_TEST,
    DEFAULT_VAL,
    SYNCED,
    Jobs,
    LegacyProgress,
    Quiet,
    TestSubjects,
    ValSubjects,
    folder_argument,
    force_option,
    out_option,
    parse_subjects,
    show_progress,
)
from walkit_data.stage_inputs import FolderKind, require_input

if TYPE_CHECKING:
    from walkit_data.exports.common import Splits


class McapEncoding(StrEnum):
    """How `export mcap` encodes its messages."""

    json = "json"
    ros2 = "ros2"


export_app = typer.Typer(help="Exports to other tools.", no_args_is_help=True)

_Synced = Annotated[Path, folder_argument("Synced and labelled trials (sync, label-qc).")]


def _splits(test_subjects: str, val_subjects: str) -> Splits:
    from walkit_data.exports.common import Splits

    try:
        return Splits(parse_subjects(test_subjects), parse_subjects(val_subjects))
    except ValueError as exc:
        raise typer.BadParameter(str(exc), param_hint="--val-subjects") from exc


def _report(
    command: str, line: str, errors: list[str], out: Path, notes: list[str] | None = None
) -> None:
    from rich.console import Console
    from rich.markup import escape

    console = Console()
    console.print(f"{command}: {line} -> {escape(str(out))}", highlight=False)
    for note in notes or []:
        console.print(f"[yellow]note:[/] {escape(note)}", highlight=False, soft_wrap=True)
    for error in errors:
        console.print(f"[red]failed:[/] {escape(error)}", highlight=False, soft_wrap=True)


@export_app.command("lerobot")
def export_lerobot_command(
    synced: _Synced = SYNCED,
    out: Annotated[Path, out_option("LeRobot dataset folder.")] = Path("lerobot"),
    jobs: Jobs = DEFAULT_JOBS,
    test_subjects: TestSubjects = DEFAULT_TEST,
    val_subjects: ValSubjects = DEFAULT_VAL,
    quiet: Quiet = False,
    progress: LegacyProgress = True,
    force: Annotated[
        bool,
        force_option(
            "a LeRobot folder", "synced/", also="re-encode the trials that are up to date"
        ),
    ] = False,
) -> None:
    """Export synced/ as a LeRobot v3.0 dataset: one episode per trial at 30 Hz."""
    require_input(synced, FolderKind.SYNCED, stage="export lerobot")
    from walkit_data.exports.lerobot import export_lerobot

    splits = _splits(test_subjects, val_subjects)
    summary = export_lerobot(
        synced,
        out,
        splits=splits,
        jobs=jobs,
        force=force,
        show_progress=show_progress(quiet, progress),
    )
    _report(
        "export lerobot",
        f"{summary.episodes} episodes, {summary.frames} frames ({summary.exported} encoded, "
        f"{summary.reused} unchanged), {summary.failed} failed, {summary.skipped} not synced, "
        f"in {summary.seconds:.1f} s",
        summary.errors,
        out,
        summary.notes,
    )
    raise typer.Exit(summary.exit_code)


@export_app.command("mcap")
def export_mcap_command(
    synced: _Synced = SYNCED,
    out: Annotated[Path, out_option("Folder of MCAP files.")] = Path("mcap"),
    reports: Annotated[
        Path | None,
        typer.Option(
            "--reports", help="label-qc's report folder: its findings become log messages."
        ),
    ] = None,
    hfov_deg: Annotated[
        float,
        typer.Option(
            "--hfov-deg", min=1.0, max=179.0, help="The camera's horizontal field of view."
        ),
    ] = 75.0,
    encoding: Annotated[
        McapEncoding,
        typer.Option(
            "--encoding",
            help="json: Foxglove's schemas; ros2: ROS 2 messages (CDR) for rosbags and ros2 bag.",
        ),
    ] = McapEncoding.json,
    jobs: Jobs = DEFAULT_JOBS,
    quiet: Quiet = False,
    progress: LegacyProgress = True,
    force: Annotated[
        bool,
        force_option("an MCAP folder", "synced/", also="rewrite the trials that are up to date"),
    ] = False,
) -> None:
    """Export each synced trial as one MCAP file (Foxglove, or ROS 2), with a layout beside."""
    require_input(synced, FolderKind.SYNCED, stage="export mcap")
    if reports is not None:
        require_input(reports, FolderKind.REPORTS, stage="export mcap --reports")
    from walkit_data.exports.mcap_export import export_mcap

    summary = export_mcap(
        synced,
        out,
        reports=reports,
        hfov_deg=hfov_deg,
        encoding=encoding.value,
        jobs=jobs,
        force=force,
        show_progress=show_progress(quiet, progress),
    )
    _report(
        "export mcap",
        f"{summary.written} written, {summary.reused} unchanged, {summary.failed} failed, "
        f"{summary.skipped} not synced, in {summary.seconds:.1f} s",
        summary.errors,
        out,
    )
    raise typer.Exit(summary.exit_code)


def register(app: typer.Typer) -> None:
    """Attach the export commands to the app."""
    app.add_typer(export_app, name="export")
