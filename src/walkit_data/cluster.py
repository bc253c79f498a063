"""The per-trial work on a Dask distributed cluster: connect, check the workers, stop, clean up.

`connect(scheduler, inputs=..., outputs=...)` opens a `distributed.Client` (or, for `local:N`,
a `LocalCluster` started when the first tasks come, with no more workers than tasks) for the
length of one command; while it is open, `walkit_data.parallel.run_all` submits its tasks there
instead of to its local process pool. Everything else a stage does (discovering trials, sync's
pooled clock fit, the dataset's selection, manifest and card) stays in the client process.

Reaching a scheduler is bounded: a scheduler file that does not appear, an address that does
not connect or a port that accepts and never answers all fail within the connect timeout
(Dask's `distributed.comm.timeouts.connect`, 30 s by default) with one line. Each worker must
run the client's walkit-data and the versions of the packages that make the output bytes.

Dask is the optional extra `walkit-data[dask]`; without it `connect` fails with one line naming it.
"""

from __future__ import annotations

import asyncio
import concurrent.futures
import contextlib
import hashlib
import json
import logging
import os
import re
import socket
import stat
import time
import warnings
from collections.abc import Callable, Iterator, Mapping, Sequence
from dataclasses import dataclass, field
from pathlib import Path
from typing import TYPE_CHECKING

from rich.console import Console

from walkit_data import atomic, cpus
from walkit_data.errors import WalkitError
from walkit_data.extras import require

if TYPE_CHECKING:
    from distributed import Client

SCHEDULER_ENV = "WALKIT_DASK_SCHEDULER"
LOCAL_PREFIX = "local"
# Seconds to wait for a scheduler to answer, and for its first worker, where Dask's own
# `distributed.comm.timeouts.connect` is not set.
CONNECT_TIMEOUT_S = 30.0
# A killed task is rerun elsewhere by the scheduler (`distributed.scheduler.allowed-failures`
# times); these retries cover a task whose error escaped the trial's own handling.
TASK_RETRIES = 2
# The address schemes of Dask's comms that reach another process.
_SCHEMES = ("tcp", "tls", "ws", "wss", "ucx")
_ADDRESS = re.compile(
    r"^(?:(?P<scheme>[A-Za-z][A-Za-z0-9+.-]*)://)?"
    r"(?P<host>\[[0-9A-Fa-f:.]+\]|[^\s:/\[\]]+)(?::(?P<port>[^:/]*))?/?$"
)
# The packages whose versions change what a task writes (decoders, encoders, resampling,
# Parquet, plots), by module and the distributions that may provide it. A worker must run the
# client's versions of these and of walkit-data itself.
OUTPUT_PACKAGES: dict[str, tuple[str, ...]] = {
    "numpy": ("numpy",),
    "pandas": ("pandas",),
    "pyarrow": ("pyarrow",),
    "scipy": ("scipy",),
    "cv2": ("opencv-python-headless", "opencv-python", "opencv-contrib-python-headless",
            "opencv-contrib-python"),
    "deflate": ("deflate",),
    "rosbags": ("rosbags",),
    "lxml": ("lxml",),
    "matplotlib": ("matplotlib",),
}  # fmt: skip
_SHOWN_AS = {"walkit_data": "walkit-data", "cv2": "opencv"}


class ClusterError(WalkitError):
    """The Dask cluster cannot run this command: unreachable, no workers, or a folder unseen."""


def require_dask() -> None:
    """Fail with one line naming the extra when `distributed` cannot be imported.

    Raises:
        MissingExtraError: dask[distributed] is not installed.
    """
    require("distributed", "dask", "--scheduler", shown="Dask")


