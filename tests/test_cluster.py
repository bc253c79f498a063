"""The per-trial stages on a Dask cluster (`--scheduler`): the same files as the local runner.

The acquisition is the default simulation cut to 2 subjects x 2 trials (`--trials 2`), to keep
the suite fast; every command runs in its own process, as a user runs it.
"""

from __future__ import annotations

import contextlib
import hashlib
import os
import re
import shutil
import signal
import socket
import subprocess
import sys
import tempfile
import threading
import time
from collections.abc import Callable, Iterator
from dataclasses import dataclass
from pathlib import Path

import cloudpickle
import dask
import distributed  # noqa: F401 - its defaults in dask's config before any dask.config.set
import psutil
import pytest

import walkit_data.atomic
import walkit_data.cluster
from walkit_data.cluster import PathCheck, _check_paths, _expected
from walkit_data.parallel import run_all

# Connect timeouts of 2 s and Ctrl-C landed while a task runs: these run after the 2-process
# pass, alone on the machine (Makefile `pytest`), not beside another test process.
pytestmark = pytest.mark.serial

CLI = [sys.executable, "-m", "walkit_data.cli"]
LOCAL_CLUSTER = ["--scheduler", "local:2"]
# Untrimmed trials and transition frames go through the same tasks; without them the build
# writes 970 files instead of 8 888 (9 s instead of 74 s on the loaded 2-core machine).
BUILD = [
    "--test-subjects", "2", "--val-subjects", "", "--no-progress", "--no-untrimmed",
    "--transitions-s", "0",
]  # fmt: skip
TIMEOUT_S = 600
# Files a person keeps in synced/, hidden and named like temporaries: no run may remove them.
PERSONS_FILES = {
    "S01/T01/.my-corrections.tmp": "T01: the turn starts two frames later",
    "S01/.notes.tmp": "S01 felt dizzy after T02",
    ".user.tmp/draft.txt": "a folder of the person's own",
}


def _run(args: list[str], cwd: Path, **env: str) -> subprocess.CompletedProcess[str]:
    return subprocess.run(
        [*CLI, *args],
        cwd=cwd,
        capture_output=True,
        text=True,
        timeout=TIMEOUT_S,
        env={**os.environ, **env},
        check=False,
    )


def _ok(result: subprocess.CompletedProcess[str]) -> None:
    assert result.returncode == 0, result.stdout + result.stderr


def _hashes(root: Path) -> dict[str, str]:
    """sha256 of every file under root, hidden ones (temporaries) included."""
    return {
        path.relative_to(root).as_posix(): hashlib.sha256(path.read_bytes()).hexdigest()
        for path in sorted(root.rglob("*"))
        if path.is_file()
    }


@pytest.fixture(scope="module")
def raw(tmp_path_factory: pytest.TempPathFactory) -> Path:
    root = tmp_path_factory.mktemp("acquisition")
    _ok(_run(["simulate", "--subjects", "2", "--trials", "2", "--jobs", "2", "--out", "raw"], root))
    return root / "raw"


@pytest.fixture(scope="module")
def runs(raw: Path, tmp_path_factory: pytest.TempPathFactory) -> dict[str, dict[str, str]]:
    """sync, label-qc and build-balanced, locally and on `local:2`: the hashes of each output.

    Both runs use the same relative layout (the reports name their paths as given). label-qc's
    reuse stamp holds its inputs' sizes and mtimes, so the cluster's label-qc reads a copy of the
    local synced/ with the mtimes kept; the cluster's own synced/ is compared before that.
    """
    local = tmp_path_factory.mktemp("local")
    dask = tmp_path_factory.mktemp("dask")
    hashes: dict[str, dict[str, str]] = {}
    for name, root, extra in (("local", local, ["--jobs", "2"]), ("dask", dask, LOCAL_CLUSTER)):
        _ok(_run(["sync", str(raw), "--out", "synced", "-q", *extra], root))
        hashes[f"{name}/sync"] = _hashes(root / "synced")
    shutil.rmtree(dask / "synced")
    shutil.copytree(local / "synced", dask / "synced")  # copy2: mtimes kept
    for root in (local, dask):  # a person's files named like temporaries (issue 26)
        for name, text in PERSONS_FILES.items():
            (root / "synced" / name).parent.mkdir(parents=True, exist_ok=True)
            (root / "synced" / name).write_text(text)
    for name, root, extra in (("local", local, ["--jobs", "2"]), ("dask", dask, LOCAL_CLUSTER)):
        _ok(_run(["label-qc", "synced", "--out", "reports", *extra], root))
        hashes[f"{name}/label-qc"] = {
            **{f"reports/{k}": v for k, v in _hashes(root / "reports").items()},
            **{f"synced/{k}": v for k, v in _hashes(root / "synced").items()},
        }
        _ok(_run(["build-balanced", "synced", "--out", "dataset", *BUILD, *extra], root))
        hashes[f"{name}/build"] = _hashes(root / "dataset")
    return hashes


