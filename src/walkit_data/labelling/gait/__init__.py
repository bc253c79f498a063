"""Gait events from Xsens foot contacts: heel strikes, toe offs, dropouts, and their evaluation.

Everything here is a pure function over numpy arrays on the walker clock (int64 ns), at the
Xsens rate. Contacts are int8 columns lh, lt, rh, rt: 1 contact, 0 none, -1 no sample.
"""

from __future__ import annotations

from walkit_data.labelling.gait.contacts import (
    DROPOUT_COLUMNS,
    EVENT_COLUMNS,
    FEET,
    GaitParameters,
    change_time,
    debounce,
    detect_events,
    find_dropouts,
    heel_offs,
    merge_short_runs,
    runs,
    stride_anomalies,
)
from walkit_data.labelling.gait.evaluation import EventMatch, evaluate_events, match_times
from walkit_data.labelling.gait.foot_motion import (
    FOOT_SEGMENTS,
    FootMotionParameters,
    SlideParameters,
    correct_sliding_toe_offs,
    foot_channels,
    foot_positions,
    motion_events,
)
from walkit_data.labelling.gait.reconcile import (
    ReconciledEvents,
    ReconcileParameters,
    reconcile_with_motion,
)

__all__ = [
    "DROPOUT_COLUMNS",
    "EVENT_COLUMNS",
    "FEET",
    "FOOT_SEGMENTS",
    "EventMatch",
    "FootMotionParameters",
    "GaitParameters",
    "ReconcileParameters",
    "ReconciledEvents",
    "SlideParameters",
    "change_time",
    "correct_sliding_toe_offs",
    "debounce",
    "detect_events",
    "evaluate_events",
    "find_dropouts",
    "foot_channels",
    "foot_positions",
    "heel_offs",
    "match_times",
    "merge_short_runs",
    "motion_events",
    "reconcile_with_motion",
    "runs",
    "stride_anomalies",
]