def local_workers(scheduler: str) -> int | None:
    """N of `local:N` (the CPU count for a bare `local`), None for a scheduler address or file.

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


def check_scheduler(scheduler: str) -> None:
    """Refuse a `--scheduler` value that is no `local:N`, scheduler file or `host:port` address.

    Light (no Dask import): the option's callback calls it, so a malformed value is a usage
    error before anything starts.

    Raises:
        ClusterError: the value's one-line reason.
    """
    if local_workers(scheduler) is not None or scheduler.endswith(".json"):
        return
    kinds = "a scheduler address (tcp://host:8786), a scheduler file (.json) or local:N"
    match = _ADDRESS.match(scheduler)
    if match is None:
        raise ClusterError(f"--scheduler {scheduler!r} is not {kinds}")
    scheme = (match["scheme"] or "tcp").lower()
    if scheme not in _SCHEMES:
        raise ClusterError(
            f"--scheduler {scheduler!r}: unknown protocol {scheme}:// (Dask's are "
            f"{', '.join(_SCHEMES)})"
        )
    port = match["port"]
    if port is None or port == "":
        raise ClusterError(
            f"--scheduler {scheduler!r} has no port number: give it as "
            f"{scheme}://{match['host']}:8786 (Dask's default port)"
        )
    if not port.isdigit() or not 0 < int(port) < 65536:
        raise ClusterError(f"--scheduler {scheduler!r}: the port must be 1-65535, got {port!r}")


def connect_timeout() -> float:
    """Seconds to wait for a scheduler and its first worker: Dask's connect timeout."""
    import dask
    from dask.utils import parse_timedelta

    configured = dask.config.get("distributed.comm.timeouts.connect", default=None)
    if configured is None:
        return CONNECT_TIMEOUT_S
    return float(parse_timedelta(configured, default="seconds") or CONNECT_TIMEOUT_S)


