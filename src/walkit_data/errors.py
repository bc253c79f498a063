"""The error hierarchy: every error names the file, the trial and the reason."""

from __future__ import annotations

import errno
import os
import shutil
from pathlib import Path


class WalkitError(Exception):
    """An error a user can act on; its message is one line."""

    def __init__(
        self, reason: str, *, path: Path | str | None = None, trial: str | None = None
    ) -> None:
        self.reason = reason
        self.path = Path(path) if path is not None else None
        self.trial = trial
        super().__init__(self.one_line())

    def one_line(self) -> str:
        """The message as shown to a user: `trial: file: reason`."""
        parts = [part for part in (self.trial, str(self.path) if self.path else None) if part]
        return ": ".join([*parts, self.reason])


class ProtocolError(WalkitError):
    """A protocol file is missing a field, mistypes one or holds an invalid value."""


class UsageError(WalkitError):
    """A choice on the command line that the input cannot satisfy (exit 2), e.g. split subjects
    that the acquisition does not have; the message names what the input offers."""


class InputMissingError(WalkitError):
    """A stage's input folder is missing; the message names the command that makes it."""


class OutputRefusedError(WalkitError):
    """An output folder the stage may not write: the input, inside it, or someone else's files.

    The command line exits 2 (a usage error: choose another `--out`).
    """


class OutputBusyError(WalkitError):
    """Another run is writing the same output folder (its lock is held); exit 1."""


class StorageError(WalkitError):
    """The file system refused a write (full, over quota, read-only, permission): the run stops."""

    @classmethod
    def from_os_error(cls, exc: OSError) -> StorageError:
        """The one line for `exc`, naming its path (and the free space when the disk is full)."""
        if exc.filename is None:
            return cls(_WITHOUT_PATH.get(exc.errno or 0, "permission denied"))
        path = os.fsdecode(exc.filename)
        if exc.errno == errno.ENOSPC:
            reason = f"no space left on {path}: {_free_space(path)} free"
        elif exc.errno == errno.EDQUOT:
            reason = f"disk quota exceeded on {path}: {_free_space(path)} free"
        elif exc.errno == errno.EROFS:
            reason = f"read-only file system: {path}"
        else:
            reason = f"permission denied: {path}"
        return cls(reason)

    def one_line(self) -> str:
        """The reason alone: it names the path already."""
        return self.reason


_WITHOUT_PATH = {
    errno.ENOSPC: "no space left on device",
    errno.EDQUOT: "disk quota exceeded",
    errno.EROFS: "read-only file system",
}


def storage_error(exc: BaseException) -> StorageError | None:
    """The StorageError behind `exc` (itself or its causes), or None if the disk is not to blame.

    A permission error without a path (a signal, a lock) is not one; neither is an input that
    exists but cannot be read: that costs its trial only.
    """
    seen: set[int] = set()
    named: Path | None = None  # the path an outer WalkitError names, for an OSError without one
    current: BaseException | None = exc
    while current is not None and id(current) not in seen:
        seen.add(id(current))
        if isinstance(current, StorageError):
            return current
        if isinstance(current, WalkitError) and named is None:
            named = current.path
        if isinstance(current, OSError) and _refused_write(current):
            if current.filename is None and named is not None:
                current = OSError(current.errno, current.strerror, str(named))
            return StorageError.from_os_error(current)
        current = current.__cause__ or current.__context__
    return None


def _refused_write(exc: OSError) -> bool:
    if exc.errno in _WITHOUT_PATH:
        return True
    if exc.errno not in (errno.EACCES, errno.EPERM) or exc.filename is None:
        return False
    # os.path.exists, not Path.exists: inside a folder we may not enter, it says False.
    path = os.path.abspath(os.fsdecode(exc.filename))
    if os.path.exists(path):  # a file we may read but not write; else an unreadable input
        return os.access(path, os.R_OK)
    # Not there: refused to be made, unless a folder above it may not be entered (an input
    # inside a closed folder, which costs its trial only).
    folder = os.path.dirname(path)
    while not os.path.exists(folder) and folder != os.path.dirname(folder):
        folder = os.path.dirname(folder)
    return os.access(folder, os.X_OK)


def _free_space(path: str) -> str:
    folder = Path(path)
    while not folder.exists() and folder != folder.parent:
        folder = folder.parent
    try:
        free = shutil.disk_usage(folder).free
    except OSError:
        return "unknown"
    return format_bytes(free)


def format_bytes(size: float) -> str:
    """A size for people: `0 B`, `12.3 kB`, `1.2 GB` (powers of 1000)."""
    if size < 1000:
        return f"{size:.0f} B"
    for unit in ("kB", "MB", "GB"):
        size /= 1000
        if size < 1000:
            return f"{size:.1f} {unit}"
    return f"{size / 1000:.1f} TB"
