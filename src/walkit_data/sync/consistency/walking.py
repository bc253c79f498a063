"""The `walking` check: the suit walks while the walker drives and stands while it stands."""

from __future__ import annotations

import numpy as np

from walkit_data.sync.consistency.model import (
    LIMITS,
    BoolArray,
    FloatArray,
    Limits,
    Status,
    TrialStreams,
    Verdict,
    _not_applicable,
)


def check_walking(s: TrialStreams, limits: Limits = LIMITS) -> Verdict:
    """The suit walks while the walker drives, and stands while it stands."""
    name = "walking"
    if s.pelvis_speed is None or s.odom_s.size < 10:
        return _not_applicable(name, "no pelvis velocity or no odometry")
    inside = (s.xsens_s >= s.odom_s[0]) & (s.xsens_s <= s.odom_s[-1])
    xs = s.xsens_s[inside]
    if xs.size < 2:
        return _not_applicable(name, f"{s.xsens_name} and the odometry do not overlap")
    period = float(np.median(np.diff(xs)))
    suit = _moving_mean(s.pelvis_speed[inside], max(1, round(limits.smoothing_s / period)))
    speed = np.abs(np.interp(xs, s.odom_s, s.odom_v))
    turning = np.abs(np.interp(xs, s.odom_s, s.odom_w))
    moving = speed >= limits.walker_moving_mps
    still = (speed < limits.walker_still_mps) & (turning < limits.walker_still_rad_s)
    if not moving.any():
        return _not_applicable(name, f"the walker does not drive in {s.walker_name}")
    # The person starts and stops after the walker: each run's first seconds are not judged.
    standing = moving & (_since_run_start(moving, xs) >= limits.response_s)
    standing &= np.isfinite(suit) & (suit < limits.suit_standing_mps)
    walking = still & (_since_run_start(still, xs) >= limits.response_s)
    walking &= np.isfinite(suit) & (suit >= limits.suit_walking_mps)
    stand_s, stand_at = _longest_run(standing, xs, period)
    walk_s, walk_at = _longest_run(walking, xs, period)
    evidence = {
        "walker_moving_s": float(moving.sum() * period),
        "suit_walking_s": float(np.sum(np.isfinite(suit) & (suit >= limits.suit_walking_mps))
                                * period),
        "standing_while_walker_moves_s": stand_s,
        "walking_while_walker_stands_s": walk_s,
        "time_base": s.time_base,
    }  # fmt: skip
    messages = []
    if stand_s > limits.standing_while_moving_s:
        at = float(xs[stand_at])
        messages.append(
            f"{s.xsens_name} stands still for {stand_s:.1f} s (from {at:.1f} s after the "
            f"{s.time_base}) while the "
            f"walker drives at {float(np.median(speed[standing])):.2f} m/s in the odometry in "
            f"{s.walker_name} (a person holding its handles walks with it: at most "
            f"{limits.standing_while_moving_s:g} s)"
        )
    if walk_s > limits.walking_while_standing_s:
        at = float(xs[walk_at])
        messages.append(
            f"{s.xsens_name} walks at {float(np.median(suit[walking])):.2f} m/s for "
            f"{walk_s:.1f} s (from {at:.1f} s after the {s.time_base}) while the walker stands "
            "in the odometry in "
            f"{s.walker_name} (at most {limits.walking_while_standing_s:g} s)"
        )
    if messages:
        return Verdict(name, Status.CONTRADICTION, evidence, "; ".join(messages))
    return Verdict(name, Status.PASS, evidence)


def _moving_mean(values: FloatArray, width: int) -> FloatArray:
    """Centred moving mean over `width` samples, NaN-aware (NaN where no finite sample)."""
    finite = np.isfinite(values)
    kernel = np.ones(width)
    total = np.convolve(np.where(finite, values, 0.0), kernel, mode="same")
    count = np.convolve(finite.astype(np.float64), kernel, mode="same")
    with np.errstate(invalid="ignore", divide="ignore"):
        return np.asarray(np.where(count > 0, total / count, np.nan), dtype=np.float64)


def _since_run_start(mask: BoolArray, times: FloatArray) -> FloatArray:
    """For each sample of a run of True, the time since the run began (0 outside runs)."""
    starts = np.flatnonzero(mask & ~np.concatenate([[False], mask[:-1]]))
    if starts.size == 0:
        return np.zeros(mask.size)
    run = np.searchsorted(starts, np.arange(mask.size), side="right") - 1
    since = np.where(run >= 0, times - times[starts[np.clip(run, 0, None)]], 0.0)
    return np.asarray(np.where(mask, since, 0.0), dtype=np.float64)


def _longest_run(mask: BoolArray, times: FloatArray, period: float) -> tuple[float, int]:
    """The longest run of True (seconds) and its first sample."""
    edges = np.flatnonzero(np.diff(np.concatenate([[0], mask.astype(np.int8), [0]])))
    if edges.size == 0:
        return 0.0, 0
    starts, ends = edges[::2], edges[1::2]
    lengths = times[ends - 1] - times[starts] + period
    k = int(np.argmax(lengths))
    return float(lengths[k]), int(starts[k])
