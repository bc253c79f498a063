"""The `walkit-data` command line: a thin typer app; each stage registers its commands.

Exit status: 0 all ok; 1 some trials failed, an input is invalid or the disk refused a write;
2 usage (bad options, an input path that does not exist or is another stage's folder, split
subjects the input lacks, an output folder refused); 130 Ctrl-C.
"""

from __future__ import annotations

import sys

import typer
from rich.console import Console
from rich.markup import escape
from typer._click.exceptions import ClickException

from walkit_data import commands
from walkit_data.errors import (
    InputMissingError,
    OutputRefusedError,
    UsageError,
    WalkitError,
    storage_error,
)

EXIT_FAILED = 1
EXIT_USAGE = 2
EXIT_INTERRUPTED = 130  # 128 + SIGINT, what shells report for Ctrl-C

app = typer.Typer(
    name="walkit-data",
    help="Smart-walker recordings to labelled datasets for human motion decoding.",
    no_args_is_help=True,
    pretty_exceptions_enable=False,
    add_completion=True,  # --install-completion / --show-completion for bash, zsh, fish
)
_state = {"verbose": False}
_stderr = Console(stderr=True)


def _version() -> str:
    """The installed distribution's version; the package's own where it is not installed."""
    from importlib.metadata import PackageNotFoundError, version

    try:
        return version("walkit-data")
    except PackageNotFoundError:
        from walkit_data import __version__

        return __version__


def _print_version(wanted: bool) -> None:
    if wanted:
        typer.echo(f"walkit-data {_version()}")
        raise typer.Exit()


@app.callback()
def _global_options(
    verbose: bool = typer.Option(False, "--verbose", "-v", help="Show tracebacks on errors."),
    version: bool = typer.Option(
        False,
        "--version",
        callback=_print_version,
        is_eager=True,
        expose_value=False,
        help="Print the version and exit.",
    ),
) -> None:
    _state["verbose"] = verbose


commands.register_all(app)


def main() -> None:
    """Entry point of the console script: one line per error, the traceback with --verbose."""
    _state["verbose"] = "--verbose" in sys.argv[1:] or "-v" in sys.argv[1:]
    sys.exit(_run())


def _run() -> int:
    # Not standalone: typer would print click's errors and exit itself, and turn Ctrl-C into a
    # silent exit 130; here every ending gets its exit status and its one line.
    try:
        code = app(standalone_mode=False)
    except ClickException as exc:  # usage errors, in typer's own format
        # Imported here: its Markdown renderer costs every command a tenth of a second.
        from typer import rich_utils

        rich_utils.rich_format_error(exc)
        return exc.exit_code
    except (KeyboardInterrupt, typer.Abort):
        return _interrupted()
    except Exception as exc:
        return _report(exc)
    if code == EXIT_INTERRUPTED:  # typer's KeyboardInterrupt handler gives Exit(130)
        return _interrupted()
    return code if isinstance(code, int) else 0


def _interrupted() -> int:
    _stderr.print("[bold red]interrupted:[/] rerun to resume", highlight=False)
    return EXIT_INTERRUPTED


def _report(exc: Exception) -> int:
    """Show `exc` as one line (after its traceback with --verbose); its exit status."""
    stored = storage_error(exc)
    code = EXIT_FAILED
    if stored is not None:
        message = stored.one_line()
    elif isinstance(exc, WalkitError):
        message = exc.one_line()
        if isinstance(exc, InputMissingError | OutputRefusedError | UsageError):
            code = EXIT_USAGE
    else:
        message = f"{type(exc).__name__}: {exc}"
        if not _state["verbose"]:
            message += " (rerun with --verbose for the traceback)"
    if _state["verbose"]:
        _stderr.print_exception()
    _stderr.print(f"[bold red]error:[/] {escape(message)}", highlight=False, soft_wrap=True)
    return code


if __name__ == "__main__":
    main()
