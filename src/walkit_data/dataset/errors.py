"""Errors of the dataset stage."""

from __future__ import annotations

from walkit_data.errors import WalkitError


class DatasetError(WalkitError):
    """A synced trial or a dataset folder cannot be read, built or verified."""


class VerifyError(DatasetError):
    """A dataset folder does not match its manifest or its recorded counts."""
