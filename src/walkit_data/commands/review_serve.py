"""`walkit-data review [synced/] [--reports reports/] [--port 8765] [--host 127.0.0.1]
[--author NAME]`: serve.

The `review` command group also has subcommands (`review import-elan`), so its optional synced
folder cannot be a click argument of the group (it would swallow the subcommand's name):
`ReviewGroup` turns a leading path that is not a subcommand into the hidden `--synced` option.
"""

from __future__ import annotations

import signal
from pathlib import Path
from typing import Annotated, Any, Final

import typer
from typer.core import TyperGroup

from walkit_data.commands.options import REPORTS, SYNCED
from walkit_data.stage_inputs import FolderKind, require_input

DEFAULT_PORT: Final = 8765
DEFAULT_HOST: Final = "127.0.0.1"
_VALUE_OPTIONS: Final = frozenset({"--reports", "--port", "--host", "--synced", "--author"})


class ReviewGroup(TyperGroup):
    """The review group: `review [synced/] [options]` serves, `review <subcommand> ...` runs it."""

    def parse_args(self, ctx: Any, args: list[str]) -> list[str]:
        position = 0
        while position < len(args):
            token = args[position]
            if token in self.commands:
                break  # a subcommand: its own arguments follow
            if token.startswith("-"):
                position += 2 if token in _VALUE_OPTIONS else 1
                continue
            args = [*args[:position], "--synced", token, *args[position + 1 :]]
            break
        result: list[str] = super().parse_args(ctx, args)
        return result


def serve(
    synced: Path, reports: Path, *, port: int, host: str, author: str, verbose: bool = False
) -> None:
    """Serve the review pages until Ctrl-C or SIGTERM (both stop it cleanly, exit 0).

    Raises:
        OutputRefusedError: the port cannot be bound (in use, or not allowed).
    """
    from walkit_data.errors import OutputRefusedError
    from walkit_data.review.server import make_server, start_url

    reports_folder = reports if reports.is_dir() else None
    try:
        server = make_server(
            synced, reports_folder, host=host, port=port, author=author, verbose=verbose
        )
    except OSError as exc:
        raise OutputRefusedError(
            f"cannot listen on {host}:{port}: {exc.strerror or exc} (choose another --port)"
        ) from exc
    url = start_url(server)
    if server.site.tokened_reads:
        _say(f"review: serving {synced} on {url} (open this address: it carries the token)")
    else:
        _say(f"review: serving {synced} on {url} (Ctrl-C stops)")
    _say(f"review: corrections saved from the page are signed {author} (--author NAME to change)")
    if reports_folder is None:
        _say(f"review: no QC report at {reports}: the queue shows no verdicts")
    previous = signal.signal(signal.SIGTERM, _interrupt)
    try:
        server.serve_forever()
    except KeyboardInterrupt:
        _say("review: stopped")
    finally:
        signal.signal(signal.SIGTERM, previous)
        server.server_close()
        server.site.frames.close()


def _interrupt(signum: int, frame: object) -> None:
    raise KeyboardInterrupt


def _say(line: str) -> None:
    # Flushed: the address must reach a pipe (a test, a launcher) while the server runs.
    print(line, flush=True)


def review_callback(
    ctx: typer.Context,
    # Given as the first argument, `walkit-data review synced/`: ReviewGroup makes it --synced.
    synced: Annotated[Path, typer.Option("--synced", hidden=True)] = SYNCED,
    reports: Annotated[
        Path, typer.Option("--reports", help="The QC report folder (from `walkit-data label-qc`).")
    ] = REPORTS,
    port: Annotated[
        int, typer.Option("--port", min=0, max=65535, help="TCP port (0: any free).")
    ] = DEFAULT_PORT,
    host: Annotated[
        str,
        typer.Option(
            "--host",
            help="Address to bind; on any other than 127.0.0.1 every request needs the token of "
            "the address printed at start.",
        ),
    ] = DEFAULT_HOST,
    author: Annotated[
        str | None,
        typer.Option(
            "--author",
            help="Who the corrections saved from the page are by (default: your user name).",
        ),
    ] = None,
    verbose: Annotated[
        bool,
        typer.Option("--verbose", "-v", help="Log every request; a failed request's traceback."),
    ] = False,
) -> None:
    """Serve the QC report and a review page per trial (`walkit-data review [synced/]`).

    Open the printed address in a browser; Ctrl-C stops the server.
    """
    if ctx.invoked_subcommand is not None:
        return
    # Checked here, not as the option's callback: a subcommand does not need synced/.
    require_input(synced, FolderKind.SYNCED, stage="review")
    if reports.exists():  # optional: without it the queue shows no verdicts
        require_input(reports, FolderKind.REPORTS, stage="review --reports")
    root_verbose = bool(ctx.find_root().params.get("verbose"))
    serve(
        synced,
        reports,
        port=port,
        host=host,
        author=who(author),
        verbose=verbose or root_verbose,
    )


def who(author: str | None) -> str:
    """The author of a person's corrections: `--author`, else the user's name from the
    environment (`formats.review.user_name`).

    Raises:
        typer.BadParameter: neither gives a name (a usage error: pass --author).
    """
    from walkit_data.formats.review import user_name

    if author is not None:
        if not author.strip():
            raise typer.BadParameter("must name a person", param_hint="--author")
        return author.strip()
    name = user_name()
    if name is None:
        raise typer.BadParameter(
            "cannot tell who you are from the environment: pass --author NAME",
            param_hint="--author",
        )
    return name
