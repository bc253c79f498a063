"""Run one function over many trials in parallel, with a progress bar; a failure costs one.

A disk that refuses writes (full, read-only, no permission) is not a trial's failure: every later
trial would meet it too, so the run stops with the one line of `errors.StorageError`. Workers die
with the main process, even when it is SIGKILLed, and ignore Ctrl-C, which stops them from the
main process.

Inside `walkit_data.cluster.connect(...)` the tasks go to a Dask cluster instead, with the same
outcomes: see `_run_on_cluster`.

No run starts more workers than it has tasks, nor more than `cpus.WORKERS_PER_CPU` per usable
CPU (`cpus.worker_limit`): more processes than that only wait for a CPU and take memory
(`-j 100000` once started 4 144 of them). The cap is said once on the console.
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
from collections.abc import Callable, Iterator, Mapping, Sequence
from concurrent.futures import (
    FIRST_COMPLETED,
    CancelledError,
    Future,
    ProcessPoolExecutor,
    wait,
)
from dataclasses import dataclass
from typing import TYPE_CHECKING, Any, Generic, TypeVar

from rich.console import Console
from rich.progress import (
    BarColumn,
    MofNCompleteColumn,
    Progress,
    TextColumn,
    TimeElapsedColumn,
    TimeRemainingColumn,
)

from walkit_data import atomic, cluster, cpus
from walkit_data.errors import StorageError, WalkitError, storage_error

if TYPE_CHECKING:
    from distributed import Future as DaskFuture

T = TypeVar("T")
R = TypeVar("R")


@dataclass(frozen=True)
class Outcome(Generic[T, R]):
    """What one task gave: its value, or the one-line reason it failed (and the traceback).

    `stops_run` marks a storage error: `run_all` raises it rather than returning outcomes;
    `refused` a cluster worker that runs other versions than the client (a `ClusterError`).
    """

    item: T
    value: R | None
    error: str | None = None
    traceback: str | None = None
    stops_run: bool = False
    refused: bool = False

    @property
    def ok(self) -> bool:
        return self.error is None


# Seconds between two looks at the parent pid: the portable guard beside PR_SET_PDEATHSIG.
PARENT_POLL_S = 0.5
_PR_SET_PDEATHSIG = 1  # <linux/prctl.h>
# Seconds a stopped worker has to remove its temporary files before it is killed.
STOP_TIMEOUT_S = 5.0
# Seconds between two looks at a stopped cluster run's tasks.
STOP_POLL_S = 0.2


_said: set[str] = set()  # the cap lines already said by this process


def capped_workers(requested: int, tasks: int, *, option: str) -> int:
    """How many workers to start for `tasks` when `requested` were asked for (with `option`).

    At most one per task and `cpus.worker_limit()`; when that is fewer than asked (and more than one
    task is to do: one task runs in this process anyway), one line says so, once per command.
    """
    limit = cpus.worker_limit()
    count = max(1, min(requested, tasks, limit))
    if count < requested and (tasks > 1 or requested > limit):
        if requested > limit and tasks > limit:
            why = f"at most {cpus.WORKERS_PER_CPU} per CPU, {cpus.usable_cpus()} CPUs here"
        else:
            why = f"{tasks} trial{'s' if tasks != 1 else ''} to do"
        processes = f"{count} worker process{'es' if count != 1 else ''}"
        if option not in _said:
            _said.add(option)
            Console(stderr=True).print(
                f"[yellow]workers:[/] {option}: {processes}, not {requested} ({why})",
                highlight=False,
                soft_wrap=True,
            )
    return count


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


# On a Dask worker: the names of the tasks of each run that are running in this process.
_running_here: dict[str, list[str]] = {}


_versions_here: list[dict[str, str]] = []  # on a worker: its environment's, once


def _call_in(
    run: str,
    cwd: str | None,
    func: Callable[[T], R],
    item: T,
    name: str,
    versions: Mapping[str, str],
) -> Outcome[T, R]:
    """`_call` on a Dask worker, in the client's working folder (relative paths as given).

    The task writes its temporaries under the client's run id; once the client stops the run
    (`_request_stop`), it does not start, or unwinds at its next write (`atomic.RunStopped`,
    its temporaries removed on the way), and the client sees it end in `_running_tasks`. A
    worker whose versions are not the client's `versions` (one that joined after the check at
    connect) refuses the task.
    """
    atomic.adopt_run(run)
    running = _running_here.setdefault(run, [])
    running.append(name)
    try:
        if atomic.is_stopped(run):
            return Outcome(item, None, "stopped before it started")
        if not _versions_here:
            _versions_here.append(cluster.environment_versions())
        mismatch = cluster.version_mismatch(versions, _versions_here[0])
        if mismatch is not None:
            return Outcome(item, None, cluster.refusal(_this_worker(), mismatch), refused=True)
        cluster.enter(cwd)
        try:
            return _call(func, item)
        except atomic.RunStopped:
            return Outcome(item, None, "stopped")
    finally:
        running.remove(name)


def _this_worker() -> str:
    from distributed import get_worker

    try:
        return str(get_worker().address)
    except ValueError:  # not in a worker's task
        return "?"


def _request_stop(run: str) -> None:
    """On a Dask worker (from the client): every later write of `run`'s tasks stops them."""
    atomic.request_stop(run)


