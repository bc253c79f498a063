"""Atomic writes: a temporary name in the same folder, then a rename; a run's own temporaries.

Every temporary carries the id of the run that made it: `.<name>.walkit-<run>.<token>.tmp`
(`.old` for a folder moved aside), where `<run>` is drawn once per command and handed to its
workers (`adopt_run`). So a run removes only what it made itself (`remove_run_temporaries`), a
stage that holds its output's lock removes only what killed walkit-data runs left
(`remove_stale_temporaries`), and a person's `.notes.tmp` is never taken for one.

A run that is stopped (Ctrl-C on a cluster's client) asks its tasks to stop (`request_stop`):
every writer here checks before it writes and before it renames (`raise_if_stopped`), and a
stopped task unwinds with `RunStopped`, its temporaries removed on the way.
"""

from __future__ import annotations

import contextlib
import errno
import glob
import json
import os
import re
import secrets
import shutil
import tempfile
from collections.abc import Callable, Iterable, Iterator
from pathlib import Path
from typing import TYPE_CHECKING, Any, Final

if TYPE_CHECKING:
    import pandas as pd

_FULL = (errno.ENOSPC, errno.EDQUOT)
RUN_TAG: Final = "walkit-"
_TEMPORARY = re.compile(
    rf"^\.(?P<target>.+)\.{RUN_TAG}(?P<run>[0-9a-f]{{8}})\.(?P<token>[^.]+)\.(?P<kind>tmp|old)$"
)


class RunStopped(BaseException):
    """The run this task belongs to was stopped: the task abandons its writes.

    Not an Exception, so that no task's error handling takes it for a failure of its own.
    """


_run: dict[str, str] = {}  # "id": this process's run
_stopped: set[str] = set()  # runs whose tasks must stop (on a cluster worker)


def run_id() -> str:
    """The id of this process's run (8 hex digits), drawn on first use; workers adopt theirs."""
    current = _run.get("id")
    if current is None:
        current = _run["id"] = secrets.token_hex(4)
    return current


def adopt_run(run: str) -> None:
    """In a worker: write temporaries under `run`, the id of the run that sent the task."""
    _run["id"] = run


def request_stop(run: str) -> None:
    """Make every later write of `run`'s tasks in this process raise `RunStopped`."""
    _stopped.add(run)


def is_stopped(run: str) -> bool:
    """Whether `run` was stopped (in this process)."""
    return run in _stopped


def raise_if_stopped() -> None:
    """Raise `RunStopped` when this process's run was stopped: called before every write."""
    if _stopped and _run.get("id") in _stopped:
        raise RunStopped(_run["id"])


def temporary_parts(name: str) -> tuple[str, str] | None:
    """(target name, run id) of a walkit-data temporary's file name, None for any other name."""
    match = _TEMPORARY.match(name)
    return None if match is None else (match["target"], match["run"])


def is_temporary(name: str) -> bool:
    """Whether `name` is a walkit-data temporary (of any run), `.<name>.walkit-<run>.<x>.tmp`."""
    return _TEMPORARY.match(name) is not None


def _prefix(target: Path) -> str:
    return f".{target.name}.{RUN_TAG}{run_id()}."


def process_temporary(target: Path) -> Path:
    """A temporary path for `target` unique to this run and process (no random draw per file)."""
    return target.parent / f"{_prefix(target)}{os.getpid()}.tmp"


@contextlib.contextmanager
def atomic_path(target: Path) -> Iterator[Path]:
    """Yield a temporary path beside `target`; rename it onto `target` only on success."""
    raise_if_stopped()
    target.parent.mkdir(parents=True, exist_ok=True)
    fd, tmp_name = tempfile.mkstemp(prefix=_prefix(target), suffix=".tmp", dir=target.parent)
    os.close(fd)
    tmp = Path(tmp_name)
    try:
        yield tmp
        raise_if_stopped()
        # mkstemp makes the file 0600; outputs get the permissions a plain open() would give.
        if tmp.exists():
            tmp.chmod(0o666 & ~_umask())
        os.replace(tmp, target)
    except BaseException as exc:
        tmp.unlink(missing_ok=True)
        _name_the_path(exc, target)
        raise


def link_or_copy(source: Path, target: Path) -> None:
    """`target` as a hard link of `source` (a copy across file systems), written atomically."""
    # Already that file (a rerun): rename(2) onto a hard link of the same file does nothing and
    # would leave the temporary name behind.
    if target.exists() and os.path.samefile(source, target):
        return
    with atomic_path(target) as tmp:
        tmp.unlink()
        try:
            os.link(source, tmp)
        except OSError:
            shutil.copyfile(source, tmp)


