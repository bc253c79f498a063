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
import time
from collections.abc import Iterator
from pathlib import Path

import cloudpickle
import dask
import psutil
import pytest

import walkit_data.cluster
from walkit_data.cluster import PathCheck, _check_paths, _expected
from walkit_data.parallel import run_all

CLI = [sys.executable, "-m", "walkit_data.cli"]
LOCAL_CLUSTER = ["--scheduler", "local:2"]
# Untrimmed trials and transition frames go through the same tasks; without them the build
# writes 970 files instead of 8 888 (9 s instead of 74 s on the loaded 2-core machine).
BUILD = [
    "--test-subjects", "2", "--val-subjects", "", "--no-progress", "--no-untrimmed",
    "--transitions-s", "0",
]  # fmt: skip
TIMEOUT_S = 600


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


@contextlib.contextmanager
def _scheduler_and_worker(*worker: str, as_user: tuple[str, ...] = ()) -> Iterator[str]:
    """A real `dask scheduler` and one `dask worker` (with these options); the address."""
    scratch = Path(tempfile.mkdtemp(prefix="walkit-dask-worker-"))
    scratch.chmod(0o777)
    port = _free_port()
    address = f"tcp://127.0.0.1:{port}"
    dask = str(Path(sys.executable).with_name("dask"))
    quiet = {"stdout": subprocess.DEVNULL, "stderr": subprocess.DEVNULL}
    scheduler = subprocess.Popen(
        [dask, "scheduler", "--host", "127.0.0.1", "--port", str(port), "--no-dashboard"], **quiet
    )
    process = subprocess.Popen(
        [*as_user, dask, "worker", address, "--no-dashboard", "--no-nanny",
         "--local-directory", str(scratch), *worker],
        cwd=scratch, env={**os.environ, "HOME": str(scratch)}, **quiet,
    )  # fmt: skip
    try:
        yield address
    finally:
        for running in (process, scheduler):
            running.terminate()
            running.wait(timeout=30)
        shutil.rmtree(scratch, ignore_errors=True)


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
