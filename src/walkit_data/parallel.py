"""Run one function over many trials in parallel, with a progress bar; a failure costs one.

A disk that refuses writes (full, read-only, no permission) is not a trial's failure: every later
trial would meet it too, so the run stops with the one line of `errors.StorageError`. Workers die
with the main process, even when it is SIGKILLed, and ignore Ctrl-C, which stops them from the
main process.

Inside `walkit_data.cluster.connect(...)` the tasks go to a Dask cluster instead, with the same
outcomes: see `_run_on_cluster`.
"""

from __future__ import annotations

import contextlib
import ctypes
import os
import signal
import sys
import threading
import time
import traceback
from collections.abc import Callable, Iterator, Sequence
from concurrent.futures import FIRST_COMPLETED, Future, ProcessPoolExecutor, wait
from dataclasses import dataclass
from typing import TYPE_CHECKING, Generic, TypeVar

from rich.progress import (
    BarColumn,
    MofNCompleteColumn,
    Progress,
    TextColumn,
    TimeElapsedColumn,
    TimeRemainingColumn,
)

from walkit_data import cluster
from walkit_data.errors import StorageError, WalkitError, storage_error

if TYPE_CHECKING:
    from distributed import Future as DaskFuture

T = TypeVar("T")
R = TypeVar("R")


@dataclass(frozen=True)
class Outcome(Generic[T, R]):
    """What one task gave: its value, or the one-line reason it failed (and the traceback).

    `stops_run` marks a storage error: `run_all` raises it rather than returning outcomes.
    """

    item: T
    value: R | None
    error: str | None = None
    traceback: str | None = None
    stops_run: bool = False

    @property
    def ok(self) -> bool:
        return self.error is None


# Seconds between two looks at the parent pid: the portable guard beside PR_SET_PDEATHSIG.
PARENT_POLL_S = 0.5
_PR_SET_PDEATHSIG = 1  # <linux/prctl.h>
# Seconds a stopped worker has to remove its temporary files before it is killed.
STOP_TIMEOUT_S = 5.0


class _WorkerTracebackError(Exception):
    """The traceback of a task, as text from the worker: the cause of what run_all raises."""


class _StoppedError(BaseException):
    """Raised in a worker's task by SIGTERM: the main process stops the run.

    Not an Exception, so that no task's error handling takes it for a failure of its own.
    """


_running_task = False  # in a worker: inside `func`, where SIGTERM unwinds rather than ends


def _stop_task(signum: int, frame: object) -> None:
    if not _running_task:  # idle, or sending a result: nothing of ours to clean up
        os._exit(1)
    raise _StoppedError(signum)


def _call(func: Callable[[T], R], item: T) -> Outcome[T, R]:
    global _running_task
    try:
        _running_task = True
        try:
            value = func(item)
        finally:
            _running_task = False
        return Outcome(item, value)
    except _StoppedError:
        os._exit(1)  # the task has unwound (its temporary files are gone); nobody waits for it
    except Exception as exc:
        stored = storage_error(exc)
        if stored is not None:
            return Outcome(item, None, stored.one_line(), traceback.format_exc(), stops_run=True)
        if isinstance(exc, WalkitError):
            return Outcome(item, None, exc.one_line(), traceback.format_exc())
        return Outcome(item, None, f"{type(exc).__name__}: {exc}", traceback.format_exc())


def _call_in(cwd: str | None, func: Callable[[T], R], item: T) -> Outcome[T, R]:
    """`_call` on a Dask worker, in the client's working folder (relative paths as given)."""
    cluster.enter(cwd)
    return _call(func, item)


def _die_with_parent(parent_pid: int) -> None:
    """Pool initializer: end this worker when the main process ends, however it ends."""
    # Ctrl-C reaches the whole process group; the main process stops its workers itself, with
    # SIGTERM, which unwinds the task so that its atomic writes remove their temporary files.
    signal.signal(signal.SIGINT, signal.SIG_IGN)
    signal.signal(signal.SIGTERM, _stop_task)
    if sys.platform.startswith("linux"):
        with contextlib.suppress(OSError, AttributeError):
            # The kernel kills this process when the thread that forked it ends. run_all's
            # thread outlives its pool (it waits for the pool's shutdown), so that is the parent.
            ctypes.CDLL(None, use_errno=True).prctl(_PR_SET_PDEATHSIG, signal.SIGKILL, 0, 0, 0)
    watched = os.getppid()  # the main process, or the forkserver that dies with it
    if watched != parent_pid and not _alive(parent_pid):
        os._exit(1)  # the main process died before this worker looked
    threading.Thread(target=_watch_parent, args=(watched,), daemon=True).start()


def _watch_parent(parent_pid: int) -> None:
    # A dead parent's children are re-parented at once (to init or a subreaper), even while
    # the parent is a zombie nobody has reaped: getppid tells, where the pid itself would not.
    while os.getppid() == parent_pid:
        time.sleep(PARENT_POLL_S)
    os._exit(1)


def _alive(pid: int) -> bool:
    try:
        os.kill(pid, 0)
    except ProcessLookupError:
        return False
    except PermissionError:
        return True
    return True


