"""Shared mechanisms: atomic writes leave nothing half-written; run_all isolates failures."""

from __future__ import annotations

import json
import re
from pathlib import Path

import pandas as pd
import pytest

from walkit_data.atomic import atomic_dir, atomic_path, write_json, write_parquet
from walkit_data.errors import WalkitError
from walkit_data.parallel import run_all


def test_atomic_path_keeps_old_file_when_writer_fails(tmp_path: Path) -> None:
    target = tmp_path / "out.txt"
    target.write_text("old")
    with pytest.raises(RuntimeError), atomic_path(target) as tmp:
        tmp.write_text("half")
        raise RuntimeError("interrupted")
    assert target.read_text() == "old"
    assert sorted(p.name for p in tmp_path.iterdir()) == ["out.txt"]


def test_atomic_dir_replaces_whole_folder_or_nothing(tmp_path: Path) -> None:
    target = tmp_path / "trial"
    with atomic_dir(target) as tmp:
        (tmp / "a.txt").write_text("1")
    with pytest.raises(ValueError), atomic_dir(target) as tmp:
        (tmp / "b.txt").write_text("2")
        raise ValueError("broken trial")
    assert sorted(p.name for p in target.iterdir()) == ["a.txt"]
    assert sorted(p.name for p in tmp_path.iterdir()) == ["trial"]
    with atomic_dir(target) as tmp:
        (tmp / "c.txt").write_text("3")
    assert sorted(p.name for p in target.iterdir()) == ["c.txt"]


def test_write_json_requires_schema_version(tmp_path: Path) -> None:
    with pytest.raises(ValueError, match="schema_version"):
        write_json(tmp_path / "x.json", {"a": 1})
    write_json(tmp_path / "x.json", {"schema_version": 1, "n": pd.Series([1, 2]).to_numpy()})
    assert json.loads((tmp_path / "x.json").read_text()) == {"schema_version": 1, "n": [1, 2]}


def test_write_parquet_round_trip(tmp_path: Path) -> None:
    frame = pd.DataFrame({"t_ns": [1, 2], "label": [0, 1]})
    write_parquet(tmp_path / "f.parquet", frame)
    pd.testing.assert_frame_equal(pd.read_parquet(tmp_path / "f.parquet"), frame)


def _square_or_fail(value: int) -> int:
    if value == 3:
        raise WalkitError("broken input", path="raw/S01/T03/walker.bag", trial="S01/T03")
    if value == 4:
        raise KeyError("surprise")
    return value * value


@pytest.mark.parametrize("jobs", [1, 2])
def test_run_all_isolates_failures_and_keeps_order(jobs: int) -> None:
    outcomes = run_all(_square_or_fail, [1, 2, 3, 4, 5], jobs=jobs, show_progress=False)
    assert [o.item for o in outcomes] == [1, 2, 3, 4, 5]
    assert [o.value for o in outcomes if o.ok] == [1, 4, 25]
    assert outcomes[2].error == "S01/T03: raw/S01/T03/walker.bag: broken input"
    assert outcomes[3].error is not None and outcomes[3].error.startswith("KeyError")
    assert outcomes[3].traceback is not None and "surprise" in outcomes[3].traceback


def test_atomic_outputs_get_umask_permissions(tmp_path: Path) -> None:
    import os

    old = os.umask(0o022)
    try:
        write_json(tmp_path / "a.json", {"schema_version": 1})
        with atomic_dir(tmp_path / "d") as tmp:
            (tmp / "x").write_text("1")
    finally:
        os.umask(old)
    assert (tmp_path / "a.json").stat().st_mode & 0o777 == 0o644
    assert (tmp_path / "d").stat().st_mode & 0o777 == 0o755


_SLEEPING_RUN = """
import sys, time
from walkit_data import parallel
if sys.argv[1] == "watch-only":
    parallel._PR_SET_PDEATHSIG = 0  # prctl(0, ...) fails: only the parent watch is left
parallel.run_all(time.sleep, [60.0, 60.0], jobs=2, show_progress=False)
"""


