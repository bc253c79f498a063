"""Traces the review page plots beside the walker's own signals: the pelvis yaw rate."""

from __future__ import annotations

from pathlib import Path

import numpy as np
import pyarrow.parquet as pq  # type: ignore[import-untyped]

from walkit_data.contracts import NS_PER_S, XSENS_FILE
from walkit_data.labelling import kinematics
from walkit_data.sync.files import read_checked_parquet

_YAW_COLUMNS = ("t_ns", *kinematics.QUATERNION_COLUMNS, kinematics.YAW_RATE_COLUMN)


def pelvis_yaw_rate(trial_dir: Path, trial: str, frame_t_ns: list[int]) -> list[float | None]:
    """The pelvis yaw rate (rad/s, smoothed as the QC report plots it) at each camera frame.

    Empty when the trial has no Xsens recording or its pelvis carries neither orientation nor
    angular velocity; None at frames outside the recording (no extrapolation).

    Raises:
        SyncedFileError: xsens.parquet exists but cannot be read.
    """
    path = trial_dir / XSENS_FILE
    if not path.is_file() or not frame_t_ns:
        return []
    present = set(pq.read_schema(path).names)
    columns = [column for column in _YAW_COLUMNS if column in present]
    xsens = read_checked_parquet(path, ("t_ns",), trial, columns=columns)
    heading = kinematics.pelvis_heading(xsens)
    if heading is None:
        return []
    t = xsens["t_ns"].to_numpy(np.int64)
    rate = kinematics.heading_rate(heading, (t - t[0]) / NS_PER_S)
    at = np.asarray(frame_t_ns, dtype=np.int64)
    values = kinematics.values_at(t, rate, at)
    inside = (at >= t[0]) & (at <= t[-1]) & np.isfinite(values)
    return [round(float(v), 4) if ok else None for v, ok in zip(values, inside, strict=True)]
