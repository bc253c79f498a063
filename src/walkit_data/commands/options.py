"""Options shared by several stage commands, defined once."""

from __future__ import annotations

import contextlib
from collections.abc import Iterator, Sequence
from pathlib import Path
from typing import Annotated

import typer

from walkit_data.cluster import SCHEDULER_ENV, ClusterError, local_workers


def _valid_scheduler(value: str | None) -> str | None:
    if not value:
        return None
    try:
        local_workers(value)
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
        "a scheduler file (.json), or local:N for a LocalCluster of N worker processes. "
        "Needs the [dask] extra; inputs and outputs must be on a file system every worker sees.",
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
