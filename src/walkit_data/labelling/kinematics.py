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


def pelvis_heading(xsens: pd.DataFrame) -> FloatArray | None:
    """The pelvis heading (unwrapped yaw, rad, CCW positive) over the recording.

    Args:
        xsens: xsens.parquet rows.

    Returns:
        (n,) heading from the orientation quaternions, else the integral of the yaw rate; None
        when the recording has neither.
    """
    t = xsens["t_ns"].to_numpy(np.int64)
    if len(t) < 3:
        return None
    if all(c in xsens.columns for c in QUATERNION_COLUMNS):
        q = xsens[list(QUATERNION_COLUMNS)].to_numpy(np.float64)
        if np.isfinite(q).all() and (np.abs(q).sum(axis=1) > 0).all():
            return np.asarray(np.unwrap(quaternion_yaw(q)), np.float64)
    if YAW_RATE_COLUMN in xsens.columns:
        rate = np.nan_to_num(xsens[YAW_RATE_COLUMN].to_numpy(np.float64))
        dt = np.diff(t.astype(np.float64)) / NS_PER_S
        return np.concatenate(([0.0], np.cumsum(0.5 * (rate[1:] + rate[:-1]) * dt)))
    return None


def min_jerk(x: FloatArray) -> FloatArray:
    """The minimum-jerk profile 10x³ - 15x⁴ + 6x⁵ on [0, 1], 0 before and 1 after."""
    x = np.clip(x, 0.0, 1.0)
    return np.asarray(x * x * x * (10.0 + x * (-15.0 + 6.0 * x)), np.float64)


def _box(values: FloatArray, width: int) -> FloatArray:
    """Moving average of `width` samples along the last axis ('valid' part only)."""
    c = np.cumsum(values, axis=-1)
    c = np.concatenate([np.zeros((*values.shape[:-1], 1)), c], axis=-1)
    return np.asarray((c[..., width:] - c[..., :-width]) / width, np.float64)


@dataclass(frozen=True)
class TurnFit:
    """The turn the pelvis heading shows: a minimum-jerk change from `start_ns` to `end_ns`."""

    start_ns: int
    end_ns: int
    angle_rad: float
    rms_rad: float


def fit_turn(
    t_ns: IntArray,
    heading: FloatArray,
    starts_ns: IntArray,
    ends_ns: IntArray,
    sign: float,
    *,
    stride_s: float = 1.1,
    margin_s: float = 1.5,
    min_turn_s: float = 1.0,
    angle_range_rad: tuple[float, float] = (0.6, 2.6),
) -> TurnFit | None:
    """Pick the turn start and end (from candidates) whose minimum-jerk heading fits best.

    A person's heading changes smoothly through a turn; minimum jerk is the classic model of
    such a voluntary movement, and it starts and ends with zero rate, so a threshold on the
    yaw rate finds it late. Fitting the whole profile instead uses all of the turn: a start one
    step early or late distorts the middle of the turn by several degrees. The pelvis's
    swing with each step is averaged out by a one-stride moving average, applied to the data
    and the model alike, so the comparison is fair.

    Args:
        t_ns: sample times of `heading`.
        heading: pelvis heading (rad), unwrapped.
        starts_ns: candidate start times (heel strikes, or a grid where contacts are unusable).
        ends_ns: candidate end times.
        sign: -1 right turn, +1 left turn; fits turning the other way are refused.
        stride_s: the gait cycle (moving-average width).
        margin_s: straight walking kept on each side of the candidates.
        min_turn_s: shortest turn considered.
        angle_range_rad: plausible |turn angle|.

    Returns:
        The best TurnFit, or None when no candidate pair gives a plausible turn.
    """
    if len(starts_ns) == 0 or len(ends_ns) == 0 or len(t_ns) < 10:
        return None
    rate_hz = NS_PER_S / float(np.median(np.diff(t_ns)))
    width = max(1, round(stride_s * rate_hz))
    half = width // 2
    margin = int(margin_s * NS_PER_S)
    lo = int(np.searchsorted(t_ns, int(starts_ns.min()) - margin)) - half
    hi = int(np.searchsorted(t_ns, int(ends_ns.max()) + margin)) + (width - half - 1)
    lo, hi = max(lo, 0), min(hi, len(t_ns))
    if hi - lo <= width + 10:
        return None
    t = (t_ns[lo:hi] - t_ns[lo]).astype(np.float64) / NS_PER_S
    y = _box(heading[lo:hi][None, :], width)[0]
    a_all = (starts_ns.astype(np.float64) - t_ns[lo]) / NS_PER_S
    b_all = (ends_ns.astype(np.float64) - t_ns[lo]) / NS_PER_S
    ai, bi = np.meshgrid(np.arange(len(a_all)), np.arange(len(b_all)), indexing="ij")
    ok = (b_all[bi] - a_all[ai]) >= min_turn_s
    if not ok.any():
        return None
    pa, pb = a_all[ai[ok]], b_all[bi[ok]]
    best: TurnFit | None = None
    best_rss = np.inf
    chunk = max(1, 2_000_000 // len(t))
    for c0 in range(0, len(pa), chunk):
        a, b = pa[c0 : c0 + chunk, None], pb[c0 : c0 + chunk, None]
        m = _box(min_jerk((t[None, :] - a) / (b - a)), width)
        m_mean = m.mean(axis=1, keepdims=True)
        y_mean = y.mean()
        dm = m - m_mean
        var = (dm * dm).sum(axis=1)
        delta = (dm * (y - y_mean)).sum(axis=1) / np.where(var > 0, var, np.inf)
        resid = (y - y_mean) - delta[:, None] * dm
        rss = (resid * resid).sum(axis=1)
        plausible = (sign * delta >= angle_range_rad[0]) & (sign * delta <= angle_range_rad[1])
        rss = np.where(plausible, rss, np.inf)
        j = int(np.argmin(rss))
        if rss[j] < best_rss:
            best_rss = float(rss[j])
            best = TurnFit(
                start_ns=int(t_ns[lo] + round(float(a[j, 0]) * NS_PER_S)),
                end_ns=int(t_ns[lo] + round(float(b[j, 0]) * NS_PER_S)),
                angle_rad=float(delta[j]),
                rms_rad=float(np.sqrt(rss[j] / len(y))),
            )
    return best