@pytest.mark.parametrize("stage", ["sync", "label-qc", "build"])
def test_a_stage_on_a_local_cluster_writes_the_local_runs_bytes(
    runs: dict[str, dict[str, str]], stage: str
) -> None:
    local, dask = runs[f"local/{stage}"], runs[f"dask/{stage}"]
    assert len(local) > 10  # real outputs, not an empty folder on both sides
    assert sorted(dask) == sorted(local)
    assert [name for name in local if dask[name] != local[name]] == []


def test_a_cluster_run_leaves_a_persons_tmp_named_files_in_place(
    runs: dict[str, dict[str, str]],
) -> None:
    """label-qc on local:2 writes into synced/: closing its cluster swept every `.*.tmp`."""
    for name in PERSONS_FILES:
        assert f"synced/{name}" in runs["dask/label-qc"], name
        assert runs["dask/label-qc"][f"synced/{name}"] == runs["local/label-qc"][f"synced/{name}"]


def _workers(main: psutil.Process) -> list[psutil.Process]:
    """The LocalCluster's worker processes: spawned children of the command's process."""
    found = []
    for child in main.children(recursive=True):
        try:
            if any("spawn_main" in part for part in child.cmdline()):
                found.append(child)
        except psutil.NoSuchProcess:
            continue
    return found


def _reading(worker: psutil.Process, raw: Path) -> bool:
    try:
        return any(Path(f.path).is_relative_to(raw) for f in worker.open_files())
    except (psutil.NoSuchProcess, psutil.AccessDenied):
        return False


def test_a_worker_killed_mid_sync_is_replaced_and_the_files_are_the_same(
    raw: Path, runs: dict[str, dict[str, str]], tmp_path: Path
) -> None:
    command = [*CLI, "sync", str(raw), "--out", "synced", "-q", *LOCAL_CLUSTER]
    process = subprocess.Popen(
        command, cwd=tmp_path, stdout=subprocess.PIPE, stderr=subprocess.STDOUT, text=True
    )
    main = psutil.Process(process.pid)
    killed: psutil.Process | None = None
    deadline = time.monotonic() + 240
    try:
        # Kill a worker while it has a trial's bag open: mid-task, not between tasks.
        while killed is None and time.monotonic() < deadline and process.poll() is None:
            for worker in _workers(main):
                if _reading(worker, raw):
                    worker.send_signal(signal.SIGKILL)
                    killed = worker
                    break
            time.sleep(0.02)
        output, _ = process.communicate(timeout=TIMEOUT_S)
    finally:
        if process.poll() is None:
            process.kill()
    assert killed is not None, "sync ended before a worker could be killed mid-task"
    assert not killed.is_running()
    assert process.returncode == 0, output
    assert "4 ok, 0 failed" in output
    assert _hashes(tmp_path / "synced") == runs["local/sync"]


def test_ctrl_c_on_a_local_cluster_stops_every_worker_and_a_rerun_resumes(
    raw: Path, runs: dict[str, dict[str, str]], tmp_path: Path
) -> None:
    command = [*CLI, "sync", str(raw), "--out", "synced", "-q", *LOCAL_CLUSTER]
    process = subprocess.Popen(
        command,
        cwd=tmp_path,
        stdout=subprocess.PIPE,
        stderr=subprocess.STDOUT,
        text=True,
        start_new_session=True,  # a group of its own, as a terminal's foreground job
    )
    main = psutil.Process(process.pid)
    workers: list[psutil.Process] = []
    deadline = time.monotonic() + 240
    try:
        while time.monotonic() < deadline and process.poll() is None:
            workers = _workers(main)
            if any(_reading(worker, raw) for worker in workers):
                break
            time.sleep(0.02)
        assert process.poll() is None, "sync ended before it could be interrupted"
        os.killpg(process.pid, signal.SIGINT)  # Ctrl-C: the command and its workers
        output, _ = process.communicate(timeout=120)
    finally:
        if process.poll() is None:
            process.kill()
    assert process.returncode == 130, output
    assert output.strip().splitlines()[-1] == "interrupted: rerun to resume"
    # The workers ignore the terminal's SIGINT: the client stops them, without tracebacks.
    assert "Traceback" not in output and "KeyboardInterrupt" not in output, output
    assert not [w for w in workers if w.is_running() and w.status() != psutil.STATUS_ZOMBIE]
    leftovers = [p.name for p in (tmp_path / "synced").rglob(".*.tmp")]
    assert leftovers == []
    _ok(_run(["sync", str(raw), "--out", "synced", "-q", *LOCAL_CLUSTER], tmp_path))
    assert _hashes(tmp_path / "synced") == runs["local/sync"]


