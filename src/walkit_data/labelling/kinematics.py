"""Xsens kinematics for label correction: pelvis yaw rate and where a turn starts and ends.

Pure functions over numpy arrays; the channel names are those of xsens.parquet
(docs/internals.md): `Pelvis_angularVelocity_z` when present, else the yaw of
`Pelvis_orientation_q0..q3` (q0 the scalar part, MVN's order) differentiated.
"""

from __future__ import annotations

from dataclasses import dataclass

import numpy as np
import numpy.typing as npt
import pandas as pd

from walkit_data.contracts import NS_PER_S

FloatArray = npt.NDArray[np.float64]
IntArray = npt.NDArray[np.int64]

QUATERNION_COLUMNS = tuple(f"Pelvis_orientation_q{i}" for i in range(4))
YAW_RATE_COLUMN = "Pelvis_angularVelocity_z"


def quaternion_yaw(q: FloatArray) -> FloatArray:
    """Yaw (rotation about z, rad, counter-clockwise) of (n, 4) quaternions q0 q1 q2 q3 (w x y z).

    Args:
        q: (n, 4) unit quaternions, scalar first.

    Returns:
        (n,) yaw in (-pi, pi].
    """
    w, x, y, z = q[:, 0], q[:, 1], q[:, 2], q[:, 3]
    return np.asarray(np.arctan2(2.0 * (w * z + x * y), 1.0 - 2.0 * (y * y + z * z)), np.float64)


def smooth(values: FloatArray, samples: int) -> FloatArray:
    """Centred moving average over `samples` (odd is best); the edges use what exists.

    Args:
        values: 1-D signal.
        samples: window length.

    Returns:
        The smoothed signal, same length.
    """
    if samples <= 1 or len(values) == 0:
        return values.astype(np.float64, copy=True)
    kernel = np.ones(samples, dtype=np.float64)
    num = np.convolve(values, kernel, mode="same")
    den = np.convolve(np.ones_like(values, dtype=np.float64), kernel, mode="same")
    return np.asarray(num / den, np.float64)


def pelvis_yaw_rate(xsens: pd.DataFrame, smooth_s: float = 0.15) -> FloatArray | None:
    """Pelvis yaw rate (rad/s, CCW positive, right turns negative), smoothed.

    Args:
        xsens: xsens.parquet rows (t_ns plus channels).
        smooth_s: moving-average window.

    Returns:
        (n,) yaw rate, or None when the recording has neither the angular velocity nor the
        orientation of the pelvis.
    """
    t = xsens["t_ns"].to_numpy(np.int64)
    if len(t) < 3:
        return None
    rate_hz = NS_PER_S / float(np.median(np.diff(t)))
    window = max(1, round(smooth_s * rate_hz)) | 1
    if YAW_RATE_COLUMN in xsens.columns:
        raw = xsens[YAW_RATE_COLUMN].to_numpy(np.float64)
    elif all(c in xsens.columns for c in QUATERNION_COLUMNS):
        yaw = np.unwrap(quaternion_yaw(xsens[list(QUATERNION_COLUMNS)].to_numpy(np.float64)))
        raw = np.gradient(yaw, t.astype(np.float64) / NS_PER_S)
    else:
        return None
    if not np.isfinite(raw).any():
        return None
    raw = np.where(np.isfinite(raw), raw, 0.0)
    return smooth(raw, window)


@dataclass(frozen=True)
class TurnKinematics:
    """Where the pelvis yaw rate crosses half its turning plateau, rising and falling."""

    rise_ns: int  # midpoint of the rise: the turn has started before it
    fall_ns: int  # midpoint of the fall: the turn ends after it
    peak_rad_s: float


def turn_from_yaw_rate(
    t_ns: IntArray,
    yaw_rate: FloatArray,
    window: tuple[int, int],
    sign: float,
    *,
    stride_s: float = 1.1,
    min_rate: float = 0.08,
) -> TurnKinematics | None:
    """Find where a turn's yaw rate rises and falls through half its plateau inside `window`.

    The rate is first averaged over one stride (centred box): that removes the pelvis's
    oscillation with the gait cycle, and, a box being symmetric, keeps the half-height points of
    a ramp where they were: at the middle of the rise and of the fall, whatever the box width.
    A turn that starts at a heel strike has started at the last heel strike before the rise's
    midpoint (as long as the rise is shorter than two steps); it ends at the first heel strike
    after the fall's midpoint.

    Args:
        t_ns: sample times.
        yaw_rate: pelvis yaw rate (rad/s).
        window: (start_ns, end_ns) to search.
        sign: -1 for a right turn, +1 for a left turn.
        stride_s: the gait cycle (same-foot heel strike to heel strike).
        min_rate: a plateau below this (rad/s) is no turn.

    Returns:
        TurnKinematics, or None when no turn stands out.
    """
    if len(t_ns) < 3:
        return None
    rate_hz = NS_PER_S / float(np.median(np.diff(t_ns)))
    box = max(1, round(stride_s * rate_hz))
    lo, hi = np.searchsorted(t_ns, window[0]), np.searchsorted(t_ns, window[1])
    if hi - lo < 10:
        return None
    r = smooth(sign * yaw_rate, box)[lo:hi]
    t = t_ns[lo:hi].astype(np.float64)
    plateau = float(np.percentile(r, 90))
    if plateau < min_rate:
        return None
    half = 0.5 * plateau
    above = np.flatnonzero(r >= half)
    first, last = int(above[0]), int(above[-1])
    if first == 0 or last == len(r) - 1:
        return None  # the window does not hold the whole turn

    def crossing(i: int) -> float:
        # Linear interpolation between samples i-1 and i of where r crosses `half`.
        a, b = r[i - 1], r[i]
        frac = 0.0 if b == a else (half - a) / (b - a)
        return float(t[i - 1] + np.clip(frac, 0.0, 1.0) * (t[i] - t[i - 1]))

    return TurnKinematics(round(crossing(first)), round(crossing(last + 1)), plateau)
