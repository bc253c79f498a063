"""Errors of the dataset stage."""

from __future__ import annotations

from pathlib import Path

from walkit_data.errors import WalkitError


class DatasetError(WalkitError):
    """A synced trial or a dataset folder cannot be read, built or verified."""


class VerifyError(DatasetError):
    """A dataset folder does not match its manifest or its recorded counts."""


class TrialsFailedError(DatasetError):
    """Nothing could be built because trials failed; `failures` holds one line per trial."""

    def __init__(self, failures: list[str], *, path: Path | str | None = None) -> None:
        self.failures = failures
        super().__init__(
            f"nothing to build: {len(failures)} trial(s) failed, first {failures[0]}", path=path
        )
