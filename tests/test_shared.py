"""Shared mechanisms: atomic writes leave nothing half-written; run_all isolates failures."""

from __future__ import annotations

import errno
import json
import os
import re
import shutil
import signal
import subprocess
import sys
import tempfile
import time
from pathlib import Path

import pandas as pd
import psutil
import pytest

from walkit_data.atomic import atomic_dir, atomic_path, write_json, write_parquet
from walkit_data.errors import StorageError, WalkitError, storage_error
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
    old = os.umask(0o022)
    try:
        write_json(tmp_path / "a.json", {"schema_version": 1})
        with atomic_dir(tmp_path / "d") as tmp:
            (tmp / "x").write_text("1")
    finally:
        os.umask(old)
    assert (tmp_path / "a.json").stat().st_mode & 0o777 == 0o644
    assert (tmp_path / "d").stat().st_mode & 0o777 == 0o755


ORPHAN_LIMIT_S = 5.0  # the issue: no worker outlives the main process by more than a few s
_SLEEPING_RUN = """
import sys, time
from walkit_data import parallel
if sys.argv[1] == "watch-only":
    parallel._PR_SET_PDEATHSIG = 0  # prctl(0, ...) fails: only the parent watch is left
parallel.run_all(time.sleep, [60.0, 60.0], jobs=2, show_progress=False)
"""


@pytest.mark.parametrize("guard", ["pdeathsig", "watch-only"])
def test_workers_end_within_seconds_of_a_sigkilled_parent(guard: str) -> None:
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
    killed_at = time.monotonic()
    while time.monotonic() - killed_at < ORPHAN_LIMIT_S and not all(map(_gone, workers)):
        time.sleep(0.05)
    alive = [worker for worker in workers if not _gone(worker)]
    for worker in alive:  # not left to the other tests
        worker.kill()
    assert alive == []


def _gone(process: psutil.Process) -> bool:
    try:
        return process.status() == psutil.STATUS_ZOMBIE  # dead, waiting for init to reap it
    except psutil.NoSuchProcess:
        return True


def test_storage_errors_name_the_path_and_stop_only_for_the_disk(tmp_path: Path) -> None:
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
    ok = tmp_path / "ok"
    ok.mkdir()
    blocked = tmp_path / "blocked"
    blocked.write_text("a file where a folder should be")  # not a storage error: a trial's
    outcomes = run_all(_write_into, [str(ok), str(blocked / "sub")], jobs=2, show_progress=False)
    assert [o.ok for o in outcomes] == [True, False]
    read_only = tmp_path / "ro"
    read_only.mkdir()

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


_PROBE = """
import os, sys
from walkit_data.errors import storage_error
root = sys.argv[1]
probes = {
    "closed-input": lambda: open(os.path.join(root, "closed", "in.txt")),
    "unreadable-input": lambda: open(os.path.join(root, "open", "secret")),
    "read-only-file": lambda: open(os.path.join(root, "open", "ro.txt"), "w"),
    "new-file": lambda: open(os.path.join(root, "open", "new.txt"), "w"),
    "new-folder": lambda: os.mkdir(os.path.join(root, "open", "new")),
}
for name, probe in probes.items():
    try:
        probe()
        print(name, "no error")
    except OSError as exc:
        print(name, storage_error(exc))
"""


def test_a_refused_write_stops_but_an_unreadable_input_does_not() -> None:
    # Permissions bind only a user that is not root: as root, probe as nobody.
    prefix: list[str] = []
    if os.geteuid() == 0:
        if shutil.which("setpriv") is None:
            pytest.skip("probing permissions as nobody needs setpriv(1)")
        prefix = ["setpriv", "--reuid=65534", "--regid=65534", "--clear-groups"]
    root = Path(tempfile.mkdtemp(prefix="walkit-permissions-"))
    try:
        (root / "closed").mkdir()
        (root / "closed" / "in.txt").write_text("x")
        (root / "open").mkdir()
        (root / "open" / "secret").write_text("y")
        (root / "open" / "ro.txt").write_text("z")
        modes = {root: 0o755, root / "closed": 0o700, root / "open": 0o755,
                 root / "open" / "secret": 0o600, root / "open" / "ro.txt": 0o444}  # fmt: skip
        for path, mode in modes.items():
            path.chmod(mode)
        result = subprocess.run(
            [*prefix, sys.executable, "-c", _PROBE, str(root)],
            capture_output=True, text=True, check=True,
        )  # fmt: skip
    finally:
        shutil.rmtree(root)
    assert result.stdout.splitlines() == [
        "closed-input None",
        "unreadable-input None",
        f"read-only-file permission denied: {root}/open/ro.txt",
        f"new-file permission denied: {root}/open/new.txt",
        f"new-folder permission denied: {root}/open/new",
    ]