@dataclass
class Cluster:
    """An open connection to a Dask cluster, and the folders this command writes."""

    scheduler: str  # as the user gave it, for messages
    outputs: tuple[Path, ...]
    # local:N: the N asked for; the LocalCluster starts with the first tasks (`start_local`).
    local_workers: int | None
    # The client's working folder where a path was given relative to it: tasks run there.
    cwd: str | None
    run: str  # walkit_data.atomic's run id: the tasks' temporaries carry it
    stack: contextlib.ExitStack = field(repr=False)
    workers_seen: set[str] = field(default_factory=set)
    _client: Client | None = field(default=None, repr=False)

    @property
    def local(self) -> bool:
        return self.local_workers is not None

    @property
    def started(self) -> bool:
        return self._client is not None

    @property
    def client(self) -> Client:
        """The client; a `local:N` cluster not started yet starts with its N workers (at most
        `walkit_data.cpus.worker_limit()`)."""
        if self._client is None:
            self.start_local(min(self.local_workers or 1, cpus.worker_limit()))
        assert self._client is not None
        return self._client

    def start_local(self, workers: int) -> None:
        """Start the LocalCluster of `local:N` with `workers` processes (once)."""
        if self._client is None:
            self._client = _start_local(self.stack, workers)
            self.workers_seen = self.worker_addresses()

    def worker_addresses(self) -> set[str]:
        """The workers the scheduler knows now."""
        return set(self.client.scheduler_info(n_workers=-1)["workers"])

    def sweep_temporaries(self) -> int:
        """Remove this run's temporaries that killed tasks left in the outputs; how many.

        A task that fails or is stopped removes its own temporary files; one whose worker
        process was killed cannot, and the scheduler reruns it under a new temporary name. Only
        names carrying this run's id are removed (`atomic.remove_run_temporaries`): nothing a
        person or another run wrote, even in folders a person writes in (synced/ for label-qc).
        """
        return atomic.remove_run_temporaries(self.outputs, self.run)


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
            `.json`), or `local:N` for a LocalCluster of up to N single-threaded worker
            processes (no more than the first `run_all` has tasks, nor than
            `walkit_data.cpus.worker_limit()`).
        inputs: files and folders the tasks read: every worker must see them.
        outputs: folders the tasks write (made or not yet): every worker must see them, or
            the nearest folder above them that exists, and be allowed to write there.

    Yields:
        The open cluster; `walkit_data.parallel.run_all` uses it until the block ends.

    Raises:
        MissingExtraError: dask[distributed] is not installed.
        ClusterError: the scheduler cannot be reached within the connect timeout, has no
            worker, a worker runs more than one thread, other versions of walkit-data or of a
            package that makes the output bytes, or cannot see an input or output.
    """
    check_scheduler(scheduler)
    require_dask()
    count = local_workers(scheduler)
    relative = any(not Path(p).is_absolute() for p in [*inputs, *outputs])
    with contextlib.ExitStack() as stack:
        # Dask's own log lines (a lost connection, a worker's death) would come between the
        # progress bar and the one line that says what happened.
        stack.enter_context(_quiet_logs())
        cluster = Cluster(
            scheduler,
            tuple(Path(p).absolute() for p in outputs),
            count,
            os.getcwd() if relative else None,
            atomic.run_id(),
            stack,
        )
        if count is None:
            cluster._client = stack.enter_context(_client(scheduler))
            _check_workers(cluster, scheduler, inputs, outputs)
            cluster.workers_seen = cluster.worker_addresses()
        _active.append(cluster)
        try:
            yield cluster
        finally:
            _active.remove(cluster)
            if cluster.local:
                # The LocalCluster's worker processes end with it; a task killed on the way
                # (a second Ctrl-C) leaves temporaries of this run only.
                stack.close()
                cluster.sweep_temporaries()


@contextlib.contextmanager
def _quiet_logs() -> Iterator[None]:
    # Every distributed logger: their own levels (Dask's logging config) let a child's ERROR
    # through to the parent's handler whatever the parent's level.
    names = ["distributed", *(name for name in logging.root.manager.loggerDict
                              if name.startswith("distributed."))]  # fmt: skip
    levels = {name: logging.getLogger(name).level for name in names}
    for name in names:
        logging.getLogger(name).setLevel(logging.CRITICAL)
    try:
        yield
    finally:
        for name, level in levels.items():
            logging.getLogger(name).setLevel(level)


def _start_local(stack: contextlib.ExitStack, workers: int) -> Client:
    import dask
    from distributed import Client, LocalCluster

    # One task per worker at a time, none queued behind it: when a task kills its worker, Dask
    # counts the death against every task that worker held.
    stack.enter_context(dask.config.set({"distributed.scheduler.worker-saturation": 1.0}))
    # Dask's statistical profiler samples every thread's stack each 10 ms: on sync's Python-heavy
    # tasks that is 4-7 % of the run (96 trials, 2 workers). The nanny passes this to its worker.
    stack.enter_context(dask.config.set({"distributed.worker.profile.enabled": False}))
    # The workers' environment as the local pool's, but for Dask's MALLOC_TRIM_THRESHOLD_:
    # setting it turns off glibc's dynamic mmap threshold, so that every image-sized buffer is
    # a fresh mmap (build-balanced of 4 trials under load: 100 s with it, 72 s without, local
    # pool 70 s; noisy).
    environ = dict(dask.config.get("distributed.nanny.pre-spawn-environ"))
    environ.pop("MALLOC_TRIM_THRESHOLD_", None)
    stack.enter_context(dask.config.set({"distributed.nanny.pre-spawn-environ": environ}))
    local = stack.enter_context(
        LocalCluster(
            n_workers=workers,
            threads_per_worker=1,
            processes=True,
            # Its HTTP server (metrics, health) on a free port, without the dashboard: on
            # the default 8787, taken by another cluster, it warns on the console.
            dashboard_address=":0",
            scheduler_kwargs={"dashboard": False},
            scheduler_port=0,
            silence_logs=logging.CRITICAL,  # its lines would bury the progress bar
        )
    )
    client: Client = stack.enter_context(Client(local))
    from walkit_data.dask_worker import IgnoreInterrupts

    # Ctrl-C reaches the whole process group: the client stops the tasks itself (and waits for
    # them), so the workers ignore it rather than each printing a KeyboardInterrupt traceback.
    client.register_plugin(IgnoreInterrupts(), name="walkit-data-ignore-sigint")
    return client


def _client(scheduler: str) -> Client:
    """A client of the scheduler at `scheduler`, reached within the connect timeout.

    A mismatch of Dask's own versions is one warning line (walkit-data's packages are checked
    apart, with the workers).
    """
    from distributed import Client
    from distributed.versions import VersionMismatchWarning

    timeout = connect_timeout()
    deadline = time.monotonic() + timeout
    address = _address_of(scheduler, deadline, timeout)
    _handshake(address, scheduler, max(deadline - time.monotonic(), 1.0), timeout)
    with warnings.catch_warnings(record=True) as caught:
        warnings.simplefilter("always", VersionMismatchWarning)
        try:
            client = Client(address, timeout=timeout)
        except (OSError, TimeoutError) as exc:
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


def _address_of(scheduler: str, deadline: float, timeout: float) -> str:
    """The address itself, or the one a scheduler file holds (waiting for the file to appear,
    as a scheduler started beside this command writes it, until `deadline`)."""
    if not scheduler.endswith(".json"):
        return scheduler
    path = Path(scheduler)
    problem = "no such file"
    while True:
        try:
            address = json.loads(path.read_text(encoding="utf-8")).get("address")
            if isinstance(address, str) and address:
                return address
            problem = 'it holds no "address"'
        except FileNotFoundError:
            problem = "no such file"
        except (OSError, ValueError, AttributeError) as exc:
            problem = f"not a Dask scheduler file ({getattr(exc, 'strerror', None) or exc})"
        if time.monotonic() >= deadline:
            raise ClusterError(
                f"no Dask scheduler file at {scheduler} after {timeout:g} s: {problem} "
                f"(start the scheduler with --scheduler-file {scheduler})"
            )
        time.sleep(0.1)


def _handshake(address: str, scheduler: str, seconds: float, timeout: float) -> None:
    """Open a comm to `address` and read the scheduler's handshake, within `seconds`.

    Dask's own connect waits for the handshake without a timeout: a port that accepts the
    connection and never answers would hang the command.
    """
    from distributed.comm.core import connect as open_comm

    async def handshake() -> None:
        # Dask's connect gives up first (refused, no such host): an outer timeout then means
        # that the connection was made and the handshake never came.
        comm = await asyncio.wait_for(open_comm(address, timeout=0.7 * seconds), seconds)
        await comm.close()

    # In a thread of its own: the caller may already run an event loop (a notebook).
    with concurrent.futures.ThreadPoolExecutor(1, thread_name_prefix="walkit-connect") as pool:
        try:
            pool.submit(asyncio.run, handshake()).result()
        except TimeoutError as exc:
            raise ClusterError(
                f"the Dask scheduler at {scheduler} does not answer: connected, but no Dask "
                f"handshake within {timeout:g} s (is that port a Dask scheduler's?)"
            ) from exc
        except (OSError, ValueError) as exc:
            reason = "no connection"  # what Dask's own message says, less its repeats
            cause: BaseException | None = exc
            while cause is not None:  # the deepest reason the system gave (refused, no host)
                reason = getattr(cause, "strerror", None) or reason
                cause = cause.__cause__
            if reason == "no connection":  # Dask's last try timed out (a loaded machine)
                reason = _system_reason(address) or reason
            raise ClusterError(
                f"cannot reach the Dask scheduler at {scheduler} within {timeout:g} s: {reason}"
            ) from exc


def _system_reason(address: str) -> str | None:
    """Why the system refuses a TCP connection to `address` (one plain try), or None."""
    from distributed.comm.addressing import parse_address, parse_host_port

    try:
        scheme, location = parse_address(address)
        if scheme != "tcp":
            return None
        host, port = parse_host_port(location)
        with socket.create_connection((host, port), timeout=1.0):
            return None
    except OSError as exc:
        return exc.strerror or None
    except ValueError:
        return None


def _check_workers(
    cluster: Cluster, scheduler: str, inputs: Sequence[Path], outputs: Sequence[Path]
) -> None:
    timeout = connect_timeout()
    try:
        cluster.client.wait_for_workers(1, timeout=timeout)
    except TimeoutError as exc:
        raise ClusterError(
            f"the Dask scheduler at {scheduler} has no worker after {timeout:g} s"
        ) from exc
    for address, threads in sorted(cluster.client.nthreads().items()):
        if threads != 1:
            # The stages' tasks draw plots with matplotlib and keep module state: one task
            # per process, as in the local pool.
            raise ClusterError(
                f"worker {address} runs {threads} threads: start Dask workers with --nthreads 1"
            )
    _check_versions(cluster.client)
    # A missing input is the stage's to report (with the command that makes it).
    checks = [_expected(Path(p), writable=False) for p in inputs if Path(p).exists()]
    checks += [_expected(Path(p), writable=True) for p in outputs]
    answers: dict[str, str | None] = cluster.client.run(_check_paths, cluster.cwd, checks)
    for address, problem in sorted(answers.items()):
        if problem is not None:
            raise ClusterError(f"worker {address} {problem}")


def _versions_probe() -> Callable[[Mapping[str, Sequence[str]]], dict[str, str]]:
    """A function that reports its process's versions, shipped to the workers by value.

    By value (a local function: cloudpickle sends its code), because a worker that runs another
    walkit-data may not have this module's functions, or not the same ones.
    """

    def versions(packages: Mapping[str, Sequence[str]]) -> dict[str, str]:
        import importlib
        import importlib.metadata
        import platform

        found = {"python": ".".join(platform.python_version_tuple()[:2])}
        try:
            found["walkit_data"] = str(importlib.import_module("walkit_data").__version__)
        except Exception:  # any failure to import it is a version that cannot match
            found["walkit_data"] = "not importable"
        for module, distributions in packages.items():
            found[module] = "not installed"
            for distribution in distributions:
                try:
                    found[module] = importlib.metadata.version(distribution)
                    break
                except importlib.metadata.PackageNotFoundError:
                    continue
        return found

    return versions


def environment_versions() -> dict[str, str]:
    """This process's versions of Python, walkit-data and `OUTPUT_PACKAGES`."""
    return _versions_probe()(OUTPUT_PACKAGES)


def version_mismatch(client_versions: Mapping[str, str], worker: Mapping[str, str]) -> str | None:
    """What a worker runs that the client does not (`walkit-data 0.0.9 (here 0.1.0)`), or None."""
    different = [
        f"{_SHOWN_AS.get(name, name)} {worker.get(name, 'not reported')} (here {version})"
        for name, version in client_versions.items()
        if worker.get(name) != version
    ]
    return ", ".join(different) or None


def _check_versions(client: Client) -> None:
    mine = environment_versions()
    answers: dict[str, dict[str, str]] = client.run(_versions_probe(), OUTPUT_PACKAGES)
    refused = {
        address: problem
        for address, versions in sorted(answers.items())
        if (problem := version_mismatch(mine, versions)) is not None
    }
    if refused:
        address, problem = next(iter(refused.items()))
        others = f" (and {len(refused) - 1} other workers)" if len(refused) > 1 else ""
        raise ClusterError(refusal(f"{address}{others}", problem))


def refusal(worker: str, mismatch: str) -> str:
    """The one line that refuses a worker of other versions than the client's."""
    return (
        f"worker {worker} runs other versions than this client: {mismatch}; its files could "
        "differ: install the client's versions on every worker"
    )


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