def test_without_dask_the_scheduler_option_names_the_extra(raw: Path, tmp_path: Path) -> None:
    # A `distributed` package that cannot be imported, first on the path: what a plain
    # `pip install walkit-data` gives.
    blocker = tmp_path / "blocker" / "distributed"
    blocker.mkdir(parents=True)
    (blocker / "__init__.py").write_text("raise ImportError('No module named distributed')\n")
    path = os.pathsep.join([str(blocker.parent), os.environ.get("PYTHONPATH", "")])
    result = _run(["sync", str(raw), "--out", "synced", *LOCAL_CLUSTER], tmp_path, PYTHONPATH=path)
    assert result.returncode == 1
    (line,) = result.stderr.strip().splitlines()
    assert line.startswith("error: --scheduler needs Dask: install the extra with pip install ")
    assert line.endswith("[dask]'")  # the command for this clone (extras.install_command)
    assert not (tmp_path / "synced").exists()


def test_a_bad_local_worker_count_is_a_usage_error(raw: Path, tmp_path: Path) -> None:
    result = _run(["sync", str(raw), "--out", "synced", "--scheduler", "local:0"], tmp_path)
    assert result.returncode == 2
    assert "needs a positive number of workers, got '0'" in result.stderr


def test_the_scheduler_comes_from_the_environment(raw: Path, tmp_path: Path) -> None:
    result = _run(["sync", str(raw), "--out", "synced"], tmp_path, WALKIT_DASK_SCHEDULER="local:x")
    assert result.returncode == 2
    assert "got 'x'" in result.stderr


def _free_port() -> int:
    with socket.socket() as probe:
        probe.bind(("127.0.0.1", 0))
        return int(probe.getsockname()[1])


@dataclass
class Loopback:
    """A real `dask scheduler` and `dask worker` processes on 127.0.0.1."""

    address: str
    scheduler: subprocess.Popen[bytes]
    workers: list[subprocess.Popen[bytes]]


@contextlib.contextmanager
def _loopback(
    *worker: str,
    workers: int = 1,
    as_user: tuple[str, ...] = (),
    env: dict[str, str] | None = None,
) -> Iterator[Loopback]:
    """A scheduler and `workers` workers (with these options and environment)."""
    scratch = Path(tempfile.mkdtemp(prefix="walkit-dask-worker-"))
    scratch.chmod(0o777)
    port = _free_port()
    address = f"tcp://127.0.0.1:{port}"
    dask = str(Path(sys.executable).with_name("dask"))
    quiet = {"stdout": subprocess.DEVNULL, "stderr": subprocess.DEVNULL}
    scheduler = subprocess.Popen(
        [dask, "scheduler", "--host", "127.0.0.1", "--port", str(port), "--no-dashboard"], **quiet
    )
    environment = {**os.environ, "HOME": str(scratch), **(env or {})}
    processes = []
    for index in range(workers):
        command = [*as_user, dask, "worker", address, "--no-dashboard", "--no-nanny",
                   "--local-directory", str(scratch / str(index)), *worker]  # fmt: skip
        processes.append(subprocess.Popen(command, cwd=scratch, env=environment, **quiet))
    try:
        yield Loopback(address, scheduler, processes)
    finally:
        for running in (*processes, scheduler):
            if running.poll() is None:
                running.terminate()
            running.wait(timeout=30)
        shutil.rmtree(scratch, ignore_errors=True)


@contextlib.contextmanager
def _scheduler_and_worker(*worker: str, as_user: tuple[str, ...] = ()) -> Iterator[str]:
    """A real `dask scheduler` and one `dask worker` (with these options); the address."""
    with _loopback(*worker, as_user=as_user) as cluster:
        yield cluster.address


@pytest.mark.skipif(
    os.geteuid() != 0 or shutil.which("setpriv") is None, reason="needs root and setpriv"
)
def test_a_worker_that_cannot_see_the_input_stops_the_run_at_once_naming_both(
    tmp_path: Path,
) -> None:
    """A real scheduler address, and a worker running as another user (nobody)."""
    private = tmp_path / "private"
    (private / "raw" / "S01").mkdir(parents=True)
    private.chmod(0o700)  # the client (root) sees raw/, the worker (nobody) does not
    nobody = ("setpriv", "--reuid", "nobody", "--regid", "nogroup", "--clear-groups")
    with _scheduler_and_worker("--nthreads", "1", as_user=nobody) as address:
        result = _run(["sync", str(private / "raw"), "--out", str(tmp_path / "synced"),
                       "--scheduler", address], tmp_path)  # fmt: skip
    # The worker's interpreter is the system's (nobody cannot enter the venv's, under /root):
    # a warning line may say so first.
    *warnings, error = result.stderr.strip().splitlines()
    assert result.returncode == 1, result.stdout + result.stderr
    assert all(line.startswith("warning: the Dask client") for line in warnings), warnings
    assert error.startswith("error: worker tcp://127.0.0.1:")
    assert f"cannot see the input {private / 'raw'}: permission denied" in error
    assert not (tmp_path / "synced").exists()  # stopped before any task


