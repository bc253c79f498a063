"""A 95 % interval and a confidence for every final transition (transitions.parquet).

Each final transition's time comes from one origin, and each origin has its own error model:

- `xsens` / `xsens-rule`: a contact change at the suit's rate. The change happened between two
  samples and the suit's detection moves it by up to one sample, so the error is within about
  ±1.5 samples; the 95 % half-width is `XSENS_HALF_SAMPLES` samples (23.8 ms at 60 Hz; measured: the
  95th percentile of |error| is 22.7 ms on the default profile, 24.3 ms on the clinical).
- `kinematics` with an event time (zero-velocity detection on the feet inside a contact
  dropout): `MOTION_HALF_S`; from the heading rate alone (no event): `RATE_HALF_S`.
- `fusion`, `joy`, `vel`: the JOY delay's spread (this trial's own, from its transitions with an
  Xsens time, where it has three; else the parameter) and the VEL lag's, combined as the
  fusion combines them; 1.96 standard deviations.
- `manual`: a reviewer places the transition on a camera frame: ±1 frame.
- `none`: the search window.

The independent sources then say whether they agree: the operator's press (unless early or
missing) must come a plausible reaction delay after the transition, and the person's change a
plausible lag after the walker's (its odometry, else VEL). Where one of them contradicts the
estimate by more than it can err, the transition may be off by a whole step: the interval
is widened to reach the source's own estimate, and the confidence falls.

`confidence` is the probability, under the interval's error model (normal, sd = half-width /
1.96), that the transition lies within one camera frame of `t_ns`, times the sources'
agreement (1 when they agree, falling as they contradict it).

Pure functions; `labels.label_synced` calls `interval_columns` where it finalises the table.
"""

from __future__ import annotations

import math
from collections.abc import Sequence
from dataclasses import dataclass
from typing import TYPE_CHECKING, Any

import numpy as np
import pandas as pd

from walkit_data import palette
from walkit_data.contracts import NS_PER_S

if TYPE_CHECKING:
    from walkit_data.labelling.labels import LabelParameters, TransitionEstimate
    from walkit_data.labelling.trial import SyncedTrial

INTERVAL_COLUMNS: tuple[str, ...] = ("t_lo_ns", "t_hi_ns", "confidence")
CAMERA_FRAME_S = 1.0 / 30.0
XSENS_HALF_SAMPLES = 1.43
MOTION_HALF_S = 0.045
RATE_HALF_S = 0.35
MANUAL_HALF_S = CAMERA_FRAME_S
Z95 = 1.96


@dataclass(frozen=True)
class IntervalEvidence:
    """What a trial says about its transitions' errors, beside the estimates.

    Attributes:
        xsens_period_s: the suit's sample period (None without Xsens).
        joy_delay_s: typical operator delay (this trial's median where it has one).
        joy_delay_sd_s: its spread.
        vel_lag_s: typical lag of the person after each transition's anchor (VEL, or the
            walker's odometry where it lagged).
        vel_lag_sd_s: its spread.
        anchors_ns: per transition the anchor (None where unknown).
        joy_ns: per transition the usable press (None where early or missing).
        max_joy_delay_s: a later press than this contradicts the estimate.
        max_lag_s: a later change than this after the anchor contradicts it.
    """

    xsens_period_s: float | None
    joy_delay_s: float
    joy_delay_sd_s: float
    vel_lag_s: Sequence[float]
    vel_lag_sd_s: float
    anchors_ns: Sequence[int | None]
    joy_ns: Sequence[int | None]
    max_joy_delay_s: float = 1.6
    max_lag_s: float = 2.0


@dataclass(frozen=True)
class TransitionInterval:
    """One final transition's interval (walker clock ns) and confidence."""

    t_lo_ns: int
    t_hi_ns: int
    confidence: float


def joy_delay_spread(delays_s: Sequence[float], default_s: float) -> float:
    """The trial's JOY-delay spread: a robust sd of its own delays (three or more), else the
    parameter; never below it, as three delays cannot show a narrow spread for sure."""
    if len(delays_s) < 3:
        return default_s
    a = np.asarray(delays_s, dtype=np.float64)
    mad = float(np.median(np.abs(a - np.median(a)))) * 1.4826
    return max(default_s, mad)


def base_half_width_s(
    origin: str, has_event: bool, window_ns: tuple[int, int], k: int, ev: IntervalEvidence
) -> float:
    """The 95 % half-width of an origin's error (see the module docstring)."""
    if origin in ("xsens", "xsens-rule"):
        period = ev.xsens_period_s if ev.xsens_period_s is not None else 1.0 / 60.0
        return XSENS_HALF_SAMPLES * period
    if origin == "kinematics":
        return MOTION_HALF_S if has_event else RATE_HALF_S
    if origin == "manual":
        return MANUAL_HALF_S
    if origin in ("fusion", "joy", "vel"):
        joy_var = ev.joy_delay_sd_s**2
        vel_var = ev.vel_lag_sd_s**2
        var = {"joy": joy_var, "vel": vel_var}.get(origin, 1.0 / (1.0 / joy_var + 1.0 / vel_var))
        return Z95 * math.sqrt(var)
    return max(CAMERA_FRAME_S, (window_ns[1] - window_ns[0]) / 2 / NS_PER_S)