def _running_tasks(run: str) -> list[str]:
    """On a Dask worker (from the client): the names of `run`'s tasks running there."""
    return list(_running_here.get(run, ()))


def _die_with_parent(parent_pid: int, run: str) -> None:
    """Pool initializer: end this worker when the main process ends, however it ends."""
    atomic.adopt_run(run)  # temporaries carry the run's id, whatever the start method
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
        max_workers=jobs, initializer=_die_with_parent, initargs=(os.getpid(), atomic.run_id())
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
        jobs: worker processes; 1 runs in this process; never more than the items nor
            `cpus.worker_limit()` (said once). Ignored inside `walkit_data.cluster.connect`, where
            the cluster's workers run the tasks.
        description: text beside the progress bar.
        label: how an item is named in the bar.
        show_progress: draw the bar.

    Returns:
        One Outcome per item, in the order of `items`.

    Raises:
        StorageError: a task met a full, read-only or forbidden file system; the tasks still
            running are stopped and the queued ones dropped.
        ClusterError: the Dask scheduler was lost mid-run.
    """
    outcomes: dict[int, Outcome[T, R]] = {}
    on_cluster = cluster.active() if items else None
    if on_cluster is not None and not on_cluster.started:
        # Before the bar: the cap's line, and the workers' start, come first.
        requested = on_cluster.local_workers or 1
        on_cluster.start_local(
            capped_workers(requested, len(items), option=f"--scheduler {on_cluster.scheduler}")
        )
    elif on_cluster is None and jobs > 1 and len(items) > 1:
        jobs = capped_workers(jobs, len(items), option="--jobs")
    with progress_bar(disable=not show_progress) as progress:
        task = progress.add_task(description, total=len(items))
        if on_cluster is not None:

            def advance(index: int) -> None:
                progress.update(task, description=f"{description} {label(items[index])}")
                progress.advance(task)

            outcomes = _run_on_cluster(on_cluster, func, items, label, advance)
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
    label: Callable[[T], str],
    advance: Callable[[int], None],
) -> dict[int, Outcome[T, R]]:
    """Submit every item to the Dask cluster and collect the outcomes as they complete.

    A task whose worker dies is rerun by the scheduler on another worker (the temporaries the
    killed one left, named with this run's id, are swept once the run is over); one that kills
    every worker it meets fails its trial only. Ctrl-C or a storage error stops the run: the
    queued tasks are cancelled and the running ones told to stop at their next write, and this
    returns (raising) only once they have ended (`_stop_and_wait`), so that nothing writes
    after the command's lock is released. A lost scheduler is one `ClusterError`.
    """
    from distributed import as_completed

    client = on.client
    versions = cluster.environment_versions()
    futures: dict[DaskFuture[Outcome[T, R]], int] = {
        client.submit(
            _call_in, on.run, on.cwd, func, item, label(item), versions, pure=False,
            retries=cluster.TASK_RETRIES,
        ): index
        for index, item in enumerate(items)
    }  # fmt: skip
    outcomes: dict[int, Outcome[T, R]] = {}
    try:
        for future in as_completed(futures):
            index = futures[future]
            outcomes[index] = _collected(on, future, items[index], len(items) - len(outcomes))
            if outcomes[index].refused:
                raise cluster.ClusterError(outcomes[index].error or "worker refused")
            _raise_if_stopping(outcomes[index])
            advance(index)
    except ClusterLostError:
        raise
    except BaseException as exc:
        _stop_and_wait(on, list(futures), interrupted=isinstance(exc, KeyboardInterrupt))
        raise
    now = on.worker_addresses()
    if now != on.workers_seen:  # a worker died (or joined): a killed task may have left files
        on.sweep_temporaries()
        on.workers_seen = now
    return outcomes


class ClusterLostError(cluster.ClusterError):
    """The client lost its Dask scheduler mid-run: the run stops, with one line."""


def _stop_and_wait(
    on: cluster.Cluster, futures: Sequence[DaskFuture[Any]], *, interrupted: bool
) -> None:
    """Stop the run's tasks and wait until none is running; a second Ctrl-C stops waiting.

    Raises:
        KeyboardInterrupt: Ctrl-C was pressed (again) while waiting.
    """
    say = Console(stderr=True)
    client = on.client
    outputs = ", ".join(str(path) for path in on.outputs) or "the outputs"
    with _counting_interrupts() as pressed:
        try:
            client.run(_request_stop, on.run)  # first: a task that starts from now on does not
            client.cancel(list(futures), force=True)
            running = _running_on(client, on.run)
        except Exception as exc:  # the scheduler is gone: nobody can tell the workers
            say.print(
                f"[bold yellow]warning:[/] cannot reach the Dask scheduler to stop the tasks "
                f"({type(exc).__name__}): the running ones may still write into {outputs}",
                highlight=False,
                soft_wrap=True,
            )
            return
        if running:
            say.print(
                f"[yellow]stopping:[/] waiting for {len(running)} running task"
                f"{'s' if len(running) != 1 else ''} to end ({', '.join(sorted(running))})"
                + ("; Ctrl-C again to stop waiting" if interrupted else ""),
                highlight=False,
                soft_wrap=True,
            )
        try:
            while running and not pressed:
                time.sleep(STOP_POLL_S)
                running = _running_on(client, on.run)
        except Exception as exc:
            say.print(
                f"[bold yellow]warning:[/] lost the Dask scheduler while waiting "
                f"({type(exc).__name__}): {', '.join(sorted(running))} may still write into "
                f"{outputs}",
                highlight=False,
                soft_wrap=True,
            )
            return
    if running and pressed:
        tasks = ", ".join(sorted(running))
        if on.local:
            line = (
                f"the local workers are stopped now: {tasks} may be left half-done "
                "(their temporaries are removed)"
            )
        else:
            line = (
                f"{tasks} may still write into {outputs} until their tasks end, after this "
                "command has released the folder"
            )
        say.print(f"[bold yellow]stopped waiting:[/] {line}", highlight=False, soft_wrap=True)
        raise KeyboardInterrupt


@contextlib.contextmanager
def _counting_interrupts() -> Iterator[list[int]]:
    """While the block runs, Ctrl-C is counted (the list grows) instead of raising."""
    pressed: list[int] = []
    if threading.current_thread() is not threading.main_thread():
        yield pressed  # signal handlers belong to the main thread: Ctrl-C raises there
        return
    previous = signal.signal(signal.SIGINT, lambda signum, frame: pressed.append(signum))
    try:
        yield pressed
    finally:
        signal.signal(signal.SIGINT, previous)


def _running_on(client: Any, run: str) -> list[str]:
    """`trial on worker` for every task of `run` still running on the cluster."""
    answers: dict[str, list[str]] = client.run(_running_tasks, run, on_error="ignore")
    return [f"{name} on {address}" for address, names in answers.items()
            if isinstance(names, list) for name in names]  # fmt: skip


def _collected(
    on: cluster.Cluster, future: DaskFuture[Outcome[T, R]], item: T, left: int
) -> Outcome[T, R]:
    """The task's outcome; a task Dask itself gave up on fails its item with one line.

    Raises:
        ClusterLostError: the scheduler is gone (the task was cancelled because of it).
    """
    from distributed import KilledWorker

    try:
        return future.result()
    except KilledWorker as exc:
        reason = (
            f"the worker process died running this task {exc.allowed_failures + 1} times "
            f"(the last on {exc.last_worker.address}): out of memory, or killed?"
        )
        return Outcome(item, None, reason, traceback.format_exc())
    except (CancelledError, OSError) as exc:
        # Nothing of ours cancels a future that is still collected: the scheduler went away
        # (distributed's FutureCancelledError, reason scheduler-connection-lost).
        if isinstance(exc, CancelledError) or on.client.status != "running":
            outputs = ", ".join(str(path) for path in on.outputs) or "the outputs"
            raise ClusterLostError(
                f"lost the Dask scheduler at {on.scheduler} with {left} trial"
                f"{'s' if left != 1 else ''} not done; tasks still running on its workers may "
                f"write into {outputs} until they end: rerun to resume once it is back"
            ) from exc
        return Outcome(item, None, f"{type(exc).__name__}: {exc}", traceback.format_exc())
    except Exception as exc:
        return Outcome(item, None, f"{type(exc).__name__}: {exc}", traceback.format_exc())
