"""Atomic writes: a temporary name in the same folder, then a rename."""

from __future__ import annotations

import contextlib
import errno
import json
import os
import shutil
import tempfile
from collections.abc import Callable, Iterable, Iterator
from pathlib import Path
from typing import TYPE_CHECKING, Any

if TYPE_CHECKING:
    import pandas as pd

_FULL = (errno.ENOSPC, errno.EDQUOT)


@contextlib.contextmanager
def atomic_path(target: Path) -> Iterator[Path]:
    """Yield a temporary path beside `target`; rename it onto `target` only on success."""
    target.parent.mkdir(parents=True, exist_ok=True)
    fd, tmp_name = tempfile.mkstemp(prefix=f".{target.name}.", suffix=".tmp", dir=target.parent)
    os.close(fd)
    tmp = Path(tmp_name)
    try:
        yield tmp
        # mkstemp makes the file 0600; outputs get the permissions a plain open() would give.
        if tmp.exists():
            tmp.chmod(0o666 & ~_umask())
        os.replace(tmp, target)
    except BaseException as exc:
        tmp.unlink(missing_ok=True)
        _name_the_path(exc, target)
        raise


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
    target.parent.mkdir(parents=True, exist_ok=True)
    _restore_moved_aside(target)
    tmp = Path(tempfile.mkdtemp(prefix=f".{target.name}.", suffix=".tmp", dir=target.parent))
    try:
        yield tmp
        tmp.chmod(0o777 & ~_umask())
        if keep is not None and target.is_dir():
            for entry in sorted(target.iterdir()):
                if keep(entry.name) and not (tmp / entry.name).exists():
                    _link_tree(entry, tmp / entry.name)
        if target.exists():
            # An empty folder of a unique name: rename(2) may replace an empty folder.
            old = Path(
                tempfile.mkdtemp(prefix=f".{target.name}.", suffix=".old", dir=target.parent)
            )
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
        target.parent.glob(f".{target.name}.*.old"), key=lambda path: path.stat().st_mtime_ns
    )
    if aside and not target.exists():
        os.replace(aside.pop(), target)
    for path in aside:
        shutil.rmtree(path, ignore_errors=True)


def remove_stale_temporaries(folders: Iterable[Path]) -> int:
    """Remove the temporaries (`.<name>.<token>.tmp`) a killed or stopped run left in `folders`.

    Only for folders the caller owns and holds the lock of: no other writer can be using them.

    Returns:
        How many were removed.
    """
    removed = 0
    for folder in folders:
        for leftover in folder.glob(".*.tmp"):
            if leftover.is_dir() and not leftover.is_symlink():
                shutil.rmtree(leftover, ignore_errors=True)
            else:
                leftover.unlink(missing_ok=True)
            removed += 1
    return removed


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
