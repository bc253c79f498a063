"""Errors of the labelling stage: each names the file, the trial and the reason."""

from __future__ import annotations

from walkit_data.errors import WalkitError


class LabellingError(WalkitError):
    """A synced trial cannot be labelled (a file is missing, unreadable or lacks a column)."""


class ThresholdsError(LabellingError):
    """A QC thresholds file is unreadable or holds an unknown or mistyped entry."""
