"""Command registration: one module per stage keeps `cli.py` thin."""

from __future__ import annotations

from typing import TYPE_CHECKING

if TYPE_CHECKING:
    import typer


def register_all(app: typer.Typer) -> None:
    """Attach every stage's commands to the app."""
    from walkit_data.commands import (
        acquisition,
        dataset,
        decoder,
        demo,
        export,
        labelling,
        protocol,
        review,
        simulate,
        sync,
    )

    for module in (
        protocol,
        acquisition,
        simulate,
        sync,
        labelling,
        dataset,
        decoder,
        demo,
    ):
        module.register(app)
    for module in (review, export):  # review adds `export elan` to the export group
        module.register(app)
