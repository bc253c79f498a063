"""The tiny acquisition's folders and the tools that keep a shared folder tree honest.

tests/conftest.py builds the shared trees with these; tests import `Acquisition` and
`writable_copy` from here (`from shared_acquisition import Acquisition`).
"""

from __future__ import annotations

import hashlib
import os
import shutil
import stat
import tomllib
from collections.abc import Iterable
from dataclasses import dataclass
from pathlib import Path

SMALL_PROTOCOL = """\
extends = "walkit"
name = "walkit-tests-small"
description = "the four circuits at 1 m/s, once each, 3 s standing, a 64x48 camera"
repetitions = 1
speeds_mps = [1.0]

[phases]
standing_before_s = 3.0
standing_after_s = 3.0

[camera]
width = 64
height = 48
"""
TINY_SEED = 0
TINY_TRIALS = ("T01", "T02")
PARTS = ("raw", "synced", "reports")


@dataclass(frozen=True)
class Acquisition:
    """An acquisition's folders side by side under `root`: raw/, synced/ and reports/ (those
    its stage has made), as the stages lay them out (sync.json names raw/ relatively)."""

    root: Path

    @property
    def raw(self) -> Path:
        return self.root / "raw"

    @property
    def synced(self) -> Path:
        return self.root / "synced"

    @property
    def reports(self) -> Path:
        return self.root / "reports"

    @property
    def camera(self) -> tuple[int, int]:
        """(width, height) of the camera, as simulate wrote it into raw/acquisition.toml."""
        camera = tomllib.loads((self.raw / "acquisition.toml").read_text())["camera"]
        return int(camera["width"]), int(camera["height"])

    def copy(self, into: Path, parts: Iterable[str] = PARTS) -> Acquisition:
        """A writable copy of `parts` (those this stage has) under `into`, in the same layout."""
        for part in parts:
            if (self.root / part).is_dir():
                writable_copy(self.root / part, into / part)
        return Acquisition(into)


def writable_copy(source: Path, destination: Path) -> Path:
    """shutil.copytree (contents, modes and times; links followed), then every entry made
    writable by its owner: the shared trees are read-only and copy2 copies modes."""
    shutil.copytree(source, destination, symlinks=False)
    for path in [destination, *destination.rglob("*")]:
        path.chmod(path.stat().st_mode | stat.S_IWUSR)
    return destination


# -- building once, keeping read-only, checking -----------------------------------------------


def entries(folder: Path) -> list[Path]:
    return sorted([folder, *folder.rglob("*")])


def signature(folder: Path) -> dict[str, tuple[int, ...]]:
    """Every entry's name with, for files, size, modification time and inode: what a write,
    a replacement, a new or a removed file changes (a read changes none of them)."""
    found: dict[str, tuple[int, ...]] = {}
    for path in entries(folder):
        info = path.lstat()
        key = path.relative_to(folder).as_posix()
        found[key] = (
            (info.st_size, info.st_mtime_ns, info.st_ino) if stat.S_ISREG(info.st_mode) else ()
        )
    return found


def digest(folder: Path) -> str:
    digest = hashlib.sha256()
    for path in entries(folder):
        digest.update(path.relative_to(folder).as_posix().encode() + b"\0")
        if path.is_symlink():
            digest.update(b"link:" + os.readlink(path).encode())
        elif path.is_file():
            digest.update(hashlib.sha256(path.read_bytes()).digest())
        digest.update(b"\0")
    return digest.hexdigest()


def make_read_only(folder: Path) -> None:
    for path in reversed(entries(folder)):  # a folder's entries before the folder itself
        path.chmod(path.stat().st_mode & ~(stat.S_IWUSR | stat.S_IWGRP | stat.S_IWOTH))


def remove_tree(folder: Path) -> None:
    for path in entries(folder):
        if path.is_dir() and not path.is_symlink():
            path.chmod(path.stat().st_mode | stat.S_IWUSR)
    shutil.rmtree(folder)


@dataclass
class Shared:
    """A shared tree this test process uses: what it must stay."""

    folder: Path
    files: dict[str, tuple[int, ...]]
    sha256: str

    def changes(self) -> list[str]:
        now = signature(self.folder)
        names = sorted(set(now) | set(self.files))
        return [name for name in names if now.get(name) != self.files.get(name)]
