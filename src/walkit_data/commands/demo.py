"""`walkit-data demo`: every stage on the small embedded default acquisition."""

from __future__ import annotations

from pathlib import Path
from typing import Annotated

import typer
from rich.console import Console
from rich.table import Table

from walkit_data.commands.options import DEFAULT_JOBS, Jobs, Quiet, out_option
from walkit_data.demo import DEMO_DECODER_EPOCHS, run_demo

_console = Console()


def demo(
    out: Annotated[Path, out_option("Demo folder.")] = Path("walkit-demo"),
    seed: Annotated[int, typer.Option("--seed", min=0, help="Acquisition seed.")] = 0,
    jobs: Jobs = DEFAULT_JOBS,
    decoder_epochs: Annotated[
        int,
        typer.Option(
            "--decoder-epochs",
            min=1,
            help="Epochs of the decoder run: a fixed, seeded amount of work (early stopping may "
            "end it sooner), so the figures do not depend on the machine's load.",
        ),
    ] = DEMO_DECODER_EPOCHS,
    quiet: Quiet = False,
) -> None:
    """Simulate 4 subjects x 4 circuits, sync, label + QC, build the dataset, train a decoder.

    Exits 1 when a stage lost trials or the decoder's validation macro-F1 is below the demo's
    floor.
    """
    result = run_demo(
        out,
        seed=seed,
        jobs=jobs,
        decoder_epochs=decoder_epochs,
        show_progress=not quiet,
        say=lambda line, ok: _console.print(
            f"[bold green]✓[/] {line}" if ok else f"[bold red]✗[/] {line}", highlight=False
        ),
    )
    table = Table("stage", "seconds", "result", title="walkit-data demo")
    for name, seconds, summary in result.stages:
        table.add_row(name, f"{seconds:.1f}", summary)
    _console.print(table)
    _console.print(
        f"Everything is in [bold]{out.resolve()}[/]: open {out / 'reports' / 'index.html'} "
        f"for the label QC report, {out / 'dataset' / 'README.md'} for the dataset card."
    )
    for problem in result.problems:
        _console.print(f"[bold red]✗[/] {problem}", highlight=False)
    if not result.ok:
        raise typer.Exit(1)


def register(app: typer.Typer) -> None:
    """Attach `demo`."""
    app.command("demo")(demo)
