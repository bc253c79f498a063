"""The per-trial work on a Dask distributed cluster: connect, check the workers, clean up.

`connect(scheduler, inputs=..., outputs=...)` opens a `distributed.Client` (or starts a
`LocalCluster` for `local:N`) for the length of one command; while it is open,
`walkit_data.parallel.run_all` submits its tasks there instead of to its local process pool.
Everything else a stage does (discovering trials, sync's pooled clock fit, the dataset's
selection, manifest and card) stays in the client process.

Dask is the optional extra `walkit-data[dask]`; without it `connect` fails with one line naming it.
"""

from __future__ import annotations

import contextlib
import hashlib
import logging
import os
import shutil
import socket
import stat
import warnings
from collections.abc import Iterator, Sequence
from dataclasses import dataclass, field
from pathlib import Path
from typing import TYPE_CHECKING

from rich.console import Console

from walkit_data.errors import WalkitError

if TYPE_CHECKING:
    from distributed import Client

SCHEDULER_ENV = "WALKIT_DASK_SCHEDULER"
LOCAL_PREFIX = "local"
# Seconds to wait for a scheduler address to answer, and for its first worker.
CONNECT_TIMEOUT_S = 30.0
# A killed task is rerun elsewhere by the scheduler (`distributed.scheduler.allowed-failures`
# times); these retries cover a task whose error escaped the trial's own handling.
TASK_RETRIES = 2
# What `walkit_data.atomic` and the image writer name their temporaries: `.<name>.<random>.tmp`.
TEMPORARY_GLOB = ".*.tmp"


class ClusterError(WalkitError):
    """The Dask cluster cannot run this command: unreachable, no workers, or a folder unseen."""


class DaskMissingError(ClusterError):
    """Dask is not installed; `--scheduler` needs the `[dask]` extra."""

    def __init__(self) -> None:
        from walkit_data.extras import install_command

        super().__init__(
            f"--scheduler needs Dask: install the extra with {install_command('dask')}"
        )


def require_dask() -> None:
    """Fail with one line naming the extra when `distributed` cannot be imported.

    Raises:
        DaskMissingError: dask[distributed] is not installed.
    """
    try:
        import distributed  # noqa: F401
    except ImportError as exc:
        raise DaskMissingError() from exc


def local_workers(scheduler: str) -> int | None:
    """N of `local:N` (the CPU count for a bare `local`), None for a scheduler address.

    Raises:
        ClusterError: `local:` is followed by something other than a positive integer.
    """
    name, sep, count = scheduler.partition(":")
    if name != LOCAL_PREFIX:
        return None
    if not sep:
        return os.cpu_count() or 1
    if not count.isdigit() or int(count) < 1:
        raise ClusterError(f"--scheduler local:N needs a positive number of workers, got {count!r}")
    return int(count)


@dataclass
class Cluster:
    """An open connection to a Dask cluster, and the folders this command writes."""

    client: Client
    outputs: tuple[Path, ...]
    local: bool
    # The client's working folder where a path was given relative to it: tasks run there.
    cwd: str | None
    workers_seen: set[str] = field(default_factory=set)

    def worker_addresses(self) -> set[str]:
        """The workers the scheduler knows now."""
        return set(self.client.scheduler_info(n_workers=-1)["workers"])

    def sweep_temporaries(self) -> int:
        """Remove the temporaries a killed task left in the outputs; how many were removed.

        A task that fails removes its own temporary files; one whose worker process was killed
        cannot, and the scheduler reruns it under a new temporary name. The leftovers are only
        ever named `.<name>.<random>.tmp` (walkit_data.atomic).
        """
        removed = 0
        for output in self.outputs:
            if not output.is_dir():
                continue
            for folder, dirs, files in os.walk(output):
                base = Path(folder)
                for name in [d for d in dirs if _is_temporary(d)]:
                    shutil.rmtree(base / name, ignore_errors=True)
                    dirs.remove(name)
                    removed += 1
                for name in files:
                    if _is_temporary(name):
                        (base / name).unlink(missing_ok=True)
                        removed += 1
        return removed