@pytest.mark.parametrize("guard", ["pdeathsig", "watch-only"])
def test_workers_end_within_seconds_of_a_sigkilled_parent(guard: str) -> None:
    import signal
    import subprocess
    import sys
    import time

    import psutil

    process = subprocess.Popen([sys.executable, "-c", _SLEEPING_RUN, guard])
    try:
        main = psutil.Process(process.pid)
        deadline = time.monotonic() + 60
        while len(main.children()) < 2 and time.monotonic() < deadline:
            time.sleep(0.02)
        workers = main.children()
        assert len(workers) == 2
        time.sleep(0.5)  # the workers are inside their 60 s tasks
    finally:
        process.send_signal(signal.SIGKILL)
        process.wait()
    gone, alive = psutil.wait_procs(workers, timeout=3 * 0.5 + 2)
    for worker in alive:
        worker.kill()
    assert alive == [] and len(gone) == 2


def test_storage_errors_name_the_path_and_stop_only_for_the_disk(tmp_path: Path) -> None:
    import errno

    from walkit_data.errors import StorageError, storage_error

    full = OSError(errno.ENOSPC, "No space left on device", str(tmp_path / "a" / "b.png"))
    found = storage_error(full)
    assert found is not None
    assert re.fullmatch(rf"no space left on {tmp_path}/a/b\.png: [\d.]+ [kMGT]?B free", str(found))
    # a write() on a full disk names no file: the WalkitError around it does
    try:
        try:
            raise OSError(errno.ENOSPC, "No space left on device")
        except OSError as exc:
            raise WalkitError("cannot create bag", path=tmp_path / "walker.bag") from exc
    except WalkitError as wrapped:
        assert str(storage_error(wrapped)).startswith(f"no space left on {tmp_path}/walker.bag: ")
    read_only = OSError(errno.EROFS, "Read-only file system", "/mnt/ro/synced")
    assert str(storage_error(read_only)) == "read-only file system: /mnt/ro/synced"
    denied = PermissionError(errno.EACCES, "Permission denied", str(tmp_path / "new"))
    assert str(storage_error(denied)) == f"permission denied: {tmp_path / 'new'}"
    assert isinstance(storage_error(denied), StorageError)
    assert storage_error(PermissionError(errno.EPERM, "Operation not permitted")) is None
    assert storage_error(FileNotFoundError(errno.ENOENT, "No such file", "x")) is None
    assert storage_error(ValueError("bad value")) is None


def _write_into(folder: str) -> None:
    Path(folder, "out.txt").write_text("x")


def test_a_storage_error_in_a_worker_stops_the_run(tmp_path: Path) -> None:
    from walkit_data.errors import StorageError

    ok = tmp_path / "ok"
    ok.mkdir()
    blocked = tmp_path / "blocked"
    blocked.write_text("a file where a folder should be")  # not a storage error: a trial's
    outcomes = run_all(_write_into, [str(ok), str(blocked / "sub")], jobs=2, show_progress=False)
    assert [o.ok for o in outcomes] == [True, False]
    read_only = tmp_path / "ro"
    read_only.mkdir()
    import subprocess

    mounted = subprocess.run(
        ["mount", "-t", "tmpfs", "-o", "ro,size=64k", "tmpfs", str(read_only)],
        capture_output=True,
        check=False,
    )
    if mounted.returncode != 0:
        pytest.skip("mounting a tmpfs is not permitted here")
    try:
        for jobs in (1, 2):
            with pytest.raises(StorageError, match=f"read-only file system: {read_only}/out.txt"):
                run_all(_write_into, [str(read_only), str(ok)], jobs=jobs, show_progress=False)
    finally:
        subprocess.run(["umount", str(read_only)], check=True)
