"""Labelling: gait events, JOY/VEL/Xsens labels, the final label, QC checks and the report."""

from __future__ import annotations

from walkit_data.labelling.errors import LabellingError, ThresholdsError
from walkit_data.labelling.gait import (
    EventMatch,
    GaitParameters,
    detect_events,
    evaluate_events,
    find_dropouts,
    match_times,
)
from walkit_data.labelling.labels import (
    LabelParameters,
    TransitionEstimate,
    TrialLabels,
    label_synced,
    label_trial,
    write_labels,
)
from walkit_data.labelling.sources import LabelSource
from walkit_data.labelling.trial import SyncedTrial, read_synced_trial

__all__ = [
    "EventMatch",
    "GaitParameters",
    "LabelParameters",
    "LabelSource",
    "LabellingError",
    "SyncedTrial",
    "ThresholdsError",
    "TransitionEstimate",
    "TrialLabels",
    "detect_events",
    "evaluate_events",
    "find_dropouts",
    "label_synced",
    "label_trial",
    "match_times",
    "read_synced_trial",
    "write_labels",
]