def _agreement(t_ns: int, k: int, half_s: float, ev: IntervalEvidence) -> tuple[float, list[int]]:
    """How far the sources agree with `t_ns` (0-1), and the times of those that contradict."""
    agreement = 1.0
    contradicting: list[int] = []
    joy = ev.joy_ns[k] if k < len(ev.joy_ns) else None
    if joy is not None:
        delay = (joy - t_ns) / NS_PER_S
        # before the transition (a press reacts to it) or far too late: off by a step?
        excess = max(-delay - half_s, delay - ev.max_joy_delay_s, 0.0)
        if excess > 0:
            agreement *= math.exp(-0.5 * (excess / ev.joy_delay_sd_s) ** 2)
            contradicting.append(round(joy - ev.joy_delay_s * NS_PER_S))
    anchor = ev.anchors_ns[k] if k < len(ev.anchors_ns) else None
    if anchor is not None:
        lag = (t_ns - anchor) / NS_PER_S
        excess = max(-lag - 0.5, lag - ev.max_lag_s, 0.0)
        if excess > 0:
            agreement *= math.exp(-0.5 * (excess / ev.vel_lag_sd_s) ** 2)
            contradicting.append(round(anchor + ev.vel_lag_s[k] * NS_PER_S))
    return agreement, contradicting


def transition_interval(
    t_ns: int,
    origin: str,
    k: int,
    *,
    has_event: bool,
    window_ns: tuple[int, int],
    evidence: IntervalEvidence,
) -> TransitionInterval:
    """The 95 % interval and confidence of one final transition.

    Args:
        t_ns: the final time.
        origin: where it came from (transitions.parquet `origin`).
        k: the transition's index (0 walk, 1 turn, 2 turn end, 3 stop).
        has_event: a kinematics time that is a foot-motion event (not the heading rate).
        window_ns: the transition's search window.
        evidence: the trial's evidence.

    Returns:
        t_lo_ns <= t_ns <= t_hi_ns and 0 <= confidence <= 1.
    """
    half = base_half_width_s(origin, has_event, window_ns, k, evidence)
    agreement = 1.0
    lo = t_ns - round(half * NS_PER_S)
    hi = t_ns + round(half * NS_PER_S)
    if origin != "manual":  # a reviewer saw the motion; the recorders do not overrule it
        agreement, contradicting = _agreement(t_ns, k, half, evidence)
        for other in contradicting:
            lo, hi = min(lo, other), max(hi, other)
    sd = half / Z95
    within_frame = math.erf(CAMERA_FRAME_S / (sd * math.sqrt(2.0))) if sd > 0 else 1.0
    confidence = float(np.clip(within_frame * agreement, 0.0, 1.0))
    return TransitionInterval(int(lo), int(hi), round(confidence, 4))


def interval_columns(
    transitions: pd.DataFrame, intervals: Sequence[TransitionInterval]
) -> pd.DataFrame:
    """transitions.parquet with `t_lo_ns`, `t_hi_ns`, `confidence` for the final stream.

    Args:
        transitions: the table (stream, index, ..., t_ns, origin).
        intervals: one per final transition, in index order.

    Returns:
        A copy with the three columns; rows of the other streams hold nulls there.
    """
    out = transitions.copy()
    final = (out["stream"] == "final").to_numpy()
    lo: list[int | None] = [None] * len(out)
    hi: list[int | None] = [None] * len(out)
    confidence = np.full(len(out), np.nan)
    for row, interval in zip(np.flatnonzero(final).tolist(), intervals, strict=True):
        lo[row] = interval.t_lo_ns
        hi[row] = interval.t_hi_ns
        confidence[row] = interval.confidence
    out["t_lo_ns"] = pd.array(lo, dtype="Int64")
    out["t_hi_ns"] = pd.array(hi, dtype="Int64")
    out["confidence"] = confidence
    return out


def wide_intervals(transitions: pd.DataFrame, max_width_s: float) -> list[tuple[int, float, str]]:
    """Final transitions whose interval is wider than `max_width_s`: (index, width s, origin).

    For the QC check `transition_intervals` (labelling/checks.py).
    """
    if "t_lo_ns" not in transitions.columns:
        return []
    final = transitions[transitions["stream"] == "final"]
    out = []
    for _, row in final.iterrows():
        width = (int(row["t_hi_ns"]) - int(row["t_lo_ns"])) / NS_PER_S
        if width > max_width_s:
            out.append((int(row["index"]), width, str(row["origin"])))
    return out


