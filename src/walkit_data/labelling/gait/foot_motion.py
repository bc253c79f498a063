"""Gait events from the feet's motion (zero-velocity detection, where the contacts drop out), and
the toe offs of a foot MVN keeps in contact while it slides."""

from __future__ import annotations

from dataclasses import dataclass

import numpy as np
import pandas as pd

from walkit_data.contracts import NS_PER_S
from walkit_data.labelling.gait.contacts import (
    FloatArray,
    IntArray,
    _rate_hz,
    merge_short_runs,
    runs,
)

FOOT_SEGMENTS: tuple[tuple[str, str], ...] = (("L", "LeftFoot"), ("R", "RightFoot"))


@dataclass(frozen=True)
class FootMotionParameters:
    """Event detection from foot kinematics (where the contacts drop out).

    Attributes:
        still_speed: horizontal foot speed (m/s) below which the foot is planted.
        lift_m: rise of the foot above its planted height that marks the heel coming off.
        min_still_s: shortest planted phase.
    """

    still_speed: float = 0.04
    lift_m: float = 0.004
    min_still_s: float = 0.08


def _swing_edge(ts: FloatArray, speed: FloatArray, index: int, direction: int, low: float) -> float:
    """The time a swing starts (direction +1) or ends (-1), extrapolated to zero speed (s).

    A foot's swing is close to a minimum-jerk movement, whose speed grows as the square of the
    time from its start (or to its end): the crossings of `low` and `4 low` lie one and two units
    of sqrt(speed) from it, so it lies as far beyond the first crossing as the second lies
    inside. Crossings are interpolated between samples; a slow swing (a short closing step)
    needs this most.
    """
    n = len(speed)

    def crossing(level: float) -> float | None:
        i = index
        # walk into the swing from the planted phase until the speed reaches `level`
        while 0 <= i < n and speed[i] < level:
            i += direction
            if abs(i - index) > 40:
                return None
        if not 0 <= i < n:
            return None
        j = i - direction  # the last sample below `level`
        if not 0 <= j < n:
            return float(ts[i])
        a, b = speed[j], speed[i]
        frac = 0.0 if b == a else (level - a) / (b - a)
        return float(ts[j] + frac * (ts[i] - ts[j]))

    t_low, t_high = crossing(low), crossing(4 * low)
    if t_low is None:
        return float(ts[index])
    if t_high is None:
        return t_low
    return t_low - (t_high - t_low)


def foot_channels(columns: list[str]) -> bool:
    """Whether xsens.parquet holds the foot positions that motion-based detection needs."""
    return all(f"{seg}_position_{c}" in columns for _, seg in FOOT_SEGMENTS for c in "xyz")


