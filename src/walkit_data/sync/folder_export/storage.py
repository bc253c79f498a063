"""A WALKit export's storage: a folder or a zip file (never unpacked), seen as relative POSIX
paths; a trial's location is its folder, or `<archive.zip>!/<folder inside>`.
"""

from __future__ import annotations

import contextlib
import os
import shutil
import tempfile
import zipfile
from collections.abc import Iterator
from pathlib import Path, PurePosixPath
from typing import IO, Final

from walkit_data.sync.errors import ExportError

__all__ = [
    "ZIP_SEPARATOR",
]


ZIP_SEPARATOR: Final = "!/"


class _Storage:
    """A folder or a zip file, seen as relative POSIX paths."""

    def __init__(self, root: Path) -> None:
        self.root = root
        self.zip: zipfile.ZipFile | None = None
        self._names: list[str] | None = None

    @property
    def is_zip(self) -> bool:
        return self.zip is not None

    def open_storage(self) -> None:
        if self.root.is_file():
            try:
                self.zip = zipfile.ZipFile(self.root)
            except (zipfile.BadZipFile, OSError) as exc:
                raise ExportError(f"not a readable zip: {exc}", path=self.root) from exc
        elif not self.root.is_dir():
            raise ExportError("export not found (neither a folder nor a .zip)", path=self.root)

    def close(self) -> None:
        if self.zip is not None:
            self.zip.close()
            self.zip = None

    def names(self) -> list[str]:
        """Every file, as a relative POSIX path, sorted."""
        if self._names is None:
            if self.zip is not None:
                self._names = sorted(
                    info.filename for info in self.zip.infolist() if not info.is_dir()
                )
            else:
                self._names = sorted(
                    path.relative_to(self.root).as_posix()
                    for path in self.root.rglob("*")
                    if path.is_file()
                )
        return self._names

    def display(self, name: str) -> str:
        return (
            f"{self.root}{ZIP_SEPARATOR}{name}" if self.zip is not None else str(self.root / name)
        )

    def open(self, name: str) -> IO[bytes]:
        try:
            if self.zip is not None:
                return self.zip.open(name)
            return (self.root / name).open("rb")
        except (KeyError, OSError) as exc:
            raise ExportError(f"cannot open: {exc}", path=self.display(name)) from exc

    def read_bytes(self, name: str) -> bytes:
        with self.open(name) as handle:
            return handle.read()

    @contextlib.contextmanager
    def local_path(self, name: str) -> Iterator[Path]:
        """A real file path for `name` (a temporary copy when it lives in a zip)."""
        if self.zip is None:
            yield self.root / name
            return
        suffix = PurePosixPath(name).suffix
        fd, tmp_name = tempfile.mkstemp(prefix="walkit_export_", suffix=suffix)
        tmp = Path(tmp_name)
        try:
            with os.fdopen(fd, "wb") as out, self.open(name) as member:
                shutil.copyfileobj(member, out, length=1 << 20)
            yield tmp
        finally:
            tmp.unlink(missing_ok=True)


def _split_location(location: str | Path) -> tuple[Path, str | None]:
    text = str(location)
    if ZIP_SEPARATOR in text:
        archive, inner = text.split(ZIP_SEPARATOR, 1)
        return Path(archive), inner.strip("/")
    return Path(text), None