def _is_temporary(name: str) -> bool:
    return name.startswith(".") and name.endswith(".tmp")


_active: list[Cluster] = []


def enter(cwd: str | None) -> None:
    """On a worker: work in the client's folder, if given (a worker runs one task at a time)."""
    if cwd is not None and os.getcwd() != cwd:
        os.chdir(cwd)


def active() -> Cluster | None:
    """The cluster `run_all` submits to, or None to use the local process pool."""
    return _active[-1] if _active else None


@contextlib.contextmanager
def connect(
    scheduler: str, *, inputs: Sequence[Path] = (), outputs: Sequence[Path] = ()
) -> Iterator[Cluster]:
    """Run the per-trial work of the enclosed block on a Dask cluster.

    Args:
        scheduler: a scheduler address (`tcp://host:8786`, a scheduler file path ending in
            `.json`), or `local:N` for a LocalCluster of N single-threaded worker processes.
        inputs: files and folders the tasks read: every worker must see them.
        outputs: folders the tasks write (made or not yet): every worker must see them, or
            the nearest folder above them that exists, and be allowed to write there.

    Yields:
        The open cluster; `walkit_data.parallel.run_all` uses it until the block ends.

    Raises:
        DaskMissingError: dask[distributed] is not installed.
        ClusterError: the scheduler cannot be reached, has no worker, a worker runs more than
            one thread, or a worker cannot see an input or output.
    """
    require_dask()
    import dask
    from distributed import Client, LocalCluster

    count = local_workers(scheduler)
    with contextlib.ExitStack() as stack:
        if count is not None:
            # One task per worker at a time, none queued behind it: when a task kills its
            # worker, Dask counts the death against every task that worker held.
            stack.enter_context(dask.config.set({"distributed.scheduler.worker-saturation": 1.0}))
            # The workers' environment as the local pool's, but for Dask's MALLOC_TRIM_THRESHOLD_:
            # setting it turns off glibc's dynamic mmap threshold, so that every image-sized
            # buffer is a fresh mmap (build-balanced of 4 trials under load: 100 s with it, 72 s
            # without, local pool 70 s; noisy).
            environ = dict(dask.config.get("distributed.nanny.pre-spawn-environ"))
            environ.pop("MALLOC_TRIM_THRESHOLD_", None)
            stack.enter_context(dask.config.set({"distributed.nanny.pre-spawn-environ": environ}))
            local = stack.enter_context(
                LocalCluster(
                    n_workers=count,
                    threads_per_worker=1,
                    processes=True,
                    dashboard_address=None,
                    scheduler_port=0,
                    silence_logs=logging.ERROR,  # its INFO lines would bury the progress bar
                )
            )
            client = stack.enter_context(Client(local))
        else:
            client = stack.enter_context(_client(scheduler))
        relative = any(not Path(p).is_absolute() for p in [*inputs, *outputs])
        cluster = Cluster(
            client,
            tuple(Path(p).absolute() for p in outputs),
            count is not None,
            os.getcwd() if relative else None,
        )
        _check_workers(cluster, scheduler, inputs, outputs)
        cluster.workers_seen = cluster.worker_addresses()
        _active.append(cluster)
        try:
            yield cluster
        finally:
            _active.remove(cluster)
            if cluster.local:
                # The LocalCluster's worker processes end with it: whatever a stopped task had
                # half-written is garbage now, even after Ctrl-C.
                stack.close()
                cluster.sweep_temporaries()