@contextlib.contextmanager
def _worker_pool(jobs: int) -> Iterator[ProcessPoolExecutor]:
    """A process pool whose workers die with this process; on any exception, stopped at once."""
    pool = ProcessPoolExecutor(
        max_workers=jobs, initializer=_die_with_parent, initargs=(os.getpid(),)
    )
    try:
        yield pool
    except BaseException:
        # Ctrl-C or a stopping error: drop the queued tasks and end the running ones now,
        # rather than waiting for every trial to finish (what the pool's own exit does).
        workers = list((pool._processes or {}).values())
        results = pool._result_queue  # shutdown drops these two
        manager = getattr(pool, "_executor_manager_thread", None)
        pool.shutdown(wait=False, cancel_futures=True)
        for worker in workers:
            worker.terminate()
        for worker in workers:
            worker.join(timeout=STOP_TIMEOUT_S)
            if worker.is_alive():
                worker.kill()
                worker.join()
        # A worker stopped while sending its result leaves half a message in the result pipe:
        # the pool's manager thread would wait for the rest, and this interpreter's exit for
        # that thread. With the workers gone, this is the pipe's last writer: closed, the
        # manager's read ends.
        writer = getattr(results, "_writer", None)
        if writer is not None:
            writer.close()
        # Let the manager finish tearing the pool down: at exit, Python 3.11 would wake it
        # while it closes its pipes and print an ignored EBADF.
        if manager is not None:
            manager.join(timeout=STOP_TIMEOUT_S)
        raise
    pool.shutdown()


def _raise_if_stopping(outcome: Outcome[T, R]) -> None:
    if outcome.stops_run:
        raise StorageError(outcome.error or "storage error") from _WorkerTracebackError(
            outcome.traceback
        )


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
        func: a picklable top-level function; it raises to fail its item only (a storage
            error, though, stops the run: see the module's docstring).
        items: the work items (picklable).
        jobs: worker processes; 1 runs in this process. Ignored inside
            `walkit_data.cluster.connect`, where the cluster's workers run the tasks.
        description: text beside the progress bar.
        label: how an item is named in the bar.
        show_progress: draw the bar.

    Returns:
        One Outcome per item, in the order of `items`.

    Raises:
        StorageError: a task met a full, read-only or forbidden file system; the tasks still
            running are stopped and the queued ones dropped.
    """
    outcomes: dict[int, Outcome[T, R]] = {}
    with progress_bar(disable=not show_progress) as progress:
        task = progress.add_task(description, total=len(items))
        on_cluster = cluster.active()
        if on_cluster is not None and items:

            def advance(index: int) -> None:
                progress.update(task, description=f"{description} {label(items[index])}")
                progress.advance(task)

            outcomes = _run_on_cluster(on_cluster, func, items, advance)
        elif jobs <= 1 or len(items) <= 1:
            for index, item in enumerate(items):
                progress.update(task, description=f"{description} {label(item)}")
                outcomes[index] = _call(func, item)
                _raise_if_stopping(outcomes[index])
                progress.advance(task)
        else:
            with _worker_pool(jobs) as pool:
                pending: dict[Future[Outcome[T, R]], int] = {
                    pool.submit(_call, func, item): index for index, item in enumerate(items)
                }
                while pending:
                    done, _ = wait(pending, return_when=FIRST_COMPLETED)
                    for future in done:
                        index = pending.pop(future)
                        outcomes[index] = future.result()
                        _raise_if_stopping(outcomes[index])
                        progress.update(task, description=f"{description} {label(items[index])}")
                        progress.advance(task)
        progress.update(task, description=description)
    return [outcomes[index] for index in range(len(items))]


def _run_on_cluster(
    on: cluster.Cluster,
    func: Callable[[T], R],
    items: Sequence[T],
    advance: Callable[[int], None],
) -> dict[int, Outcome[T, R]]:
    """Submit every item to the Dask cluster and collect the outcomes as they complete.

    A task whose worker dies is rerun by the scheduler on another worker (its trial's
    temporaries are swept once the run is over); one that kills every worker it meets fails its
    trial only. Ctrl-C or a storage error cancels what was submitted.
    """
    from distributed import as_completed

    futures: dict[DaskFuture[Outcome[T, R]], int] = {
        on.client.submit(
            _call_in, on.cwd, func, item, pure=False, retries=cluster.TASK_RETRIES
        ): index
        for index, item in enumerate(items)
    }
    outcomes: dict[int, Outcome[T, R]] = {}
    try:
        for future in as_completed(futures):
            index = futures[future]
            outcomes[index] = _collected(future, items[index])
            _raise_if_stopping(outcomes[index])
            advance(index)
    except BaseException:
        on.client.cancel(list(futures), force=True)
        raise
    now = on.worker_addresses()
    if now != on.workers_seen:  # a worker died (or joined): a killed task may have left files
        on.sweep_temporaries()
        on.workers_seen = now
    return outcomes


def _collected(future: DaskFuture[Outcome[T, R]], item: T) -> Outcome[T, R]:
    """The task's outcome; a task Dask itself gave up on fails its item with one line."""
    from distributed import KilledWorker

    try:
        return future.result()
    except KilledWorker as exc:
        reason = (
            f"the worker process died running this task {exc.allowed_failures + 1} times "
            f"(the last on {exc.last_worker.address}): out of memory, or killed?"
        )
        return Outcome(item, None, reason, traceback.format_exc())
    except Exception as exc:
        return Outcome(item, None, f"{type(exc).__name__}: {exc}", traceback.format_exc())
