"""Run one function over many trials in parallel, with a progress bar; a failure costs one."""

from __future__ import annotations

import traceback
from collections.abc import Callable, Sequence
from concurrent.futures import FIRST_COMPLETED, Future, ProcessPoolExecutor, wait
from dataclasses import dataclass
from typing import Generic, TypeVar

from rich.progress import (
    BarColumn,
    MofNCompleteColumn,
    Progress,
    TextColumn,
    TimeElapsedColumn,
    TimeRemainingColumn,
)

from walkit_data.errors import WalkitError

T = TypeVar("T")
R = TypeVar("R")


@dataclass(frozen=True)
class Outcome(Generic[T, R]):
    """What one task gave: its value, or the one-line reason it failed (and the traceback)."""

    item: T
    value: R | None
    error: str | None = None
    traceback: str | None = None

    @property
    def ok(self) -> bool:
        return self.error is None


def _call(func: Callable[[T], R], item: T) -> Outcome[T, R]:
    try:
        return Outcome(item, func(item))
    except WalkitError as exc:
        return Outcome(item, None, exc.one_line(), traceback.format_exc())
    except Exception as exc:
        return Outcome(item, None, f"{type(exc).__name__}: {exc}", traceback.format_exc())


def progress_bar(*, transient: bool = False, disable: bool = False) -> Progress:
    """The project's progress bar: description, bar, n/N, elapsed, remaining."""
    return Progress(
        TextColumn("[bold]{task.description}"),
        BarColumn(),
        MofNCompleteColumn(),
        TimeElapsedColumn(),
        TimeRemainingColumn(),
        transient=transient,
        disable=disable,
    )


def run_all(
    func: Callable[[T], R],
    items: Sequence[T],
    *,
    jobs: int = 1,
    description: str = "working",
    label: Callable[[T], str] = str,
    show_progress: bool = True,
) -> list[Outcome[T, R]]:
    """Apply `func` to every item (in `jobs` processes) and return the outcomes in item order.

    Args:
        func: a picklable top-level function; it raises to fail its item only.
        items: the work items (picklable).
        jobs: worker processes; 1 runs in this process.
        description: text beside the progress bar.
        label: how an item is named in the bar.
        show_progress: draw the bar.

    Returns:
        One Outcome per item, in the order of `items`.
    """
    outcomes: dict[int, Outcome[T, R]] = {}
    with progress_bar(disable=not show_progress) as progress:
        task = progress.add_task(description, total=len(items))
        if jobs <= 1 or len(items) <= 1:
            for index, item in enumerate(items):
                progress.update(task, description=f"{description} {label(item)}")
                outcomes[index] = _call(func, item)
                progress.advance(task)
        else:
            with ProcessPoolExecutor(max_workers=jobs) as pool:
                pending: dict[Future[Outcome[T, R]], int] = {
                    pool.submit(_call, func, item): index for index, item in enumerate(items)
                }
                while pending:
                    done, _ = wait(pending, return_when=FIRST_COMPLETED)
                    for future in done:
                        index = pending.pop(future)
                        outcomes[index] = future.result()
                        progress.update(task, description=f"{description} {label(items[index])}")
                        progress.advance(task)
        progress.update(task, description=description)
    return [outcomes[index] for index in range(len(items))]