def _client(scheduler: str) -> Client:
    """A client of the scheduler at `scheduler`; a mismatch of versions as one warning line."""
    from distributed import Client
    from distributed.versions import VersionMismatchWarning

    with warnings.catch_warnings(record=True) as caught:
        warnings.simplefilter("always", VersionMismatchWarning)
        try:
            if scheduler.endswith(".json"):
                client = Client(scheduler_file=scheduler, timeout=CONNECT_TIMEOUT_S)
            else:
                client = Client(scheduler, timeout=CONNECT_TIMEOUT_S)
        except OSError as exc:
            raise ClusterError(f"cannot reach the Dask scheduler at {scheduler}: {exc}") from exc
    mismatched = [w for w in caught if issubclass(w.category, VersionMismatchWarning)]
    for other in caught:
        if other not in mismatched:
            warnings.warn_explicit(other.message, other.category, other.filename, other.lineno)
    if mismatched:
        packages = sorted(
            {line.split("|")[1].strip() for line in str(mismatched[0].message).splitlines()
             if line.count("|") >= 3 and "Package" not in line and line.split("|")[1].strip()}
        )  # fmt: skip
        Console(stderr=True).print(
            f"[bold yellow]warning:[/] the Dask client, scheduler and workers run other versions "
            f"of {', '.join(packages) or 'some packages'} (client.get_versions(check=True) "
            f"shows them)",
            highlight=False,
            soft_wrap=True,
        )
    return client


def _check_workers(
    cluster: Cluster, scheduler: str, inputs: Sequence[Path], outputs: Sequence[Path]
) -> None:
    try:
        cluster.client.wait_for_workers(1, timeout=CONNECT_TIMEOUT_S)
    except TimeoutError as exc:
        raise ClusterError(
            f"the Dask scheduler at {scheduler} has no worker after {CONNECT_TIMEOUT_S:g} s"
        ) from exc
    for address, threads in sorted(cluster.client.nthreads().items()):
        if threads != 1:
            # The stages' tasks draw plots with matplotlib and keep module state: one task
            # per process, as in the local pool.
            raise ClusterError(
                f"worker {address} runs {threads} threads: start Dask workers with --nthreads 1"
            )
    # A missing input is the stage's to report (with the command that makes it).
    checks = [_expected(Path(p), writable=False) for p in inputs if Path(p).exists()]
    checks += [_expected(Path(p), writable=True) for p in outputs]
    answers: dict[str, str | None] = cluster.client.run(_check_paths, cluster.cwd, checks)
    for address, problem in sorted(answers.items()):
        if problem is not None:
            raise ClusterError(f"worker {address} {problem}")


@dataclass(frozen=True)
class PathCheck:
    """A path as the client sees it, for a worker to compare with what it sees."""

    path: str
    role: str  # "input" or "output"
    is_dir: bool
    writable: bool  # the client may write there: so must the worker
    listing: str  # sha256 of a folder's sorted entry names; "" for a file


def _expected(path: Path, *, writable: bool) -> PathCheck:
    role = "output" if writable else "input"
    path = path.absolute()
    while writable and not path.exists() and path != path.parent:
        path = path.parent  # an output folder the stage will make: check where it goes
    # Where the client cannot write either, the stage's own storage error says so.
    writable = writable and os.access(path, os.W_OK)
    return PathCheck(str(path), role, path.is_dir(), writable, _listing(path))


def _listing(path: Path) -> str:
    if not path.is_dir():
        return ""
    names = sorted(entry.name for entry in os.scandir(path))
    return hashlib.sha256("\n".join(names).encode()).hexdigest()


_SHARED = "a file system every worker mounts at the same path as the client"


def _check_paths(cwd: str | None, checks: Sequence[PathCheck]) -> str | None:
    """On a worker: the first path it does not see as the client does (host and reason)."""
    host = socket.gethostname()
    try:
        enter(cwd)
    except OSError as exc:
        return f"(host {host}) cannot enter the client's working folder {cwd}: {exc.strerror}"
    for check in checks:
        path = Path(check.path)
        where = f"(host {host}) cannot see the {check.role} {path}"
        try:
            is_dir = stat.S_ISDIR(os.stat(path).st_mode)
            listing = _listing(path)
        except FileNotFoundError:
            return f"{where}: no such file or folder (it must be on {_SHARED})"
        except PermissionError:
            return f"{where}: permission denied"
        except OSError as exc:
            return f"{where}: {exc.strerror or exc}"
        if is_dir != check.is_dir:
            return f"{where}: it is a {'folder' if is_dir else 'file'} there"
        if check.writable and not os.access(path, os.W_OK):
            return f"{where}: not writable there"
        if listing != check.listing:
            return f"{where}: it holds other files than on the client's (not {_SHARED}?)"
    return None
