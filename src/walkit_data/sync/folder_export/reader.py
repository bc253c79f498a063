"""One participant's WALKit export (`WalkitExport`) and its trials (`ExportTrial`), whose files
are read on demand; `find_exports` lists the exports of an acquisition.
"""

from __future__ import annotations

import contextlib
import io
from collections.abc import Iterable, Iterator
from dataclasses import dataclass, field, replace
from pathlib import Path
from types import TracebackType

import numpy as np

from walkit_data.sync.errors import ExportError
from walkit_data.sync.folder_export.layout import (
    DEFAULT_LAYOUT,
    ExportLayout,
    _glob_regex,
    _matches,
    depth_name_stamp,
    sync_name_stamp,
)
from walkit_data.sync.folder_export.media import (
    DepthStream,
    ExportVideo,
    avi_frame_count,
    read_stamp_file,
)
from walkit_data.sync.folder_export.storage import ZIP_SEPARATOR, _Storage
from walkit_data.sync.folder_export.workbooks import read_mvn_xlsx
from walkit_data.sync.mvnx import MvnxRecording, read_mvnx

__all__ = [
    "ExportTrial",
    "WalkitExport",
    "find_exports",
]


@dataclass
class ExportTrial:
    """One trial of a WALKit export; its files are read on demand, never all at once."""

    id: str
    folder: str  # relative POSIX path of the trial folder inside the export ("" for the root)
    start_ns: int
    location: str
    _storage: _Storage = field(repr=False)
    _files: tuple[str, ...] = field(repr=False)
    layout: ExportLayout = DEFAULT_LAYOUT

    def _rel(self, name: str) -> str:
        return name[len(self.folder) + 1 :] if self.folder else name

    def _full(self, rel: str) -> str:
        return f"{self.folder}/{rel}" if self.folder else rel

    def _error(self, reason: str, rel: str | None = None) -> ExportError:
        path = self._storage.display(self._full(rel)) if rel else self.location
        return ExportError(reason, path=path, trial=self.id)

    @property
    def files(self) -> tuple[str, ...]:
        """The trial's files, relative to its folder."""
        return tuple(self._rel(name) for name in self._files)

    def pick(self, role: str) -> str | None:
        """The one file playing `role` (a pattern field of ExportLayout), or None.

        Raises:
            ExportError: Two files match the role's first matching pattern (both named).
        """
        patterns: tuple[str, ...] = getattr(self.layout, role)
        exclude = self.layout.contacts if role == "xsens" else ()
        for pattern in patterns:
            regex = _glob_regex(pattern)
            found = [rel for rel in self.files if regex.match(rel) and not _matches(exclude, rel)]
            if len(found) > 1:
                raise self._error(
                    f"{len(found)} files match the {role} pattern {pattern!r}: "
                    f"{', '.join(found)} (set `{role}` in [export] of acquisition.toml "
                    "or with --export-layout)"
                )
            if found:
                return found[0]
        return None

    @contextlib.contextmanager
    def local_path(self, rel: str) -> Iterator[Path]:
        """A real file path for one of the trial's files (a temporary copy inside a zip)."""
        with self._storage.local_path(self._full(rel)) as path:
            yield path

    @property
    def xsens_file(self) -> str | None:
        """The Xsens export (relative path): the .mvnx if there is one, else the MVN .xlsx.

        Raises:
            ExportError: Several files match the chosen pattern.
        """
        return self.pick("xsens")

    @property
    def contacts_file(self) -> str | None:
        """The foot-contact workbook (the lab's "FC" .xlsx), or None.

        Raises:
            ExportError: Several files match.
        """
        return self.pick("contacts")

    def camera(self) -> ExportVideo:
        """The gait camera frames: stamps (int64 ns) and `avi:` references.

        Raises:
            ExportError: The video or its timestamp file is missing, doubled or unreadable.
        """
        video = self.pick("video")
        stamps_file = self.pick("video_stamps")
        for rel, role in ((video, "video"), (stamps_file, "video_stamps")):
            if rel is None:
                wanted = " or ".join(getattr(self.layout, role))
                raise self._error(f"missing {role}: no file matches {wanted}")
        assert video is not None and stamps_file is not None
        stamps, stamps_format = read_stamp_file(
            self._storage.read_bytes(self._full(stamps_file)),
            source=self._storage.display(self._full(stamps_file)),
            trial=self.id,
        )
        with self._storage.open(self._full(video)) as handle:
            frames = avi_frame_count(handle)
        warnings: list[str] = []
        if frames is None:
            warnings.append(
                f"{video}: frame count unreadable from the AVI header; trusted the stamps"
            )
        elif frames < stamps.size:
            warnings.append(
                f"{stamps_file} has {stamps.size} stamps for {frames} video frames: "
                f"dropped the last {stamps.size - frames}"
            )
            stamps = stamps[:frames]
        elif frames > stamps.size:
            warnings.append(
                f"{video} has {frames} frames for {stamps.size} stamps: "
                f"the last {frames - stamps.size} frames have no time and are left out"
            )
        refs = tuple(f"avi:{video}#{n}" for n in range(stamps.size))
        return ExportVideo(stamps, refs, frames, tuple(warnings), stamps_file, stamps_format)

    def depth(self) -> DepthStream:
        """The depth frames (files matching `depth`): stamps from their names, sorted by stamp.

        Raises:
            ExportError: A depth PNG whose name does not match `depth_name`, or names whose
                stamps run against their frame indices (a writer that did not mean `<nsec>`
                as the nanosecond count).
        """
        found: list[tuple[int, int, str]] = []
        for rel in self.files:
            if not _matches(self.layout.depth, rel):
                continue
            parsed = depth_name_stamp(rel, self.layout)
            if parsed is None:
                raise self._error(
                    f"depth file name does not match {self.layout.depth_name} "
                    "(<nsec>: at most 9 digits)",
                    rel,
                )
            found.append((parsed[0], parsed[1], rel))
        found.sort()
        indices = np.asarray([index for _, index, _ in found], dtype=np.int64)
        if indices.size > 1 and (indices >= 0).all() and np.any(np.diff(indices) <= 0):
            first = int(np.flatnonzero(np.diff(indices) <= 0)[0])
            raise self._error(
                f"depth frames sorted by the stamp in their names run against their frame "
                f"index ({found[first][2]} before {found[first + 1][2]}): <nsec> is read as "
                "the nanosecond count",
                found[first + 1][2],
            )
        warnings: tuple[str, ...] = ()
        others = [rel for rel in self.files if rel.lower().endswith(".png")]
        if not found and others:
            # PNGs under another name are most likely the depth frames: say why none was read.
            warnings = (
                f"no depth frame: no file matches {' or '.join(self.layout.depth)} "
                f"({len(others)} other .png files, e.g. {others[0]}; set `depth` in [export])",
            )
        return DepthStream(
            np.asarray([stamp for stamp, _, _ in found], dtype=np.int64),
            tuple(f"png:{rel}" for _, _, rel in found),
            indices,
            warnings,
        )

    def read_xsens(
        self,
        *,
        channels: Iterable[str] | None = None,
        segments: Iterable[str] | None = None,
        contacts_required: bool = False,
        allow_truncated: bool = False,
        frame_rate: float | None = None,
    ) -> MvnxRecording:
        """Read the trial's Xsens export (.mvnx via read_mvnx, else .xlsx via read_mvn_xlsx).

        Args:
            channels: MVNX channel names to read; None reads all.
            segments: Segments to keep in segment channels; None keeps all.
            contacts_required: Raise when the export has no foot contacts (always, for .xlsx).
            allow_truncated: Keep the complete frames of a truncated .mvnx.
            frame_rate: For an .xlsx without a "Frame Rate" in its General Information sheet.

        Returns:
            The recording (an .xlsx gives `foot_contacts=None`).

        Raises:
            ExportError: The trial has no Xsens export.
            MvnxError: The export is unreadable (or has no contacts when they are required).
        """
        rel = self.xsens_file
        contacts_rel = self.contacts_file
        if rel is None:
            wanted = " or ".join(self.layout.xsens)
            only = f"; {contacts_rel} holds foot contacts only" if contacts_rel else ""
            raise self._error(
                f"no Xsens export in the trial folder (no file matches {wanted}{only})"
            )
        name = self._storage.display(self._full(rel))
        unread = [
            other
            for other in self.files
            if other != rel
            and _matches(self.layout.xsens, other)
            and not _matches(self.layout.contacts, other)
        ]
        if rel.lower().endswith(".mvnx"):
            with self._storage.open(self._full(rel)) as handle:
                recording = read_mvnx(
                    handle,
                    channels=channels,
                    segments=segments,
                    contacts_required=contacts_required,
                    allow_truncated=allow_truncated,
                    name=name,
                    trial=self.id,
                )
            ignored = [f"{other} not read: {rel} is" for other in unread]
            if contacts_rel is not None:
                ignored.append(f"{contacts_rel} ignored: the MVNX carries the foot contacts")
            if not ignored:
                return recording
            return replace(recording, warnings=(*recording.warnings, *ignored))
        contacts = None
        if contacts_rel is not None:
            contacts = io.BytesIO(self._storage.read_bytes(self._full(contacts_rel)))
        return read_mvn_xlsx(
            io.BytesIO(self._storage.read_bytes(self._full(rel))),
            channels=channels,
            segments=segments,
            contacts_required=contacts_required,
            frame_rate=frame_rate,
            name=name,
            trial=self.id,
            contacts=contacts,
            contacts_name=(
                None if contacts_rel is None else self._storage.display(self._full(contacts_rel))
            ),
        )


