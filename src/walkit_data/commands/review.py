"""Commands of the review step: `walkit-data review` (the server), `review import-elan` and
`export elan`."""

from __future__ import annotations

from pathlib import Path
from typing import Annotated

import typer

from walkit_data.commands.export import export_app
from walkit_data.commands.options import (
    ELAN,
    SYNCED,
    folder_argument,
    force_option,
    out_option,
)
from walkit_data.commands.review_serve import ReviewGroup, review_callback, who
from walkit_data.stage_inputs import FolderKind, require_input

review_app = typer.Typer(
    help="Review trials: `walkit-data review [synced/]` serves the review pages in the browser; "
    "fix transitions by hand; the pipeline uses the corrections.",
    invoke_without_command=True,
    cls=ReviewGroup,  # `review [synced/]` serves; `review import-elan ...` runs the subcommand
)

_Synced = Annotated[
    Path, folder_argument("Synced trials (from `walkit-data sync`, labelled by label-qc).")
]


# `walkit-data review [synced/] [--reports] [--port] [--host]`: the review server.
review_app.callback()(review_callback)


@review_app.command("import-elan")
def import_elan_command(
    elan: Annotated[
        Path, folder_argument("The ELAN folder (from `walkit-data export elan`).")
    ] = ELAN,
    synced: _Synced = SYNCED,
    author: Annotated[
        str | None,
        typer.Option(
            "--author",
            help="Who moved the boundaries (default: the EAF's AUTHOR where a person set one, "
            "else your user name).",
        ),
    ] = None,
    note: Annotated[str, typer.Option("--note", help="A note for every imported correction.")] = "",
) -> None:
    """Turn moved boundaries of the EAFs' final tier into corrections in review.json."""
    require_input(elan, FolderKind.ELAN, stage="review import-elan")
    require_input(synced, FolderKind.SYNCED, stage="review import-elan")
    from walkit_data.review.elan import import_elan

    summary = import_elan(elan, synced, author=author, fallback_author=who(author), note=note)
    typer.echo(
        f"import-elan: {len(summary.trials)} trials read, {summary.corrections} corrections "
        f"saved, {len(summary.errors)} failed"
    )
    for error in summary.errors:
        typer.echo(f"failed: {error}")
    if summary.corrections:
        typer.echo("run `walkit-data label-qc` to apply them")
    raise typer.Exit(summary.exit_code())


@export_app.command("elan")
def export_elan_command(
    synced: _Synced = SYNCED,
    out: Annotated[Path, out_option("The ELAN folder to write.")] = ELAN,
    video: Annotated[
        bool, typer.Option("--video/--no-video", help="Write the camera as a linked MP4.")
    ] = True,
    force: Annotated[
        bool,
        force_option(
            "an ELAN folder", "synced/", also="overwrite EAFs holding edits not yet imported"
        ),
    ] = False,
) -> None:
    """Write an ELAN file (tiers JOY, VEL, Xsens, final) and the camera MP4 per trial."""
    require_input(synced, FolderKind.SYNCED, stage="export elan")
    from walkit_data.review.elan import export_elan

    summary = export_elan(synced, out, video=video, force=force)
    typer.echo(
        f"export elan: {len(summary.trials)} trials written to {summary.out}, "
        f"{len(summary.errors)} failed"
    )
    for error in summary.errors:
        typer.echo(f"failed: {error}")
    raise typer.Exit(summary.exit_code())


def register(app: typer.Typer) -> None:
    """Attach the review group (the export group gets `elan` on import of this module)."""
    app.add_typer(review_app, name="review")
