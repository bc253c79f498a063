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
    plain_help(app)


def plain_help(app: typer.Typer) -> None:
    """Help as click writes it, for the app and every command group under it.

    typer's Rich help reads help texts as Rich markup, which drops bracketed words
    (`[synced/]`, `[export]`), and shows every flag's type as `<bool>`; its plain help keeps the
    texts as written and shows a flag as the flag alone. Set here, once, after every stage
    registered its commands (a group made later by a stage is covered the same way).
    """
    app.rich_markup_mode = None
    for group in app.registered_groups:
        if group.typer_instance is not None:
            plain_help(group.typer_instance)