def test_a_worker_with_two_threads_is_refused_before_any_task(raw: Path, tmp_path: Path) -> None:
    with _scheduler_and_worker("--nthreads", "2") as address:
        result = _run(["sync", str(raw), "--out", "synced", "--scheduler", address], tmp_path)
    assert result.returncode == 1, result.stdout + result.stderr
    error = result.stderr.strip().splitlines()[-1]
    assert re.fullmatch(
        r"error: worker tcp://127\.0\.0\.1:\d+ runs 2 threads: start Dask workers with "
        r"--nthreads 1",
        error,
    ), error
    assert not (tmp_path / "synced").exists()


def test_a_worker_compares_what_it_sees_with_the_client(tmp_path: Path) -> None:
    raw = tmp_path / "raw"
    (raw / "S01").mkdir(parents=True)
    seen = _expected(raw, writable=False)
    assert _check_paths(None, [seen]) is None
    (raw / "S02").mkdir()  # what another file system mounted at the same path would show
    problem = _check_paths(None, [seen])
    assert problem is not None and f"cannot see the input {raw}: it holds other files" in problem
    out = _expected(tmp_path / "not" / "yet", writable=True)
    assert out == PathCheck(str(tmp_path), "output", True, True, out.listing)
    shutil.rmtree(raw)
    problem = _check_paths(None, [seen])
    assert problem is not None and "no such file or folder" in problem


def _trial(item: int) -> int:
    """A task that succeeds, fails with an error, or kills the worker process running it."""
    if item == 1:
        raise ValueError("trial 1 is broken")
    if item == 2:
        os.kill(os.getpid(), signal.SIGKILL)
    return item * 10


def test_a_failing_task_and_one_that_kills_every_worker_cost_only_their_own_item() -> None:
    cloudpickle.register_pickle_by_value(sys.modules[__name__])  # workers cannot import tests
    try:
        with (
            dask.config.set({"distributed.scheduler.allowed-failures": 1}),
            walkit_data.cluster.connect("local:2"),
        ):
            outcomes = run_all(_trial, [0, 1, 2, 3], show_progress=False)
    finally:
        cloudpickle.unregister_pickle_by_value(sys.modules[__name__])
    assert [o.value for o in outcomes] == [0, None, None, 30], [o.error for o in outcomes]
    assert outcomes[1].error == "ValueError: trial 1 is broken"
    assert outcomes[2].error is not None
    assert outcomes[2].error.startswith("the worker process died running this task 2 times")


@pytest.mark.skipif(
    os.geteuid() != 0 or shutil.which("mount") is None, reason="mounting a tmpfs needs root"
)
def test_a_full_disk_on_a_cluster_stops_the_run_with_one_line_and_a_rerun_completes(
    raw: Path, runs: dict[str, dict[str, str]], tmp_path: Path
) -> None:
    out = tmp_path / "synced"
    out.mkdir()
    mounted = subprocess.run(
        ["mount", "-t", "tmpfs", "-o", "size=100k", "tmpfs", str(out)],
        capture_output=True, text=True, check=False,
    )  # fmt: skip
    if mounted.returncode != 0:
        pytest.skip(f"cannot mount a tmpfs here: {mounted.stderr.strip()}")
    try:
        command = ["sync", str(raw), "--out", "synced", "-q", *LOCAL_CLUSTER]
        full = _run(command, tmp_path)
        assert full.returncode == 1, full.stdout + full.stderr
        assert "Traceback" not in full.stderr
        last = full.stderr.strip().splitlines()[-1]
        assert re.fullmatch(r"error: no space left on synced/\S+: [\d.]+ k?B free", last), last
        subprocess.run(["mount", "-o", "remount,size=64m", str(out)], check=True)
        _ok(_run(command, tmp_path))
        assert _hashes(out) == runs["local/sync"]
    finally:
        subprocess.run(["umount", str(out)], check=True)


def test_a_sigkilled_command_takes_its_local_clusters_workers_with_it(
    raw: Path, tmp_path: Path
) -> None:
    command = [*CLI, "sync", str(raw), "--out", "synced", "-q", *LOCAL_CLUSTER]
    process = subprocess.Popen(
        command, cwd=tmp_path, stdout=subprocess.DEVNULL, stderr=subprocess.DEVNULL
    )
    main = psutil.Process(process.pid)
    workers: list[psutil.Process] = []
    deadline = time.monotonic() + 240
    try:
        while time.monotonic() < deadline and process.poll() is None:
            workers = _workers(main)
            if any(_reading(worker, raw) for worker in workers):
                break
            time.sleep(0.02)
        assert process.poll() is None, "sync ended before it could be killed"
        main.send_signal(signal.SIGKILL)
    finally:
        process.wait()
    killed_at = time.monotonic()
    alive = workers
    while alive and time.monotonic() - killed_at < 5.0:
        alive = [w for w in alive if w.is_running() and w.status() != psutil.STATUS_ZOMBIE]
        time.sleep(0.05)
    assert workers and alive == []


# Issue 26: a cluster run stops when told, refuses what does not match, never waits unbounded.

CONNECT_2S = {"DASK_DISTRIBUTED__COMM__TIMEOUTS__CONNECT": "2s"}
SYNC_TIMEOUT_S = 300


