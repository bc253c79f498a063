"""Checking a dataset's files against its manifest.json before use, with a sha256 cache.

A consumer (the decoder) checks the files it is about to read: first the size of every one
(cheap: one stat each), then their sha256. Hashes are remembered between runs in a small cache
file, so a second run over an unchanged dataset only stats its files. A remembered hash is used
only when the file's size, inode, device, mtime and ctime are all as they were when it was
hashed; ctime cannot be set back by a user (`touch -d`, `os.utime` and `rsync -t` set only the
mtime), so an edit that restores the mtime is still seen.
"""

from __future__ import annotations

import json
import os
import time
from collections.abc import Iterable
from pathlib import Path
from typing import TYPE_CHECKING, Any, Final

from walkit_data.atomic import write_json
from walkit_data.contracts import SCHEMA_VERSION
from walkit_data.dataset.errors import VerifyError
from walkit_data.dataset.images import sha256_file

if TYPE_CHECKING:
    from walkit_data.dataset.files import Manifest

CHANGED: Final = "the dataset changed since it was built"

# A file changed less than this before it was hashed is not remembered: a second change within
# the same clock tick of the file system would leave its stat as it was.
SETTLED_NS: Final = 1_000_000_000

_Stamp = tuple[int, int, int, int, int]


def _stamp(stat: os.stat_result) -> _Stamp:
    return (stat.st_size, stat.st_ino, stat.st_dev, stat.st_mtime_ns, stat.st_ctime_ns)


class HashCache:
    """sha256 of files, remembered by (size, inode, device, mtime, ctime) between runs.

    Args:
        path: the cache file (JSON, written atomically by `save`); None keeps it in memory.

    Attributes:
        hashed: files whose content was read and hashed.
        reused: files whose hash came from the cache.
    """

    def __init__(self, path: Path | None = None) -> None:
        self.path = path
        self.hashed = 0
        self.reused = 0
        self._entries = self._load(path)
        self._changed = False

    def __repr__(self) -> str:
        return f"HashCache(path={self.path!r}, entries={len(self._entries)})"

    @staticmethod
    def _load(path: Path | None) -> dict[str, list[Any]]:
        # The cache is ours and only saves time: an unreadable one is started afresh.
        if path is None:
            return {}
        try:
            payload = json.loads(path.read_text(encoding="utf-8"))
        except (OSError, ValueError):
            return {}
        files = payload.get("files") if isinstance(payload, dict) else None
        if not isinstance(files, dict):
            return {}
        return {
            name: entry
            for name, entry in files.items()
            if isinstance(entry, list) and len(entry) == 6 and isinstance(entry[0], str)
        }

    def sha256(self, file: str | Path) -> str:
        """The sha256 hex digest of `file`, from the cache when its stat is unchanged.

        Raises:
            OSError: the file cannot be read.
        """
        key = os.path.abspath(file)
        before = os.stat(file)
        entry = self._entries.get(key)
        if entry is not None and tuple(entry[1:]) == _stamp(before):
            self.reused += 1
            return str(entry[0])
        started = time.time_ns()
        digest = sha256_file(Path(file))
        self.hashed += 1
        after = os.stat(file)
        if _stamp(after) == _stamp(before) and started - after.st_ctime_ns > SETTLED_NS:
            self._entries[key] = [digest, *_stamp(after)]
            self._changed = True
        return digest

    def save(self) -> None:
        """Write the cache file when something new was hashed (atomically)."""
        if self.path is None or not self._changed:
            return
        write_json(self.path, {"schema_version": SCHEMA_VERSION, "files": self._entries})
        self._changed = False


class ManifestCheck:
    """Files of a dataset checked against its manifest: every size first, then every sha256.

    Args:
        root: the dataset folder.
        manifest: its manifest.json.
        hashes: where hashes are computed and remembered.
    """

    def __init__(self, root: Path, manifest: Manifest, hashes: HashCache) -> None:
        self.root = root
        self.manifest = manifest
        self.hashes = hashes
        self.checked: set[str] = set()

    def __repr__(self) -> str:
        return f"ManifestCheck(root={str(self.root)!r}, files={len(self.manifest.files)})"

    def check(self, relatives: Iterable[str]) -> None:
        """Check files (paths relative to the dataset) against the manifest.

        Raises:
            VerifyError: the first file (in sorted order) that is not listed, is missing, or
                whose size or sha256 differs; the message names it.
        """
        names = sorted(set(relatives) - self.checked)
        base = os.fspath(self.root)  # plain strings: this runs once per image of a dataset
        for relative in names:
            entry = self.manifest.files.get(relative)
            if entry is None:
                raise VerifyError(f"not in manifest.json: {CHANGED}", path=self.root / relative)
            try:
                size = os.stat(os.path.join(base, relative)).st_size
            except FileNotFoundError as exc:
                raise VerifyError(
                    f"listed in manifest.json but missing: {CHANGED}", path=self.root / relative
                ) from exc
            except OSError as exc:
                raise VerifyError(
                    f"cannot read: {exc.strerror or exc}", path=self.root / relative
                ) from exc
            if size != entry.bytes:
                raise VerifyError(
                    f"size differs from manifest.json ({size} bytes, manifest.json says "
                    f"{entry.bytes}): {CHANGED}",
                    path=self.root / relative,
                )
        for relative in names:
            try:
                digest = self.hashes.sha256(os.path.join(base, relative))
            except OSError as exc:
                raise VerifyError(
                    f"cannot read: {exc.strerror or exc}", path=self.root / relative
                ) from exc
            if digest != self.manifest.files[relative].sha256:
                raise VerifyError(
                    f"sha256 differs from manifest.json: {CHANGED}", path=self.root / relative
                )
            self.checked.add(relative)