@contextlib.contextmanager
def atomic_dir(target: Path, *, keep: Callable[[str], bool] | None = None) -> Iterator[Path]:
    """Yield a temporary folder beside `target`; it replaces `target` only on success.

    The previous `target` is moved aside under a name unique to this call before the new one
    takes its place; a run killed between the two renames leaves it there, and the next call
    puts it back before starting (so `target` is never lost).

    Args:
        target: the folder to write.
        keep: entries (by name) of the previous `target` to carry into the new one, e.g. files
            a person added; they are hard-linked (copied where links are not possible) before
            the swap, so a kill at any point leaves them in place.
    """
    raise_if_stopped()
    target.parent.mkdir(parents=True, exist_ok=True)
    _restore_moved_aside(target)
    tmp = Path(tempfile.mkdtemp(prefix=_prefix(target), suffix=".tmp", dir=target.parent))
    try:
        yield tmp
        raise_if_stopped()
        tmp.chmod(0o777 & ~_umask())
        if keep is not None and target.is_dir():
            for entry in sorted(target.iterdir()):
                if keep(entry.name) and not (tmp / entry.name).exists():
                    _link_tree(entry, tmp / entry.name)
        if target.exists():
            # An empty folder of a unique name: rename(2) may replace an empty folder.
            old = Path(tempfile.mkdtemp(prefix=_prefix(target), suffix=".old", dir=target.parent))
            os.replace(target, old)
            os.replace(tmp, target)
            shutil.rmtree(old, ignore_errors=True)
        else:
            os.replace(tmp, target)
    except BaseException as exc:
        shutil.rmtree(tmp, ignore_errors=True)
        _name_the_path(exc, target)
        raise


def _name_the_path(exc: BaseException, target: Path) -> None:
    # A write() on a full disk raises ENOSPC without a file name: the error line needs one.
    if isinstance(exc, OSError) and exc.filename is None and exc.errno in _FULL:
        exc.filename = str(target)


def _link_tree(source: Path, destination: Path) -> None:
    def link(src: str, dst: str) -> None:
        try:
            os.link(src, dst)
        except OSError:  # a file system without hard links
            shutil.copy2(src, dst)

    if source.is_dir() and not source.is_symlink():
        shutil.copytree(source, destination, symlinks=True, copy_function=link)
    elif source.is_symlink():
        os.symlink(os.readlink(source), destination)
    else:
        link(str(source), str(destination))


def _restore_moved_aside(target: Path) -> None:
    """Put back a `target` that a killed swap left moved aside; drop older copies."""
    aside = sorted(
        (
            path
            for path in target.parent.glob(f".{glob.escape(target.name)}.{RUN_TAG}*.old")
            if temporary_parts(path.name) is not None
        ),
        key=lambda path: path.stat().st_mtime_ns,
    )
    if aside and not target.exists():
        os.replace(aside.pop(), target)
    for path in aside:
        shutil.rmtree(path, ignore_errors=True)


def remove_stale_temporaries(folders: Iterable[Path]) -> int:
    """Remove the temporaries killed or stopped walkit-data runs left in `folders` (not below).

    Only walkit-data's own names (`.<name>.walkit-<run>.<token>.tmp`) of other runs than this
    one; any other file, a person's `.notes.tmp` included, stays. Only for folders the caller
    owns and holds the lock of: no other writer can be using them.

    Returns:
        How many were removed.
    """
    removed = 0
    current = run_id()
    for folder in folders:
        for leftover in folder.glob(f".*.{RUN_TAG}*.tmp"):
            parts = temporary_parts(leftover.name)
            if parts is not None and parts[1] != current:
                _remove_entry(leftover)
                removed += 1
    return removed


def remove_run_temporaries(roots: Iterable[Path], run: str | None = None) -> int:
    """Remove, anywhere under `roots`, the temporaries of `run` (this process's run by default).

    What a task killed mid-write (its worker process gone) leaves: the run that sent the task
    removes them once no task of it is running. Nothing of another run, or a person's, is
    touched.

    Returns:
        How many were removed.
    """
    run = run or run_id()
    removed = 0
    for root in roots:
        if not root.is_dir():
            continue
        for folder, dirs, files in os.walk(root):
            base = Path(folder)
            for name in [*dirs, *files]:
                parts = temporary_parts(name)
                if parts is None or parts[1] != run or not name.endswith(".tmp"):
                    continue
                _remove_entry(base / name)
                if name in dirs:
                    dirs.remove(name)
                removed += 1
    return removed


def _remove_entry(path: Path) -> None:
    if path.is_dir() and not path.is_symlink():
        shutil.rmtree(path, ignore_errors=True)
    else:
        path.unlink(missing_ok=True)


def _umask() -> int:
    mask = os.umask(0)
    os.umask(mask)
    return mask


def write_bytes(target: Path, data: bytes) -> None:
    """Write `data` to `target` atomically."""
    with atomic_path(target) as tmp:
        tmp.write_bytes(data)


def write_text(target: Path, text: str) -> None:
    """Write `text` (UTF-8) to `target` atomically."""
    write_bytes(target, text.encode("utf-8"))


def write_json(target: Path, payload: dict[str, Any]) -> None:
    """Write a JSON object atomically; it must carry `schema_version`."""
    if "schema_version" not in payload:
        raise ValueError(f"{target}: JSON payload lacks schema_version")
    write_text(target, json.dumps(payload, indent=2, sort_keys=False, default=_json_default) + "\n")


def write_parquet(target: Path, frame: pd.DataFrame) -> None:
    """Write a DataFrame as Parquet atomically (no pandas index)."""
    with atomic_path(target) as tmp:
        frame.to_parquet(tmp, index=False)


def _json_default(value: Any) -> Any:
    # numpy scalars and arrays show up in measurements; JSON wants plain Python.
    if hasattr(value, "tolist"):
        return value.tolist()
    if isinstance(value, Path):
        return str(value)
    raise TypeError(f"not JSON serialisable: {type(value).__name__}")
