"""The error hierarchy: every error names the file, the trial and the reason."""

from __future__ import annotations

import errno
from pathlib import Path

# A full or read-only disk fails every trial alike: stages raise these for the whole run instead
# of counting each trial failed.
DISK_ERRNOS = frozenset({errno.ENOSPC, errno.EDQUOT, errno.EROFS})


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


class InputMissingError(WalkitError):
    """A stage's input folder is missing; the message names the command that makes it."""