def _files(root: Path) -> dict[str, int]:
    """Every file under root (temporaries included) and its size."""
    return {
        path.relative_to(root).as_posix(): path.stat().st_size
        for path in sorted(root.rglob("*"))
        if path.is_file()
    }


def _run_temporaries(root: Path) -> list[str]:
    from walkit_data.atomic import is_temporary

    return [path.name for path in root.rglob("*") if is_temporary(path.name)]


def _reading_on(cluster: Loopback, raw: Path) -> bool:
    return any(_reading(psutil.Process(worker.pid), raw) for worker in cluster.workers)


class _Lines:
    """The lines of a running command's output, read as they come."""

    def __init__(self, process: subprocess.Popen[str]) -> None:
        self.lines: list[str] = []
        self._thread = threading.Thread(target=self._read, args=(process,), daemon=True)
        self._thread.start()

    def _read(self, process: subprocess.Popen[str]) -> None:
        assert process.stdout is not None
        for line in process.stdout:
            self.lines.append(line.rstrip("\n"))

    def wait_for(self, text: str, timeout: float) -> bool:
        deadline = time.monotonic() + timeout
        while time.monotonic() < deadline:
            if any(text in line for line in self.lines):
                return True
            time.sleep(0.02)
        return False

    def all(self) -> str:
        self._thread.join(timeout=30)
        return "\n".join(self.lines)


def _interrupt_mid_task(
    raw: Path, cwd: Path, cluster: Loopback, *, twice: bool
) -> tuple[int, str, dict[str, int]]:
    """sync on the cluster, Ctrl-C while a worker reads a trial (and again once it waits):
    the exit status, the output, and the files the moment the command returned."""
    process = subprocess.Popen(
        [*CLI, "sync", str(raw), "--out", "synced", "-q", "--scheduler", cluster.address],
        cwd=cwd, stdout=subprocess.PIPE, stderr=subprocess.STDOUT, text=True,
        start_new_session=True,  # a terminal's foreground job: Ctrl-C reaches this group only
    )  # fmt: skip
    lines = _Lines(process)
    try:
        deadline = time.monotonic() + 240
        while process.poll() is None and time.monotonic() < deadline:
            if _reading_on(cluster, raw):
                break
            time.sleep(0.02)
        assert process.poll() is None, "sync ended before it could be interrupted"
        os.killpg(process.pid, signal.SIGINT)
        if twice:
            assert lines.wait_for("stopping: waiting for", 60), lines.all()
            os.killpg(process.pid, signal.SIGINT)
        process.wait(timeout=SYNC_TIMEOUT_S)
        returned = _files(cwd / "synced")
    finally:
        if process.poll() is None:
            process.kill()
    return process.returncode, lines.all(), returned


@pytest.mark.slow
def test_ctrl_c_on_a_tcp_cluster_returns_once_every_task_has_ended(
    raw: Path, runs: dict[str, dict[str, str]], tmp_path: Path
) -> None:
    with _loopback("--nthreads", "1", workers=2) as cluster:
        code, output, returned = _interrupt_mid_task(raw, tmp_path, cluster, twice=False)
        assert code == 130, output
        lines = output.strip().splitlines()
        assert lines[-1] == "interrupted: rerun to resume", output
        waiting = [line for line in lines if line.startswith("stopping: waiting for")]
        assert len(waiting) == 1, output
        assert re.search(r"\(S0\d/T0\d on tcp://127\.0\.0\.1:\d+", waiting[0]), waiting
        assert "Traceback" not in output
        # Nothing is written once the command has returned: every task had ended.
        assert not _reading_on(cluster, raw)
        time.sleep(3)
        assert _files(tmp_path / "synced") == returned
        assert _run_temporaries(tmp_path / "synced") == []
        assert (tmp_path / ".walkit-data").exists() is False
        assert (tmp_path / "synced" / ".walkit-data").is_file()  # the rerun takes it as its own
        _ok(_run(["sync", str(raw), "--out", "synced", "-q", "--scheduler", cluster.address],
                 tmp_path))  # fmt: skip
    assert _hashes(tmp_path / "synced") == runs["local/sync"]


@pytest.mark.slow
def test_a_second_ctrl_c_stops_waiting_and_says_what_may_still_be_written(
    raw: Path, tmp_path: Path
) -> None:
    # The second Ctrl-C must land while a task still runs: on a quiet machine the tasks can end
    # first (then there is nothing to stop waiting for), so a few tries, each a fresh folder.
    for attempt in range(3):
        cwd = tmp_path / f"try{attempt}"
        cwd.mkdir()
        with _loopback("--nthreads", "1", workers=2) as cluster:
            code, output, _ = _interrupt_mid_task(raw, cwd, cluster, twice=True)
        assert code == 130, output
        assert output.strip().splitlines()[-1] == "interrupted: rerun to resume", output
        stopped = [line for line in output.splitlines() if line.startswith("stopped waiting:")]
        if stopped:
            break
    else:
        pytest.skip(
            "the tasks ended before the second Ctrl-C reached the command in 3 tries (a quiet "
            "machine): nothing was left to stop waiting for"
        )
    assert len(stopped) == 1, output
    assert re.fullmatch(
        r"stopped waiting: S0\d/T0\d on tcp://127\.0\.0\.1:\d+.* may still write into "
        + re.escape(str(cwd / "synced"))
        + r" until their tasks end, after this command has released the folder",
        stopped[0],
    ), stopped
    assert output.strip().splitlines()[-1] == "interrupted: rerun to resume"