def motion_events(
    t_ns: IntArray,
    positions: dict[str, FloatArray],
    spans: list[tuple[int, int]],
    params: FootMotionParameters | None = None,
) -> pd.DataFrame:
    """Heel strikes, toe offs and heel-offs from foot motion, inside the given sample spans.

    Zero-velocity detection, as inertial gait analysis does it: a foot is planted while its
    horizontal speed stays near zero; it toes off when it starts moving and strikes when it
    stops; its heel comes off when the planted foot starts rising (rolling over the toe).

    Args:
        t_ns: sample times.
        positions: per foot ("L", "R") the (n, 3) foot segment position (m).
        spans: (start_sample, end_sample) ranges to detect in (the contact dropouts).
        params: thresholds.

    Returns:
        DataFrame foot, event ("HS" | "TO" | "HO"), t_ns, sample, sorted by time.
    """
    p = params or FootMotionParameters()
    rate = _rate_hz(t_ns)
    ts = t_ns.astype(np.float64) / NS_PER_S
    rows: list[tuple[str, str, float]] = []
    min_still = max(1, round(p.min_still_s * rate))
    for foot, xyz in positions.items():
        if len(xyz) < 3:
            continue
        vx = np.gradient(xyz[:, 0], ts)
        vy = np.gradient(xyz[:, 1], ts)
        still = (np.hypot(vx, vy) < p.still_speed).astype(np.int8)
        still = merge_short_runs(still, min_still)
        starts, ends, values = runs(still)
        speed = np.hypot(vx, vy)
        low = p.still_speed / 4
        for s, e, v in zip(starts, ends, values, strict=True):
            if not v:
                continue
            # A planted phase: HS where the swing before it ended, TO where the next began.
            if s > 0:
                rows.append((foot, "HS", _swing_edge(ts, speed, int(s), -1, low)))
            if e < len(still):
                rows.append((foot, "TO", _swing_edge(ts, speed, int(e) - 1, +1, low)))
                z = xyz[s:e, 2]
                flat = float(np.median(z[: max(1, (e - s) // 2)]))
                up = np.flatnonzero(z > flat + p.lift_m)
                # the heel-off is where the rise, in the stance's later part, began
                up = up[up >= (e - s) // 3]
                if len(up):
                    first = int(up[0])
                    below = np.flatnonzero(z[:first] <= flat + p.lift_m / 4)
                    ho = int(s + (below[-1] + 1 if len(below) else first))
                    rows.append((foot, "HO", float(ts[ho])))
    keep = np.zeros(len(t_ns), dtype=bool)
    for a, b in spans:
        keep[max(0, a) : min(len(t_ns), b)] = True
    times = np.array([r[2] for r in rows], dtype=np.float64)
    sample = np.clip(np.searchsorted(ts, times), 0, max(0, len(ts) - 1)).astype(np.int64)
    inside = keep[sample] if len(rows) else np.zeros(0, dtype=bool)
    sel = [r for r, k in zip(rows, inside, strict=True) if k]
    frame = pd.DataFrame(
        {
            "foot": pd.Series([r[0] for r in sel], dtype="string"),
            "event": pd.Series([r[1] for r in sel], dtype="string"),
            "t_ns": np.round(times[inside] * NS_PER_S).astype(np.int64),
            "sample": sample[inside],
        }
    )
    return frame.sort_values(["t_ns", "foot", "event"], kind="stable").reset_index(drop=True)


@dataclass(frozen=True)
class SlideParameters:
    """Toe offs of a foot that MVN keeps "in contact" while it slides (shuffling gait).

    Attributes:
        moving_speed: horizontal foot speed (m/s) at the contact's toe off above which the foot
            was already in its swing (a toe off on time sees it at most ~0.05 m/s).
        still_speed: the speed below which the foot is planted (the swing's start is searched
            back to it).
        max_back_s: how far before the contact's toe off the swing may have started.
    """

    moving_speed: float = 0.08
    still_speed: float = 0.04
    max_back_s: float = 0.3


def correct_sliding_toe_offs(
    t_ns: IntArray,
    events: pd.DataFrame,
    positions: dict[str, FloatArray],
    params: SlideParameters | None = None,
) -> pd.DataFrame:
    """Move each toe off whose foot was already swinging back to where its swing began.

    Args:
        t_ns: sample times.
        events: from `detect_events` (foot, event, t_ns, sample).
        positions: per foot ("L", "R") the (n, 3) foot segment position (m).
        params: thresholds.

    Returns:
        The events, corrected toe offs re-timed (`sample` is the first sample after the new
        time) and the table sorted by time again.
    """
    p = params or SlideParameters()
    if len(events) == 0 or len(t_ns) < 3:
        return events
    ts = t_ns.astype(np.float64) / NS_PER_S
    back = max(1, round(p.max_back_s * _rate_hz(t_ns)))
    out = events.copy()
    times = out["t_ns"].to_numpy(np.int64).copy()
    samples = out["sample"].to_numpy(np.int64).copy()
    for foot, xyz in positions.items():
        speed = np.hypot(np.gradient(xyz[:, 0], ts), np.gradient(xyz[:, 1], ts))
        mine = np.flatnonzero(((out["foot"] == foot) & (out["event"] == "TO")).to_numpy())
        for row in mine:
            sample = int(samples[row])
            if speed[sample] < p.moving_speed:
                continue
            still = np.flatnonzero(speed[max(0, sample - back) : sample] < p.still_speed)
            if still.size == 0:
                continue
            planted = max(0, sample - back) + int(still[-1])
            start = _swing_edge(ts, speed, planted, +1, p.still_speed / 4)
            times[row] = round(start * NS_PER_S)
            samples[row] = int(np.searchsorted(ts, start))
    out["t_ns"] = times
    out["sample"] = samples
    return out.sort_values(["t_ns", "foot", "event"], kind="stable").reset_index(drop=True)


def foot_positions(xsens: pd.DataFrame) -> dict[str, FloatArray]:
    """Per foot ("L", "R") the (n, 3) foot segment positions; empty without those channels."""
    if not foot_channels(list(xsens.columns)):
        return {}
    return {
        foot: xsens[[f"{seg}_position_{c}" for c in "xyz"]].to_numpy(np.float64)
        for foot, seg in FOOT_SEGMENTS
    }