def final_intervals(
    estimates: Sequence[TransitionEstimate], trial: SyncedTrial, params: LabelParameters
) -> list[TransitionInterval]:
    """The interval of every final transition of a labelled trial.

    Args:
        estimates: the trial's transition estimates (labels.label_synced).
        trial: the synced trial (the walker's odometry, the suit's rate).
        params: the labelling parameters (JOY delay and VEL lag models).

    Returns:
        One interval per estimate, in order.
    """
    from walkit_data.labelling import walker_motion

    period = None
    if trial.xsens is not None and len(trial.xsens) > 1:
        period = float(np.median(np.diff(trial.xsens["t_ns"].to_numpy(np.int64)))) / NS_PER_S
    usable = [None if "joy-early" in e.flags else e.joy_ns for e in estimates]
    delays = [
        (j - e.xsens_ns) / NS_PER_S
        for j, e in zip(usable, estimates, strict=True)
        if j is not None and e.xsens_ns is not None
    ]
    evidence = IntervalEvidence(
        xsens_period_s=period,
        joy_delay_s=float(np.median(delays)) if delays else params.joy_delay_s,
        joy_delay_sd_s=joy_delay_spread(delays, params.joy_delay_sd_s),
        vel_lag_s=params.vel_lag_s,
        vel_lag_sd_s=params.vel_lag_sd_s,
        anchors_ns=walker_motion.anchors(trial.frames, [e.vel_ns for e in estimates]),
        joy_ns=usable,
    )
    return [
        transition_interval(
            e.final_ns,
            e.origin,
            e.index,
            has_event=e.xsens_ns is not None,
            window_ns=e.window,
            evidence=evidence,
        )
        for e in estimates
    ]


def manual_intervals(
    transitions: pd.DataFrame, estimates: Sequence[TransitionEstimate]
) -> pd.DataFrame:
    """After a review: the moved (manual) final transitions get the reviewer's ±1 frame."""
    if "t_lo_ns" not in transitions.columns:
        return transitions
    out = transitions.copy()
    rows = np.flatnonzero((out["stream"] == "final").to_numpy()).tolist()
    half = round(MANUAL_HALF_S * NS_PER_S)
    sd = MANUAL_HALF_S / Z95
    confidence = round(math.erf(CAMERA_FRAME_S / (sd * math.sqrt(2.0))), 4)
    lo = out["t_lo_ns"].astype("Int64").tolist()
    hi = out["t_hi_ns"].astype("Int64").tolist()
    conf = out["confidence"].to_numpy(np.float64).copy()
    for row, e in zip(rows, estimates, strict=True):
        if e.origin == "manual":
            lo[row], hi[row], conf[row] = e.final_ns - half, e.final_ns + half, confidence
    out["t_lo_ns"] = pd.array(lo, dtype="Int64")
    out["t_hi_ns"] = pd.array(hi, dtype="Int64")
    out["confidence"] = conf
    return out


def final_bounds(transitions: pd.DataFrame) -> list[tuple[int, int, float] | None]:
    """Per final transition (index order): (t_lo_ns, t_hi_ns, confidence), None without."""
    if "t_lo_ns" not in transitions.columns:
        return []
    final = transitions[transitions["stream"] == "final"].sort_values("index")
    return [
        (int(row["t_lo_ns"]), int(row["t_hi_ns"]), float(row["confidence"]))
        if pd.notna(row["t_lo_ns"])
        else None
        for _, row in final.iterrows()
    ]


def add_to_records(records: list[dict[str, Any]], transitions: pd.DataFrame) -> None:
    """qc.json: each transition record gets `t_lo_ms`, `t_hi_ms` (relative to the final time)
    and `confidence`."""
    bounds = final_bounds(transitions)
    for record, bound in zip(records, bounds, strict=False):
        final_ns = record.get("final_ns")
        if bound is None or not isinstance(final_ns, int):
            continue
        record["t_lo_ms"] = round((bound[0] - final_ns) / 1e6, 1)
        record["t_hi_ms"] = round((bound[1] - final_ns) / 1e6, 1)
        record["confidence"] = bound[2]


def shade_intervals(axes: Sequence[object], transitions: pd.DataFrame, t0_ns: int) -> None:
    """The report timeline: a shaded band over every final transition's 95 % interval."""
    for bound in final_bounds(transitions):
        if bound is None:
            continue
        lo, hi = (bound[0] - t0_ns) / NS_PER_S, (bound[1] - t0_ns) / NS_PER_S
        for ax in axes:
            ax.axvspan(lo, hi, color=palette.BAND.hex, alpha=0.25, lw=0)  # type: ignore[attr-defined]
