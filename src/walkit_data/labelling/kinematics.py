"""Xsens kinematics for label correction: pelvis yaw rate and where a turn starts and ends.

Pure functions over numpy arrays; the channel names are those of xsens.parquet
(docs/internals.md): the heading is the yaw of `Pelvis_orientation_q0..q3` (q0 the scalar
part, MVN's order), else the integral of `Pelvis_angularVelocity_z`.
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


def values_at(t_ns: IntArray, values: FloatArray, at_ns: IntArray) -> FloatArray:
    """Linear interpolation of a sampled signal at some times (clamped at the ends)."""
    return np.asarray(
        np.interp(at_ns.astype(np.float64), t_ns.astype(np.float64), values), np.float64
    )


HEADING_RATE_SMOOTHING_S = 0.25  # moving average of the yaw rate the report and review page show


def heading_rate(heading: FloatArray, t_s: FloatArray) -> FloatArray:
    """The heading's rate of change (rad/s), smoothed by a 0.25 s moving average.

    Args:
        heading: (n,) unwrapped heading (rad), e.g. `pelvis_heading`.
        t_s: (n,) its sample times in seconds (any origin).

    Returns:
        (n,) the smoothed rate: what the QC report's timeline and the review page plot.
    """
    rate = np.gradient(heading, t_s)
    k = max(1, round(HEADING_RATE_SMOOTHING_S / max(float(np.median(np.diff(t_s))), 1e-3)))
    return np.asarray(np.convolve(rate, np.ones(k) / k, mode="same"), np.float64)


@dataclass(frozen=True)
class StepTurn:
    """The turn as the heading at each heel strike shows it."""

    start_ns: int | None  # heel strike starting the first turning step
    end_ns: int | None  # heel strike ending the last turning step
    angle_rad: float  # heading after minus heading before
    threshold_rad: float  # per-step change that counts as turning
    step_change_rad: FloatArray  # per-step heading change (sign-corrected), one per HS pair
    hs_ns: IntArray | None = None  # the heel strikes the steps run between


FALLBACK_SHARE = 0.15


def step_turn(
    hs_ns: IntArray,
    hs_feet: list[str],
    heading_hs: FloatArray,
    sign: float,
    before_ns: int,
    after_ns: int,
    start_window: tuple[int, int],
    end_window: tuple[int, int],
    *,
    threshold_share: float = 0.35,
    min_threshold_rad: float = 0.03,
    min_angle_rad: float = 0.5,
) -> StepTurn | None:
    """Find the turn's first and last turning steps from the heading at each heel strike.

    A heel strike is a fixed phase of the gait cycle, so the heading sampled there carries the
    pelvis's swing with the gait as a constant offset per foot; that offset is measured on the
    straight walk before the turn and removed. A step (heel strike to the next) is turning when
    its heading change exceeds `threshold_share` of the largest steps' change: the turn starts
    at the heel strike that begins the first turning step and ends at the one that closes the
    last. The windows (from VEL and JOY) only bound where those heel strikes may be.

    Args:
        hs_ns: heel-strike times (both feet), sorted.
        hs_feet: the foot of each ("L"/"R").
        heading_hs: the pelvis heading at each heel strike (rad, unwrapped).
        sign: -1 right turn, +1 left turn.
        before_ns: heel strikes before this are on the straight walk before the turn.
        after_ns: heel strikes after this are on the straight walk after it.
        start_window: where the turn's first heel strike may be.
        end_window: where its last may be.
        threshold_share: share of the typical turning step's change that counts as turning
            (0.35: a heading jump of the suit beside the turn, 2-6 degrees, stays below it; a
            turn's first and last steps, ramping in and out, turn ~3/4 of a full step; at 0.15
            such jumps took the step before the turn in 3 % of clinical turns, fit seed 1028).
        min_threshold_rad: smallest per-step change that counts as turning.
        min_angle_rad: a smaller heading change is no turn.

    Returns:
        StepTurn, or None when there are too few heel strikes or no turn shows.
    """
    if len(hs_ns) < 4:
        return None
    feet = np.array(hs_feet)
    theta = heading_hs.astype(np.float64, copy=True)
    pre = hs_ns < before_ns
    post = hs_ns > after_ns
    if pre.sum() < 2 or post.sum() < 2:
        return None
    # The swing offset of each foot, from the straight walk before the turn.
    base = float(np.median(theta[pre]))
    for foot in ("L", "R"):
        mine = pre & (feet == foot)
        if mine.sum() and (feet == foot).sum():
            theta[feet == foot] -= float(np.median(theta[mine])) - base
    angle = float(np.median(theta[post]) - np.median(theta[pre]))
    if sign * angle < min_angle_rad:
        return None
    change = sign * np.diff(theta)
    top = float(np.median(np.sort(change)[-3:]))
    start_ns: int | None = None
    end_ns: int | None = None
    threshold = max(min_threshold_rad, threshold_share * top)
    # Where the strict share finds no edge in its window (a turn that ramps in or out over
    # more than a step), the looser one of the study's first rule (15 %) gives it.
    for share in (threshold_share, min(threshold_share, FALLBACK_SHARE)):
        limit = max(min_threshold_rad, share * top)
        turning = _main_run(np.flatnonzero(change >= limit), change)
        in_start = turning[
            (hs_ns[turning] >= start_window[0]) & (hs_ns[turning] <= start_window[1])
        ]
        if start_ns is None and len(in_start):
            start_ns = int(hs_ns[in_start[0]])
        closes = turning + 1
        in_end = closes[(hs_ns[closes] >= end_window[0]) & (hs_ns[closes] <= end_window[1])]
        if end_ns is None and len(in_end):
            end_ns = int(hs_ns[in_end[-1]])
    return StepTurn(start_ns, end_ns, angle, threshold, change, np.asarray(hs_ns, np.int64))


def _main_run(turning: IntArray, change: FloatArray) -> IntArray:
    """The turn's own steps: the run of consecutive turning steps that turns the most.

    A step of the heading that is no turn (the suit's magnetic disturbance near the walker's
    motors) makes one step look like turning; apart from the turn it is a run of its own, and
    the turn's run (several steps, most of the angle) outweighs it.
    """
    if len(turning) < 2:
        return turning
    breaks = np.flatnonzero(np.diff(turning) > 1) + 1
    groups = np.split(turning, breaks)
    best = max(groups, key=lambda g: float(change[g].sum()))
    return np.asarray(best, dtype=np.int64)


def rate_turn(
    t_ns: IntArray,
    heading: FloatArray,
    window: tuple[int, int],
    sign: float,
    *,
    stride_s: float = 1.1,
    min_rate: float = 0.08,
) -> tuple[int, int] | None:
    """Where the heading's rate rises and falls through half its turning plateau (no contacts).

    The rate is averaged over one stride (removing the pelvis's swing); a symmetric average
    keeps the half-height points of a ramp in place, at the middle of the rise and of the fall.

    Args:
        t_ns: sample times.
        heading: pelvis heading (rad).
        window: (start_ns, end_ns) holding the whole turn and some straight walking.
        sign: -1 right turn, +1 left turn.
        stride_s: the gait cycle.
        min_rate: a plateau below this (rad/s) is no turn.

    Returns:
        (rise_ns, fall_ns), or None when no turn stands out.
    """
    if len(t_ns) < 10:
        return None
    ts = t_ns.astype(np.float64) / NS_PER_S
    rate_hz = 1.0 / float(np.median(np.diff(ts)))
    rate = smooth(sign * np.gradient(heading, ts), max(1, round(stride_s * rate_hz)))
    lo, hi = np.searchsorted(t_ns, window[0]), np.searchsorted(t_ns, window[1])
    if hi - lo < 10:
        return None
    r, t = rate[lo:hi], ts[lo:hi]
    plateau = float(np.percentile(r, 90))
    if plateau < min_rate:
        return None
    above = np.flatnonzero(r >= 0.5 * plateau)
    first, last = int(above[0]), int(above[-1])
    if first == 0 or last == len(r) - 1:
        return None

    def crossing(i: int) -> float:
        a, b = r[i - 1], r[i]
        frac = 0.0 if b == a else (0.5 * plateau - a) / (b - a)
        return float(t[i - 1] + np.clip(frac, 0.0, 1.0) * (t[i] - t[i - 1]))

    return round(crossing(first) * NS_PER_S), round(crossing(last + 1) * NS_PER_S)