class WalkitExport:
    """One participant's WALKit export, a folder or a .zip, as a context manager.

    Example:
        >>> with WalkitExport(Path("raw/S01.zip")) as export:  # doctest: +SKIP
        ...     for trial in export.trials:
        ...         camera = trial.camera()
    """

    def __init__(self, path: Path | str, *, layout: ExportLayout = DEFAULT_LAYOUT) -> None:
        self.path = Path(path)
        self.layout = layout
        self._storage = _Storage(self.path)
        self._trials: tuple[ExportTrial, ...] | None = None
        self._open = False

    def __enter__(self) -> WalkitExport:
        self._storage.open_storage()
        self._open = True
        return self

    def __exit__(
        self,
        exc_type: type[BaseException] | None,
        exc: BaseException | None,
        tb: TracebackType | None,
    ) -> None:
        self._storage.close()
        self._open = False

    @property
    def is_zip(self) -> bool:
        """Whether the export is a zip archive."""
        return self._storage.is_zip

    @property
    def trials(self) -> tuple[ExportTrial, ...]:
        """The trials, sorted by id.

        Raises:
            ExportError: Used outside `with`, or a folder with two sync files.
        """
        if not self._open:
            raise ExportError("WalkitExport used outside its `with` block", path=self.path)
        if self._trials is None:
            self._trials = tuple(self._find_trials())
        return self._trials

    def trial(self, trial_id: str) -> ExportTrial:
        """The trial with id `trial_id` (its folder path relative to the export root).

        Raises:
            ExportError: No such trial.
        """
        for trial in self.trials:
            if trial.id == trial_id:
                return trial
        known = ", ".join(t.id for t in self.trials) or "none"
        raise ExportError(f"no trial {trial_id!r} (trials: {known})", path=self.path)

    def _find_trials(self) -> Iterator[ExportTrial]:
        names = self._storage.names()
        by_folder: dict[str, list[str]] = {}
        for name in names:
            folder, _, base = name.rpartition("/")
            if not _matches(self.layout.start_stamp, base):
                continue
            if sync_name_stamp(base, self.layout) is None:
                raise ExportError(
                    f"start stamp file name does not match {self.layout.start_stamp_name} "
                    "(<nsec>: at most 9 digits)",
                    path=self._storage.display(name),
                )
            by_folder.setdefault(folder, []).append(base)
        # A zip made of the participant folder holds everything under one top folder: trial ids
        # are relative to it, so that the folder and the zip of one export name trials alike.
        base = ""
        if self._storage.is_zip:
            tops = {name.split("/", 1)[0] for name in names}
            if len(tops) == 1 and all("/" in name for name in names):
                base = f"{tops.pop()}/"
        # Each file belongs to the deepest trial folder above it (one pass, however many trials).
        owned: dict[str, list[str]] = {}
        for name in names:
            parts = name.split("/")
            for depth in range(len(parts) - 1, -1, -1):
                parent = "/".join(parts[:depth])
                if parent in by_folder:
                    owned.setdefault(parent, []).append(name)
                    break
        for folder in sorted(by_folder):
            stamps = by_folder[folder]
            relative = folder[len(base) :] if base and folder.startswith(base) else folder
            trial_id = relative or self.path.stem
            if len(stamps) > 1:
                raise ExportError(
                    f"several start stamp files: {', '.join(sorted(stamps))}",
                    path=self._storage.display(folder or "."),
                    trial=trial_id,
                )
            start = sync_name_stamp(stamps[0], self.layout)
            assert start is not None
            files = tuple(owned.get(folder, ()))
            if self._storage.is_zip:
                location = f"{self.path}{ZIP_SEPARATOR}{folder}"
            else:
                location = str(self.path / folder) if folder else str(self.path)
            yield ExportTrial(
                id=trial_id,
                folder=folder,
                start_ns=start,
                location=location,
                _storage=self._storage,
                _files=files,
                layout=self.layout,
            )


def find_exports(raw: Path, layout: ExportLayout | None = None) -> list[Path]:
    """Participant exports directly under `raw`: `*.zip` files and folders with a start stamp.

    Args:
        raw: The acquisition folder.
        layout: Names the start stamp files (`start_stamp`); the defaults when None.

    Returns:
        Sorted paths (folders that hold a `walker.bag`-style layout are not exports).
    """
    patterns = (layout or DEFAULT_LAYOUT).start_stamp
    found: list[Path] = []
    for entry in sorted(raw.iterdir()):
        is_zip = entry.is_file() and entry.suffix.lower() == ".zip"
        # matched as the trials' files are (case-insensitively): not Path.rglob's own matching
        if is_zip or (
            entry.is_dir()
            and any(_matches(patterns, path.name) and path.is_file() for path in entry.rglob("*"))
        ):
            found.append(entry)
    return found
