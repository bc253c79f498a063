"""The `walkit-data export` group: exports of synced trials to other tools."""

from __future__ import annotations

import typer

export_app = typer.Typer(help="Exports to other tools.", no_args_is_help=True)


def register(app: typer.Typer) -> None:
    """Attach the export group to the app."""
    app.add_typer(export_app, name="export")
