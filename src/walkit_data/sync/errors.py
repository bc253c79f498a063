"""Errors of the sync stage: each names the file, the trial and the reason."""

from __future__ import annotations

from pathlib import Path

from walkit_data.errors import WalkitError


class SyncError(WalkitError):
    """A raw acquisition could not be read or synchronised."""


class BagError(SyncError):
    """A ROS bag is missing, unreadable, unindexed or lacks a needed topic."""


class MvnxError(SyncError):
    """An Xsens MVNX file is malformed, truncated or lacks what was asked for."""


class MvnxTruncatedError(MvnxError):
    """An MVNX file ends before its closing tags (the recorder died)."""


class ContactsMissingError(MvnxError):
    """Foot contacts were required but the export carries none."""


class ExportError(SyncError):
    """A WALKit folder export (folder or zip) is incomplete or malformed."""


class ClockError(SyncError):
    """The Xsens clock could not be aligned to the walker clock."""


class FrameDecodeError(SyncError):
    """A referenced camera frame cannot be read or decoded; `ref` names the frame reference."""

    def __init__(
        self, reason: str, *, ref: str, path: Path | str | None = None, trial: str | None = None
    ) -> None:
        self.ref = ref
        super().__init__(reason, path=path, trial=trial)


class GuardError(SyncError):
    """A trial's Xsens recording cannot be its own (implausible drift or length)."""