def _with_version(tmp_path: Path, version: str) -> Path:
    """A copy of this walkit_data whose __version__ is `version`: a folder for PYTHONPATH."""
    shim = tmp_path / "other-walkit"
    shutil.copytree(Path(walkit_data.__file__).parent, shim / "walkit_data")
    init = shim / "walkit_data" / "__init__.py"
    text = init.read_text(encoding="utf-8")
    assert f'__version__ = "{walkit_data.__version__}"' in text
    init.write_text(text.replace(walkit_data.__version__, version), encoding="utf-8")
    return shim


def test_a_worker_running_another_walkit_data_is_refused_before_any_task(
    raw: Path, tmp_path: Path
) -> None:
    shim = _with_version(tmp_path, "0.0.9")
    path = os.pathsep.join([str(shim), os.environ.get("PYTHONPATH", "")])
    with _loopback("--nthreads", "1", env={"PYTHONPATH": path}) as cluster:
        result = _run(["sync", str(raw), "--out", "synced", "--scheduler", cluster.address],
                      tmp_path)  # fmt: skip
    assert result.returncode == 1, result.stdout + result.stderr
    assert result.stderr.strip().splitlines()[-1:] == [
        f"error: worker {_only_worker(result.stderr)} runs other versions than this client: "
        f"walkit-data 0.0.9 (here {walkit_data.__version__}); its files could differ: install "
        "the client's versions on every worker"
    ]
    assert not (tmp_path / "synced").exists()


def _only_worker(text: str) -> str:
    found = re.findall(r"tcp://127\.0\.0\.1:\d+", text)
    assert found, text
    return str(found[0])


def test_the_versions_that_make_the_bytes_are_compared_package_by_package() -> None:
    from walkit_data.cluster import OUTPUT_PACKAGES, environment_versions, version_mismatch

    mine = environment_versions()
    assert set(mine) == {"python", "walkit_data", *OUTPUT_PACKAGES}
    assert mine["walkit_data"] == walkit_data.__version__
    assert mine["numpy"] != "not installed"
    assert version_mismatch(mine, dict(mine)) is None
    other = {**mine, "numpy": "1.0.0", "cv2": "not installed"}
    assert version_mismatch(mine, other) == (
        f"numpy 1.0.0 (here {mine['numpy']}), opencv not installed (here {mine['cv2']})"
    )


def test_a_scheduler_file_that_does_not_exist_fails_within_the_connect_timeout(
    raw: Path, tmp_path: Path
) -> None:
    result = subprocess.run(
        [*CLI, "sync", str(raw), "--out", "synced", "--scheduler", "nosuch.json"],
        cwd=tmp_path, capture_output=True, text=True, timeout=60,  # it used to wait for ever
        env={**os.environ, **CONNECT_2S}, check=False,
    )  # fmt: skip
    assert result.returncode == 1, result.stdout + result.stderr
    assert result.stderr.strip().splitlines() == [
        "error: no Dask scheduler file at nosuch.json after 2 s: no such file (start the "
        "scheduler with --scheduler-file nosuch.json)"
    ]
    assert not (tmp_path / "synced").exists()


def test_a_port_that_accepts_and_never_answers_fails_within_the_connect_timeout(
    raw: Path, tmp_path: Path
) -> None:
    accepted: list[socket.socket] = []
    with socket.socket() as silent:
        silent.bind(("127.0.0.1", 0))
        silent.listen(8)
        port = silent.getsockname()[1]

        def accept() -> None:
            with contextlib.suppress(OSError):
                while True:
                    accepted.append(silent.accept()[0])  # and never a byte back

        threading.Thread(target=accept, daemon=True).start()
        result = subprocess.run(
            [*CLI, "sync", str(raw), "--out", "synced", "--scheduler", f"tcp://127.0.0.1:{port}"],
            cwd=tmp_path, capture_output=True, text=True, timeout=60,  # it used to hang
            env={**os.environ, **CONNECT_2S}, check=False,
        )  # fmt: skip
    for connection in accepted:
        connection.close()
    assert accepted, "the command never connected"
    assert result.returncode == 1, result.stdout + result.stderr
    assert result.stderr.strip().splitlines() == [
        f"error: the Dask scheduler at tcp://127.0.0.1:{port} does not answer: connected, but "
        "no Dask handshake within 2 s (is that port a Dask scheduler's?)"
    ]
    assert not (tmp_path / "synced").exists()


