"""build-balanced killed or interrupted midway: no worker survives, a rerun builds the same files.

SIGKILL of the main process alone (workers watch their parent) and Ctrl-C of the whole process
group, as a terminal sends it (exit 130, "interrupted: rerun to resume", no traceback).
"""

from __future__ import annotations

import hashlib
import os
import signal
import subprocess
import sys
import time
from pathlib import Path

import psutil

CLI = [sys.executable, "-m", "walkit_data.cli"]
# What the issue asks: no worker outlives the main process by more than a few seconds.
ORPHAN_LIMIT_S = 5.0


def _hashes(root: Path) -> dict[str, str]:
    return {
        str(path.relative_to(root)): hashlib.sha256(path.read_bytes()).hexdigest()
        for path in sorted(root.rglob("*"))
        if path.is_file()
    }


def _gone(process: psutil.Process) -> bool:
    try:
        return process.status() == psutil.STATUS_ZOMBIE  # dead, waiting for init to reap it
    except psutil.NoSuchProcess:
        return True


def _command(synced: Path, out: Path) -> list[str]:
    return [
        *CLI, "build-balanced", str(synced), "--out", str(out), "--jobs", "2",
        "--test-subjects", "2", "--val-subjects", "", "--no-progress",
    ]  # fmt: skip


def _start_until_writing(
    command: list[str], out: Path
) -> tuple[subprocess.Popen[str], list[psutil.Process]]:
    """Start the build; return once its image writers run (a PNG is there, workers are busy)."""
    process = subprocess.Popen(
        command, stdout=subprocess.PIPE, stderr=subprocess.PIPE, text=True, start_new_session=True
    )
    main = psutil.Process(process.pid)
    workers: list[psutil.Process] = []
    deadline = time.monotonic() + 120
    while time.monotonic() < deadline and process.poll() is None:
        workers = main.children(recursive=True)
        if workers and next(out.glob("*/S0*/T*/*/*.png"), None) is not None:
            break
        time.sleep(0.01)
    if process.poll() is not None or not workers:
        process.kill()
        process.communicate()
        raise AssertionError("the build ended before it could be stopped")
    return process, workers


def _survivors(workers: list[psutil.Process]) -> list[int]:
    """Worker pids still alive ORPHAN_LIMIT_S after now; they are killed, for the next tests."""
    start = time.monotonic()
    while time.monotonic() - start < ORPHAN_LIMIT_S and not all(map(_gone, workers)):
        time.sleep(0.05)
    alive = [worker.pid for worker in workers if not _gone(worker)]
    for worker in workers:
        if worker.pid in alive:
            worker.kill()
    return alive


def test_sigkill_of_the_main_process_ends_its_workers_and_a_rerun_gives_the_same_files(
    built: tuple[Path, Path, object], tmp_path: Path
) -> None:
    synced, reference, _ = built
    out = tmp_path / "dataset"
    process, workers = _start_until_writing(_command(synced, out), out)
    process.send_signal(signal.SIGKILL)  # the main process only: its workers are left alone
    process.communicate()
    assert _survivors(workers) == [], f"workers alive {ORPHAN_LIMIT_S:g} s after their parent"
    assert not (out / "manifest.json").exists(), "killed too late to test resuming"

    rerun = subprocess.run(_command(synced, out), capture_output=True, text=True, check=False)
    assert rerun.returncode == 0, rerun.stderr
    assert _hashes(out) == _hashes(reference)


def test_ctrl_c_exits_130_saying_rerun_and_the_rerun_gives_the_same_files(
    built: tuple[Path, Path, object], tmp_path: Path
) -> None:
    synced, reference, _ = built
    out = tmp_path / "dataset"
    process, workers = _start_until_writing(_command(synced, out), out)
    os.killpg(process.pid, signal.SIGINT)  # Ctrl-C in a terminal: the whole process group
    started = time.monotonic()
    _, stderr = process.communicate(timeout=60)
    stopped_s = time.monotonic() - started
    assert process.returncode == 130, stderr
    lines = [line.strip() for line in stderr.splitlines() if line.strip()]
    assert lines == ["interrupted: rerun to resume"]
    assert _survivors(workers) == []
    assert stopped_s < ORPHAN_LIMIT_S + 1, f"Ctrl-C took {stopped_s:.1f} s to stop the build"
    assert not (out / "manifest.json").exists(), "interrupted too late to test resuming"
    assert not list(out.rglob("*.tmp")), "a stopped worker left its temporary file"

    rerun = subprocess.run(_command(synced, out), capture_output=True, text=True, check=False)
    assert rerun.returncode == 0, rerun.stderr
    assert _hashes(out) == _hashes(reference)