def test_stale_temporaries_are_removed_and_nothing_else(tmp_path: Path) -> None:
    from walkit_data.atomic import remove_stale_temporaries, run_id

    (tmp_path / ".T02.walkit-0badcafe.ab12.tmp").mkdir()  # a killed run's, with its id
    (tmp_path / ".T02.walkit-0badcafe.ab12.tmp" / "frames.arrow").write_text("half")
    (tmp_path / ".index.parquet.walkit-0badcafe.x9.tmp").write_text("half")
    (tmp_path / f".index.parquet.walkit-{run_id()}.x9.tmp").write_text("this run's: in use")
    (tmp_path / "T01").mkdir()
    (tmp_path / "notes.tmp").write_text("a person's file, not hidden")
    (tmp_path / ".notes.tmp").write_text("a person's hidden file")  # issue 26
    (tmp_path / ".user.tmp").mkdir()
    (tmp_path / ".user.tmp" / "mine.txt").write_text("a person's folder")
    (tmp_path / ".T03.ab12.tmp").write_text("no run id: not walkit-data's")
    (tmp_path / ".walkit-data").write_text("{}")
    assert remove_stale_temporaries([tmp_path]) == 2
    assert sorted(p.name for p in tmp_path.iterdir()) == [
        ".T03.ab12.tmp", f".index.parquet.walkit-{run_id()}.x9.tmp", ".notes.tmp",
        ".user.tmp", ".walkit-data", "T01", "notes.tmp",
    ]  # fmt: skip
    assert (tmp_path / ".user.tmp" / "mine.txt").is_file()


def test_temporaries_carry_the_run_id_and_a_run_sweeps_only_its_own(tmp_path: Path) -> None:
    from walkit_data.atomic import remove_run_temporaries, run_id, temporary_parts

    target = tmp_path / "S01" / "T01" / "labels.parquet"
    with atomic_path(target) as tmp:
        assert temporary_parts(tmp.name) == ("labels.parquet", run_id())
        tmp.write_bytes(b"new")
    with atomic_dir(tmp_path / "S01" / "T02") as folder:
        assert temporary_parts(folder.name) == ("T02", run_id())
    # What a task killed mid-write leaves, beside what a person and another run keep there.
    killed = tmp_path / "S01" / "T01" / f".frames.parquet.walkit-{run_id()}.k1.tmp"
    killed.write_bytes(b"half")
    (tmp_path / "S01" / f".T03.walkit-{run_id()}.k2.tmp").mkdir()
    kept = [
        tmp_path / "S01" / "T01" / ".my-corrections.tmp",
        tmp_path / "S01" / ".notes.tmp",
        tmp_path / "S01" / "T01" / ".frames.parquet.walkit-0badcafe.k1.tmp",
    ]
    for path in kept:
        path.write_text("not this run's")
    (tmp_path / ".user.tmp").mkdir()
    (tmp_path / ".user.tmp" / f".x.walkit-{run_id()}.k3.tmp").write_text("this run's")
    assert remove_run_temporaries([tmp_path]) == 3
    assert not killed.exists()
    assert not (tmp_path / "S01" / f".T03.walkit-{run_id()}.k2.tmp").exists()
    assert all(path.is_file() for path in kept)
    assert sorted(p.name for p in (tmp_path / ".user.tmp").iterdir()) == []
    assert target.read_bytes() == b"new"


def test_a_stopped_run_abandons_its_writes_and_their_temporaries(tmp_path: Path) -> None:
    from walkit_data import atomic

    target = tmp_path / "labels.parquet"
    atomic.write_bytes(target, b"old")
    run = atomic.run_id()
    try:
        with pytest.raises(atomic.RunStopped), atomic.atomic_path(target) as tmp:
            tmp.write_bytes(b"new")
            atomic.request_stop(run)  # Ctrl-C on the client, while this task writes
        with pytest.raises(atomic.RunStopped):
            atomic.write_bytes(tmp_path / "other.txt", b"x")  # nor does a later write start
    finally:
        atomic._stopped.discard(run)
    assert sorted(p.name for p in tmp_path.iterdir()) == ["labels.parquet"]
    assert target.read_bytes() == b"old"


def test_a_resync_carries_a_persons_tmp_named_files() -> None:
    from walkit_data.sync.pipeline import _kept_on_resync

    assert _kept_on_resync(".my-corrections.tmp")
    assert _kept_on_resync("notes.tmp")
    assert not _kept_on_resync(".frames.parquet.walkit-0badcafe.k1.tmp")
    assert not _kept_on_resync("frames.parquet")


def test_atomic_dir_puts_back_only_its_own_moved_aside_folder(tmp_path: Path) -> None:
    target = tmp_path / "T01"
    aside = tmp_path / ".T01.walkit-0badcafe.k1.old"  # a swap killed between its two renames
    aside.mkdir()
    (aside / "frames.parquet").write_text("the trial")
    persons = [tmp_path / ".T01.backup.old", tmp_path / ".T01.2024.old"]  # a person's copies
    for folder in persons:
        folder.mkdir()
        (folder / "mine.txt").write_text("keep")
    with pytest.raises(ValueError), atomic_dir(target):
        raise ValueError("the new trial fails")
    assert (target / "frames.parquet").read_text() == "the trial"
    assert not aside.exists()
    assert all((folder / "mine.txt").is_file() for folder in persons)