def test_a_closed_port_fails_within_the_connect_timeout_with_one_line(
    raw: Path, tmp_path: Path
) -> None:
    port = _free_port()  # nothing listens there
    result = subprocess.run(
        [*CLI, "sync", str(raw), "--out", "synced", "--scheduler", f"tcp://127.0.0.1:{port}"],
        cwd=tmp_path, capture_output=True, text=True, timeout=60,
        env={**os.environ, **CONNECT_2S}, check=False,
    )  # fmt: skip
    assert result.returncode == 1, result.stdout + result.stderr
    assert result.stderr.strip().splitlines() == [
        f"error: cannot reach the Dask scheduler at tcp://127.0.0.1:{port} within 2 s: "
        "Connection refused"
    ]


@pytest.mark.parametrize(
    ("scheduler", "reason"),
    [
        ("127.0.0.1", "has no port number: give it as tcp://127.0.0.1:8786"),
        ("tcp://127.0.0.1", "has no port number: give it as tcp://127.0.0.1:8786"),
        ("127.0.0.1:eighty", "the port must be 1-65535, got 'eighty'"),
        ("tcp://127.0.0.1:70000", "the port must be 1-65535, got '70000'"),
        ("http://127.0.0.1:8786", "unknown protocol http://"),
        ("tcp://", "is not a scheduler address"),
    ],
)
def test_a_malformed_scheduler_address_is_a_usage_error(
    raw: Path, tmp_path: Path, scheduler: str, reason: str
) -> None:
    result = _run(["sync", str(raw), "--out", "synced", "--scheduler", scheduler], tmp_path,
                  COLUMNS="300")  # fmt: skip
    assert result.returncode == 2, result.stdout + result.stderr
    assert reason in result.stderr, result.stderr
    assert "Traceback" not in result.stderr
    assert not (tmp_path / "synced").exists()


def _children_at_most(main: psutil.Process, until: Callable[[], bool]) -> int:
    """The most child processes `main` had at once until `until()` (polled), leaving out those
    it had already (an earlier test's resource tracker)."""
    before = {child.pid for child in main.children(recursive=True)}
    most = 0
    while not until():
        with contextlib.suppress(psutil.NoSuchProcess):
            now = [child for child in main.children(recursive=True) if child.pid not in before]
            most = max(most, len(now))
        time.sleep(0.01)
    return most


def _sleep_a_little(item: int) -> int:
    time.sleep(0.3)
    return item


def test_jobs_far_above_the_tasks_and_cpus_start_no_more_workers_than_the_cap(
    capfd: pytest.CaptureFixture[str],
) -> None:
    from walkit_data import cpus, parallel

    parallel._said.clear()
    items = list(range(3 * cpus.worker_limit()))  # more tasks than the machine's cap
    done = threading.Event()
    most: list[int] = []
    watcher = threading.Thread(
        target=lambda: most.append(_children_at_most(psutil.Process(), done.is_set))
    )
    watcher.start()
    try:
        outcomes = run_all(_sleep_a_little, items, jobs=100_000, show_progress=False)
        # ... and a second run of the same command says nothing more.
        run_all(_sleep_a_little, items[:2], jobs=100_000, show_progress=False)
    finally:
        done.set()
        watcher.join()
    assert [o.value for o in outcomes] == items
    assert 0 < most[0] <= cpus.worker_limit()
    said = [line for line in capfd.readouterr().err.splitlines() if line.startswith("workers:")]
    assert said == [
        f"workers: --jobs: {cpus.worker_limit()} worker processes, not 100000 (at most "
        f"{cpus.WORKERS_PER_CPU} per CPU, {cpus.usable_cpus()} CPUs here)"
    ]


def test_capped_workers_takes_the_least_of_the_request_the_tasks_and_the_machine(
    monkeypatch: pytest.MonkeyPatch, capfd: pytest.CaptureFixture[str]
) -> None:
    from walkit_data import cpus, parallel

    monkeypatch.setattr(cpus, "usable_cpus", lambda: 2)
    parallel._said.clear()
    assert parallel.capped_workers(2, 1, option="--jobs") == 1  # the default on one trial
    assert parallel.capped_workers(2, 24, option="--jobs") == 2
    assert capfd.readouterr().err == ""  # nothing was capped that anyone asked for
    assert parallel.capped_workers(32, 4, option="--jobs") == 4
    assert parallel.capped_workers(100_000, 360, option="--scheduler local:100000") == 8
    assert capfd.readouterr().err.splitlines() == [
        "workers: --jobs: 4 worker processes, not 32 (4 trials to do)",
        "workers: --scheduler local:100000: 8 worker processes, not 100000 (at most 4 per "
        "CPU, 2 CPUs here)",
    ]


