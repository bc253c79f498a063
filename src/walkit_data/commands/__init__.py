"""Command registration: one module per stage keeps `cli.py` thin."""

from __future__ import annotations

# Not under TYPE_CHECKING: typer reads the callback's annotations at run time.
from pathlib import Path
from typing import TYPE_CHECKING

if TYPE_CHECKING:
    from collections.abc import Callable

    import typer


def input_folder(what: str, made_by: str) -> Callable[[Path], Path]:
    """A typer callback: the folder must exist, else a usage error naming the command making it."""

    def check(path: Path) -> Path:
        if not path.is_dir():
            from walkit_data.errors import InputMissingError

            raise InputMissingError(
                f"{what} folder not found: run `walkit-data {made_by}` first", path=path
            )
        return path

    return check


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
