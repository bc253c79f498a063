"""The `walkit-data` command line: a thin typer app; each stage registers its commands."""

from __future__ import annotations

import sys

import typer
from rich.console import Console
from rich.markup import escape

from walkit_data import commands
from walkit_data.errors import OutputRefusedError, WalkitError

app = typer.Typer(
    name="walkit-data",
    help="Smart-walker recordings to labelled datasets for human motion decoding.",
    no_args_is_help=True,
    pretty_exceptions_enable=False,
    add_completion=False,
)
_state = {"verbose": False}
_stderr = Console(stderr=True)


@app.callback()
def _global_options(
    verbose: bool = typer.Option(False, "--verbose", "-v", help="Show tracebacks on errors."),
) -> None:
    _state["verbose"] = verbose


commands.register_all(app)


def main() -> None:
    """Entry point of the console script: one line per error, the traceback with --verbose."""
    _state["verbose"] = "--verbose" in sys.argv[1:] or "-v" in sys.argv[1:]
    try:
        app()
    except WalkitError as exc:
        if _state["verbose"]:
            _stderr.print_exception()
        _stderr.print(
            f"[bold red]error:[/] {escape(exc.one_line())}", highlight=False, soft_wrap=True
        )
        sys.exit(2 if isinstance(exc, OutputRefusedError) else 1)
    except KeyboardInterrupt:
        _stderr.print("[bold red]interrupted[/]")
        sys.exit(130)


if __name__ == "__main__":
    main()