def test_jobs_100000_on_a_small_acquisition_starts_one_worker_per_trial(
    raw: Path, tmp_path: Path
) -> None:
    """The command as a user types it (issue 23): 4 trials to do, so at most 4 workers."""
    process = subprocess.Popen(
        [*CLI, "sync", str(raw), "--out", "synced", "-q", "-j", "100000"],
        cwd=tmp_path, stdout=subprocess.PIPE, stderr=subprocess.PIPE, text=True,
    )  # fmt: skip
    try:
        most = _children_at_most(psutil.Process(process.pid), lambda: process.poll() is not None)
        _, errors = process.communicate(timeout=SYNC_TIMEOUT_S)
    finally:
        if process.poll() is None:
            process.kill()
    assert process.returncode == 0, errors
    assert 0 < most <= 4
    assert [line for line in errors.splitlines() if line.startswith("workers:")] == [
        "workers: --jobs: 4 worker processes, not 100000 (4 trials to do)"
    ]


def test_a_local_cluster_of_100000_starts_one_worker_per_task() -> None:
    from walkit_data import parallel

    parallel._said.clear()
    cloudpickle.register_pickle_by_value(sys.modules[__name__])  # workers cannot import tests
    try:
        with walkit_data.cluster.connect("local:100000") as on:
            outcomes = run_all(_trial, [0, 3], show_progress=False)
            started = len(on.worker_addresses())
    finally:
        cloudpickle.unregister_pickle_by_value(sys.modules[__name__])
    assert [o.value for o in outcomes] == [0, 30]
    assert started == 2


@pytest.mark.slow
def test_a_killed_scheduler_is_one_line_not_one_per_trial(raw: Path, tmp_path: Path) -> None:
    with _loopback("--nthreads", "1", workers=2) as cluster:
        process = subprocess.Popen(
            [*CLI, "sync", str(raw), "--out", "synced", "-q", "--scheduler", cluster.address],
            cwd=tmp_path, stdout=subprocess.PIPE, stderr=subprocess.PIPE, text=True,
        )  # fmt: skip
        try:
            deadline = time.monotonic() + 240
            while process.poll() is None and time.monotonic() < deadline:
                if _reading_on(cluster, raw):
                    break
                time.sleep(0.02)
            assert process.poll() is None, "sync ended before its scheduler could be killed"
            cluster.scheduler.kill()
            output, errors = process.communicate(timeout=SYNC_TIMEOUT_S)
        finally:
            if process.poll() is None:
                process.kill()
    assert process.returncode == 1, output + errors
    assert "Traceback" not in errors and "FutureCancelledError" not in errors
    assert "distributed." not in errors, errors  # no raw log line of Dask's
    lines = errors.strip().splitlines()
    assert len(lines) == 1, errors
    assert re.fullmatch(
        rf"error: lost the Dask scheduler at {re.escape(cluster.address)} with [1-4] trials? "
        r"not done; tasks still running on its workers may write into "
        + re.escape(str(tmp_path / "synced"))
        + r" until they end: rerun to resume once it is back",
        lines[0],
    ), lines


def test_a_task_on_a_worker_of_other_versions_refuses_to_run() -> None:
    """A worker that joins after the check at connect is checked by each task it gets."""
    from walkit_data.cluster import environment_versions
    from walkit_data.parallel import _call_in

    mine = environment_versions()
    run = walkit_data.atomic.run_id()  # a task adopts its client's run id: this test's own
    ran = _call_in(run, None, abs, -3, "S01/T01", mine)
    assert ran.ok and ran.value == 3
    client = {**mine, "numpy": "0.0.1"}  # what a client of another numpy sends
    refused = _call_in(run, None, abs, -3, "S01/T01", client)
    assert refused.refused and refused.value is None
    assert refused.error == (
        f"worker ? runs other versions than this client: numpy {mine['numpy']} (here 0.0.1); "
        "its files could differ: install the client's versions on every worker"
    )


def _profiler_enabled() -> bool:
    return bool(dask.config.get("distributed.worker.profile.enabled"))


def test_a_local_clusters_workers_run_without_dasks_profiler() -> None:
    """local:N's workers take no stack samples (a cost on Python-heavy tasks); the caller's
    config is left as it was."""
    before = dask.config.get("distributed.worker.profile.enabled")
    cloudpickle.register_pickle_by_value(sys.modules[__name__])
    try:
        with walkit_data.cluster.connect("local:2") as on:
            on.start_local(2)
            answers = on.client.run(_profiler_enabled)
    finally:
        cloudpickle.unregister_pickle_by_value(sys.modules[__name__])
    assert len(answers) == 2 and not any(answers.values())
    assert dask.config.get("distributed.worker.profile.enabled") == before


def test_the_systems_reason_names_a_refused_port_and_none_for_a_listening_one() -> None:
    """When Dask's last connect try times out (a loaded machine), the refusal is asked of the
    system once, so the line still says why."""
    from walkit_data.cluster import _system_reason

    assert _system_reason(f"tcp://127.0.0.1:{_free_port()}") == "Connection refused"
    with socket.socket() as listening:
        listening.bind(("127.0.0.1", 0))
        listening.listen()
        assert _system_reason(f"tcp://127.0.0.1:{listening.getsockname()[1]}") is None
    assert _system_reason("inproc://somewhere") is None
