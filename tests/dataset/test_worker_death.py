"""A SIGKILLed build-balanced leaves no worker behind, and a rerun builds the same dataset."""

from __future__ import annotations

import hashlib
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


def test_sigkill_of_the_main_process_ends_its_workers_and_a_rerun_gives_the_same_files(
    built: tuple[Path, Path, object], tmp_path: Path
) -> None:
    synced, reference, _ = built
    out = tmp_path / "dataset"
    command = [
        *CLI, "build-balanced", str(synced), "--out", str(out), "--jobs", "2",
        "--test-subjects", "2", "--val-subjects", "", "--no-progress",
    ]  # fmt: skip
    process = subprocess.Popen(command, stdout=subprocess.DEVNULL, stderr=subprocess.DEVNULL)
    main = psutil.Process(process.pid)
    workers: list[psutil.Process] = []
    deadline = time.monotonic() + 120
    try:
        # Kill while the image writers run: a PNG is there and workers are busy.
        while time.monotonic() < deadline and process.poll() is None:
            workers = main.children(recursive=True)
            if workers and next(out.glob("*/S0*/T*/*/*.png"), None) is not None:
                break
            time.sleep(0.01)
        assert process.poll() is None and workers, "the build ended before it could be killed"
        main.send_signal(signal.SIGKILL)
    finally:
        process.wait()
    killed_at = time.monotonic()
    while time.monotonic() - killed_at < ORPHAN_LIMIT_S and not all(map(_gone, workers)):
        time.sleep(0.05)
    survivors = [worker.pid for worker in workers if not _gone(worker)]
    for pid in survivors:  # do not leave them to the other tests
        psutil.Process(pid).kill()
    assert survivors == [], f"workers alive {ORPHAN_LIMIT_S:g} s after the main process died"
    assert not (out / "manifest.json").exists(), "killed too late to test resuming"

    rerun = subprocess.run(command, capture_output=True, text=True, check=False)
    assert rerun.returncode == 0, rerun.stderr
    assert _hashes(out) == _hashes(reference)
