"""`walkit-data demo`: every stage on the small embedded default acquisition."""

from __future__ import annotations

from pathlib import Path
from typing import Annotated

import typer
from rich.console import Console
from rich.table import Table

from walkit_data.commands.options import DEFAULT_JOBS, Jobs, Quiet

_console = Console()


def demo(
    out: Annotated[Path, typer.Option("--out", "-o", help="Demo folder.")] = Path("walkit-demo"),
    seed: Annotated[int, typer.Option("--seed", min=0, help="Acquisition seed.")] = 0,
    jobs: Jobs = DEFAULT_JOBS,
    decoder_minutes: Annotated[
        float,
        typer.Option("--decoder-minutes", min=0.1, help="Training budget of the decoder run."),
    ] = 1.0,
    quiet: Quiet = False,
) -> None:
    """Simulate 4 subjects x 4 circuits, sync, label + QC, build the dataset, train a decoder."""
    from walkit_data.demo import run_demo

    result = run_demo(
        out,
        seed=seed,
        jobs=jobs,
        decoder_minutes=decoder_minutes,
        show_progress=not quiet,
        say=lambda line: _console.print(f"[bold green]✓[/] {line}", highlight=False),
    )
    table = Table("stage", "seconds", "result", title="walkit-data demo")
    for name, seconds, summary in result.stages:
        table.add_row(name, f"{seconds:.1f}", summary)
    _console.print(table)
    _console.print(
        f"Everything is in [bold]{out.resolve()}[/]: open {out / 'reports' / 'index.html'} "
        f"for the label QC report, {out / 'dataset' / 'README.md'} for the dataset card."
    )


def register(app: typer.Typer) -> None:
    """Attach `demo`."""
    app.command("demo")(demo)
