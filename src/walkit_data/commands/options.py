"""Options shared by several stage commands, defined once.

A command declares `jobs: Jobs = DEFAULT_JOBS`, `quiet: Quiet = False` and so on; the spelling,
help and bounds live here only. Where the help must name the command's own folder, a factory
gives the declaration: `out: Annotated[Path, out_option("The synced/ folder.")] = SYNCED`,
`force: Annotated[bool, force_option("a synced/ folder", "raw/")] = False`. Every command
declares its parameters one way, `name: Annotated[T, ...] = default`; tests/test_cli_options.py
fails on a `--out`, `--force` or `--quiet` declared anywhere else.

Keep this module light (no numpy, no stage imports): typer builds every command's options at
start-up, and a bad value must fail before a heavy import.
"""

from __future__ import annotations

import contextlib
import weakref
from collections.abc import Iterator, Sequence
from pathlib import Path
from typing import Annotated, Final

import typer
from typer.models import ArgumentInfo, OptionInfo

from walkit_data.cluster import SCHEDULER_ENV, ClusterError, check_scheduler
from walkit_data.contracts import DEFAULT_TEST_SUBJECTS, DEFAULT_VAL_SUBJECTS

# One default for every stage: two workers are a gain on any machine and safe on a laptop.
DEFAULT_JOBS: Final = 2

Jobs = Annotated[
    int,
    typer.Option(
        "--jobs",
        "-j",
        min=1,
        help="Worker processes (at most one per trial to do and 4 per CPU: more would wait).",
    ),
]

# The declarations made here, for declared_here(); weak: typer keeps copies, and a factory's
# declaration lives only while the annotation that called it is being read.
_DECLARED: Final[weakref.WeakSet[OptionInfo]] = weakref.WeakSet()


def _declare(*decls: str, help: str) -> OptionInfo:
    info: OptionInfo = typer.Option(*decls, help=help)
    _DECLARED.add(info)
    return info


def declared_here(info: object) -> bool:
    """Whether `info` (an `Annotated` parameter's typer metadata) was declared by this module."""
    return isinstance(info, OptionInfo) and info in _DECLARED


# The folders the stages read and write, where a command takes them by default.
RAW: Final = Path("raw")
SYNCED: Final = Path("synced")
REPORTS: Final = Path("reports")
DATASET: Final = Path("dataset")
ELAN: Final = Path("elan")


def folder_argument(help: str) -> ArgumentInfo:
    """The positional folder a command reads: `synced: Annotated[Path, folder_argument(...)] =
    SYNCED`, its default one of the folders above."""
    info: ArgumentInfo = typer.Argument(help=help)
    return info


def out_option(help: str, *, short: bool = True) -> OptionInfo:
    """`--out`/`-o`, the folder (or, for the decoder, results) a command writes.

    `short=False`: `--out` alone (simulate's, which never had `-o`).
    """
    return _declare("--out", *(("-o",) if short else ()), help=help)


def force_option(folder: str, source: str, *, also: str = "") -> OptionInfo:
    """`--force`: take over an output folder that the same stage wrote from another input.

    That is what every `--force` does (`ownership.own_output`); `also` says what else it does in
    this command, e.g. "redo the trials that are up to date":
    "Take over a synced/ folder written from another raw/; also redo the trials that are up to
    date."
    """
    extra = f"; also {also}" if also else ""
    return _declare("--force", help=f"Take over {folder} written from another {source}{extra}.")


Quiet = Annotated[bool, _declare("--quiet", "-q", help="No progress bars.")]

ProtocolFile = Annotated[
    Path | None,
    typer.Option(
        "--protocol", "-p", exists=True, dir_okay=False, help="Protocol TOML (default: WALKit)."
    ),
]

# The spelling build-balanced and the exports had before `--quiet`: kept, hidden, so scripts
# that pass it still run.
LegacyProgress = Annotated[
    bool, typer.Option("--progress/--no-progress", hidden=True, help="Old form of --quiet.")
]


def show_progress(quiet: bool, progress: bool = True) -> bool:
    """Whether to draw progress bars, from `--quiet` and the hidden `--no-progress`."""
    return progress and not quiet


def _subject_list(subjects: Sequence[int]) -> str:
    return ",".join(str(subject) for subject in subjects)


def parse_subjects(text: str) -> tuple[int, ...]:
    """Subject numbers from `8,11,15` (an `S` prefix allowed: `S08,S11`); `` gives none."""
    try:
        return tuple(int(part.strip().lstrip("Ss")) for part in text.split(",") if part.strip())
    except ValueError as exc:
        raise typer.BadParameter(f"expected subject numbers like 8,11,15, got {text!r}") from exc


def parse_names(text: str) -> tuple[str, ...]:
    """The names of a comma-separated list, blanks dropped."""
    return tuple(name.strip() for name in text.split(",") if name.strip())


DEFAULT_TEST: Final = _subject_list(DEFAULT_TEST_SUBJECTS)
DEFAULT_VAL: Final = _subject_list(DEFAULT_VAL_SUBJECTS)
TestSubjects = Annotated[
    str, typer.Option("--test-subjects", help="Test subjects, comma-separated.")
]
ValSubjects = Annotated[
    str, typer.Option("--val-subjects", help="Validation subjects, comma-separated.")
]


def _valid_scheduler(value: str | None) -> str | None:
    if not value:
        return None
    try:
        check_scheduler(value)  # a malformed address is a usage error, before any connection
    except ClusterError as exc:
        raise typer.BadParameter(exc.reason) from exc
    return value


Scheduler = Annotated[
    str | None,
    typer.Option(
        "--scheduler",
        envvar=SCHEDULER_ENV,
        show_envvar=True,
        callback=_valid_scheduler,
        help="Run the per-trial work on a Dask cluster: a scheduler address (tcp://host:8786), "
        "a scheduler file (.json), or local:N for a LocalCluster of N worker processes (at most "
        "one per trial to do and 4 per CPU). "
        "Needs the \\[dask] extra; inputs and outputs must be on a file system every worker sees.",
    ),
]


@contextlib.contextmanager
def per_trial_work(
    scheduler: str | None, *, inputs: Sequence[Path | None], outputs: Sequence[Path]
) -> Iterator[None]:
    """Run the enclosed stage's per-trial work on `scheduler`'s cluster, or locally without one."""
    if not scheduler:
        yield
        return
    from walkit_data.cluster import connect

    with connect(scheduler, inputs=[p for p in inputs if p is not None], outputs=outputs):
        yield
