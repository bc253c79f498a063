"""A 95 % interval and a confidence for every final transition (transitions.parquet), from the
trial's own evidence.

A transition placed on a gait event (origins `xsens`, `xsens-rule`, and `kinematics` from
foot-motion events inside a contact dropout) can be wrong in two ways:

- the event's own timing: its half-width depends on how the event was found
  (`EventEvidence.source`, `EVENT_HALF_SAMPLES`): a contact change that agrees with the foot's
  motion, a toe-only step's toe contact, the foot's motion alone (no contact change fits it), a
  foot-motion event inside a dropout;
- a slip: the neighbouring heel strike taken, or a freeze that is a hesitation. Its chance
  (`slip_probability`, logistic) grows where the operator's press and the walker's motion agree
  that the estimate is a step off (`agree`: both late, or both early, by the weaker one's
  z-score against this trial's JOY delay and the usual lag behind the walker), where the
  contacts did not settle around the event (raw changes beyond a clean step's), where contact
  and motion disagree (residual) and where the event is not a contact change confirmed by the
  motion; for a freeze's transitions, where its standstill is close to the rule's minimum.
  From `EXTEND_AT` on, the interval reaches one step (the trial's own) further, on the side the
  press and the walker point to (both sides when they do not say).

`confidence` = (1 - slip) x P(the event's own error stays within one camera frame), the latter
from a normal error of sd = half-width / 1.96: the probability that the transition lies within
one camera frame of `t_ns`.

Fallback origins keep their error models (`base_half_width_s`): `kinematics` from the heading
rate `RATE_HALF_S`; `fusion`, `joy`, `vel` the JOY delay's spread (this trial's own, from its
transitions with an Xsens time, where it has three; else the parameter) and the VEL lag's,
combined as the fusion combines them, 1.96 sd; `none` the search window. Where the press or the
walker contradicts such an estimate by more than it can err, the interval is widened to reach
that source's own estimate and the confidence falls (`_agreement`). `manual`: ±1 camera frame.

The constants marked "fitted" were fitted with bench/calibration_fit.py on seed 1028 (4
clinical and 2 default subjects, 24 trials each), never on the benchmark's seed (2028):
bench/calibration.py measures them there (docs/calibration.md).

Pure functions; `labels.label_synced` calls `final_intervals` and `interval_columns` where it
finalises the table.
"""

from __future__ import annotations

import math
from collections.abc import Sequence
from dataclasses import dataclass, field, replace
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
CHANGE_SPAN_S = 0.2  # contact changes are counted this close to the event
CLEAN_CHANGES = 2  # a clean heel strike or heel-off changes two channels there

# -- fitted (bench/calibration_fit.py) on seed 1028: 4 clinical, 2 default subjects x 24 trials
# (bench/calibration.py --seed 1028 --subjects 4|2 --dump); never on the benchmark's seed. -----
# 95 % half-width of an event's own timing error, per event source (EventEvidence.source), in
# suit samples: the 95th percentile of |error| of the transitions on such events within three
# frames; the contact-vs-motion residual adds RESIDUAL_GAIN times itself.
EVENT_HALF_SAMPLES: dict[str, float] = {
    "contacts": 1.45,
    "toe": 1.52,
    "motion": 1.41,
    "dropout": 1.39,
}
RESIDUAL_GAIN = 0.0  # measured: the residual does not add to the error of the chosen event
# The chance that a transition on a well-timed event is nonetheless more than a frame off (the
# neighbouring step taken, a freeze that is none): logistic in the evidence, the intercept per
# kind of transition ("turn": the turn's start and end, chosen by the heading; "walk": the walk's
# start and stop and a freeze's transitions, chosen by the contacts).
SLIP_INTERCEPT: dict[str, float] = {"turn": -7.48, "walk": -7.27}
SLIP_WEIGHTS: dict[str, float] = {
    # the turn's first (last) step turned little (a heading jump?), the step outside it came
    # close to turning: fitted 0 since step_turn's threshold is 35 % of the typical step (the
    # slips they showed at 15 % are gone); kept as diagnostics in the benchmark's features
    "weak_edge": 0.0,
    "near_out": 0.0,
    "changes": 0.73,  # contact changes beyond a clean step's
    "residual_frames": 0.84,  # contact vs motion residual, in camera frames
    "not_contacts": 0.95,  # the event is not a contact change that agrees with the motion
}
LOG_LR_CAP = 30.0
EXTEND_BOTH_LOG_LR = 2.0  # the two neighbours this close in likelihood: widen towards both
FREEZE_MARGIN_SD_S = 0.03  # the standstill's own timing error (its two ends, ±1.5 samples each)
EXTEND_AT = 0.05  # slip probability from which the interval reaches the neighbouring step
FALLBACK_SCALE: dict[str, float] = {"fusion": 1.0, "joy": 1.0, "vel": 1.0, "kinematics": 1.0}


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
    """One final transition's interval (walker clock ns) and confidence; `features` is the
    evidence it was computed from (for the calibration benchmark; not written)."""

    t_lo_ns: int
    t_hi_ns: int
    confidence: float
    features: dict[str, float] = field(default_factory=dict, compare=False)


@dataclass(frozen=True)
class EventEvidence:
    """What the suit says around the gait event a transition was placed on.

    Attributes:
        source: how the event was found: "contacts" (a contact change next to the foot's own
            motion event), "toe" (a toe-only step's toe contact), "motion" (no contact change
            fits the foot's motion: the motion event, moved by the trial's offset), "dropout"
            (a foot-motion event inside a contact dropout).
        residual_s: |contact time - motion time - the trial's offset| (0 without motion).
        changes: raw contact changes of the four channels within `CHANGE_SPAN_S` of the event,
            beyond the two a clean step makes there (a contact that cannot settle).
        step_s: the trial's typical step (half its median stride): how far a wrong heel strike
            is from the right one.
        freeze_margin_s: for a freeze's transitions, its standstill minus the rule's minimum
            (a freeze near the threshold may be a hesitation); None otherwise.
        earlier_s: how far before the event the previous event of its kind (heel strike or
            heel-off, either foot) lies: the alternative the rule would pick one step early.
        later_s: how far after it the next one lies.
        weak_edge: for the turn's start (end), how far its first (last) turning step's heading
            change falls short of half the turn's typical step (0 at or above it, 1 at zero): a
            heading jump of the suit may have made it look like turning.
        near_out: how far the step just outside the turn comes to the turning threshold (its
            change over the threshold, minus 0.5; 0 below half): it may have been turning.
    """

    source: str = "contacts"
    residual_s: float = 0.0
    changes: int = 0
    step_s: float = 0.55
    freeze_margin_s: float | None = None
    weak_edge: float = 0.0
    near_out: float = 0.0
    earlier_s: float | None = None
    later_s: float | None = None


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


def slip_probability(k: int, features: dict[str, float]) -> float:
    """The chance that a transition on a well-timed event is more than a frame off anyway: the
    prior log-odds of a slip (fitted), the fitted weights of the contacts' evidence, and the log
    likelihood ratio of the neighbouring steps against this one under the JOY-delay and
    walker-lag models (weight 1: Bayes' rule, nothing fitted)."""
    z = SLIP_INTERCEPT["turn" if k in (1, 2) else "walk"]
    z += sum(weight * features.get(name, 0.0) for name, weight in SLIP_WEIGHTS.items())
    z += features.get("log_lr", 0.0)
    z = float(np.clip(z, -50.0, 50.0))
    return 1.0 / (1.0 + math.exp(-z))


def _neighbour_log_lr(
    event: EventEvidence, joy_z: float | None, anchor_z: float | None, ev: IntervalEvidence
) -> dict[str, float]:
    """Per neighbouring step ("earlier", "later"), the log likelihood ratio of it against the
    chosen one, under the JOY-delay and the walker-lag models."""
    out: dict[str, float] = {}
    for name, alt_s in (("earlier", event.earlier_s), ("later", event.later_s)):
        if alt_s is None or (joy_z is None and anchor_z is None):
            continue
        shift = alt_s if name == "later" else -alt_s
        log_lr = 0.0
        if joy_z is not None:
            log_lr += 0.5 * (joy_z**2 - (joy_z - shift / ev.joy_delay_sd_s) ** 2)
        if anchor_z is not None:
            log_lr += 0.5 * (anchor_z**2 - (anchor_z + shift / ev.vel_lag_sd_s) ** 2)
        out[name] = float(np.clip(log_lr, -LOG_LR_CAP, LOG_LR_CAP))
    return out


def _reach_neighbours(
    lo: int, hi: int, t_ns: int, half_s: float, event: EventEvidence, alternatives: dict[str, float]
) -> tuple[int, int]:
    """The interval widened to the neighbouring step the evidence prefers (both when close)."""
    margin = round(half_s * NS_PER_S)
    later = round((event.later_s or event.step_s) * NS_PER_S)
    earlier = round((event.earlier_s or event.step_s) * NS_PER_S)
    gap = 0.0
    if alternatives:
        gap = alternatives.get("later", -LOG_LR_CAP) - alternatives.get("earlier", -LOG_LR_CAP)
    if gap >= -EXTEND_BOTH_LOG_LR:
        hi = max(hi, t_ns + later + margin)
    if gap <= EXTEND_BOTH_LOG_LR:
        lo = min(lo, t_ns - earlier - margin)
    return lo, hi


def transition_interval(
    t_ns: int,
    origin: str,
    k: int,
    *,
    has_event: bool,
    window_ns: tuple[int, int],
    evidence: IntervalEvidence,
    event: EventEvidence | None = None,
) -> TransitionInterval:
    """The 95 % interval and confidence of one final transition, from the trial's evidence.

    A transition placed on a gait event (`event`, origins xsens, xsens-rule, kinematics from
    foot motion) has two kinds of error: the event's own timing (its half-width by how it was
    found, `EVENT_HALF_SAMPLES`, plus the contact-vs-motion residual) and a slip, the right
    event's neighbour taken or a freeze that is none (`slip_probability`: the operator's and
    the walker's disagreement, unsettled contacts, an event not confirmed by both contacts and
    motion). The confidence is the chance of no slip times the chance that the event's own
    error stays within a frame; where a slip is likely (`EXTEND_AT`), the interval reaches a
    step further on the side the disagreement points to (both sides without one). Fallback
    origins keep their error models (`base_half_width_s`), scaled by `FALLBACK_SCALE`.

    Args:
        t_ns: the final time.
        origin: where it came from (transitions.parquet `origin`).
        k: the transition's index (0 walk, 1 turn, 2 turn end, 3 stop; -1 a freeze's).
        has_event: a kinematics time that is a foot-motion event (not the heading rate).
        window_ns: the transition's search window.
        evidence: the trial's evidence.
        event: the gait event's evidence, where the time is one.

    Returns:
        t_lo_ns <= t_ns <= t_hi_ns and 0 <= confidence <= 1.
    """
    period = evidence.xsens_period_s if evidence.xsens_period_s is not None else 1.0 / 60.0
    on_event = (
        event is not None
        and origin in ("xsens", "xsens-rule", "kinematics")
        and (origin != "kinematics" or has_event)
    )
    features: dict[str, float] = {}
    if on_event and event is not None:
        half = EVENT_HALF_SAMPLES.get(event.source, XSENS_HALF_SAMPLES) * period
        half += RESIDUAL_GAIN * event.residual_s
    else:
        half = base_half_width_s(origin, has_event, window_ns, k, evidence)
        half *= FALLBACK_SCALE.get(origin, 1.0)
    agreement = 1.0
    lo = t_ns - round(half * NS_PER_S)
    hi = t_ns + round(half * NS_PER_S)
    joy_z = anchor_z = 0.0
    alternatives: dict[str, float] = {}  # log likelihood ratio of the step before / after
    if origin != "manual" and k >= 0:  # a reviewer saw the motion; the recorders do not overrule
        agreement, contradicting = _agreement(t_ns, k, half, evidence)
        if not on_event:
            for other in contradicting:
                lo, hi = min(lo, other), max(hi, other)
        joy = evidence.joy_ns[k] if k < len(evidence.joy_ns) else None
        anchor = evidence.anchors_ns[k] if k < len(evidence.anchors_ns) else None
        if joy is not None:  # > 0: pressed later than usual after t_ns (t_ns may be early)
            joy_z = ((joy - t_ns) / NS_PER_S - evidence.joy_delay_s) / evidence.joy_delay_sd_s
        if anchor is not None:  # > 0: t_ns later than usual after the walker (may be late)
            lag = (t_ns - anchor) / NS_PER_S
            anchor_z = (lag - evidence.vel_lag_s[k]) / evidence.vel_lag_sd_s
        if joy is not None and anchor is not None:
            # both say "early" (joy_z > 0, anchor_z < 0) or both "late": by the weaker of them
            features["agree"] = max(0.0, min(joy_z, -anchor_z), min(-joy_z, anchor_z))
        if event is not None and on_event:
            alternatives = _neighbour_log_lr(
                event, joy_z if joy is not None else None,
                anchor_z if anchor is not None else None, evidence,
            )  # fmt: skip
            if alternatives:
                top = max(alternatives.values())
                total = sum(math.exp(v - top) for v in alternatives.values())
                features["log_lr"] = top + math.log(total / len(alternatives))
    sd = half / Z95
    within_frame = math.erf(CAMERA_FRAME_S / (sd * math.sqrt(2.0))) if sd > 0 else 1.0
    if on_event and event is not None:
        features["changes"] = float(event.changes)
        features["residual_frames"] = event.residual_s / CAMERA_FRAME_S
        features["not_contacts"] = float(event.source != "contacts")
        features["weak_edge"] = event.weak_edge
        features["near_out"] = event.near_out
        slip = slip_probability(k, features)
        if event.freeze_margin_s is not None:  # a freeze near the rule's minimum may be none
            doubt = 1.0 / (1.0 + math.exp(event.freeze_margin_s / FREEZE_MARGIN_SD_S))
            slip = 1.0 - (1.0 - slip) * (1.0 - doubt)
        if slip >= EXTEND_AT:
            lo, hi = _reach_neighbours(lo, hi, t_ns, half, event, alternatives)
        confidence = (1.0 - slip) * within_frame
    else:
        slip = 1.0 - agreement
        confidence = within_frame * agreement
    features.update(
        half_ms=half * 1e3, slip=slip, within_frame=within_frame, joy_z=joy_z, anchor_z=anchor_z,
        on_event=float(on_event),
    )  # fmt: skip
    if event is not None:
        features["source_" + event.source] = 1.0
        if event.freeze_margin_s is not None:
            features["freeze_margin_s"] = event.freeze_margin_s
    confidence = float(np.clip(confidence, 0.0, 1.0))
    return TransitionInterval(int(lo), int(hi), round(confidence, 4), features)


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


def _event_evidence(
    contacts: Any, t_ns: int, k: int, origin: str, step_s: float
) -> EventEvidence | None:
    """The evidence of the gait event at `t_ns` (a heel-off for the walk's start, else a heel
    strike), None where no event of the contacts' path lies there."""
    if contacts is None:
        return None
    if origin == "kinematics":
        source, residual = "dropout", 0.0
    elif k == 0:
        match = np.flatnonzero(contacts.heel_offs == t_ns)
        if len(match) == 0:
            return None
        i = int(match[0])
        sources = contacts.heel_off_sources
        residuals = contacts.heel_off_residuals_ns
        source = sources[i] if i < len(sources) else "contacts"
        residual = abs(int(residuals[i])) / NS_PER_S if i < len(residuals) else 0.0
    else:
        ev = contacts.events
        row = ev[(ev["event"] == "HS") & (ev["t_ns"] == t_ns)]
        if len(row) == 0:
            return None
        source = str(row["source"].iloc[0]) if "source" in row else "contacts"
        if source == "motion" and origin != "kinematics" and not _clean_at(contacts, t_ns):
            source = "dropout"
        residual = abs(int(row["residual_ns"].iloc[0])) / NS_PER_S if "residual_ns" in row else 0.0
    events = contacts.heel_offs if k == 0 else contacts.heel_strikes
    i = int(np.searchsorted(events, t_ns))
    same = i < len(events) and int(events[i]) == t_ns
    before = events[i - 1] if i >= 1 else None
    after_i = i + 1 if same else i
    after = events[after_i] if after_i < len(events) else None
    return EventEvidence(
        source,
        residual,
        _extra_changes(contacts, t_ns),
        step_s,
        earlier_s=None if before is None else (t_ns - int(before)) / NS_PER_S,
        later_s=None if after is None else (int(after) - t_ns) / NS_PER_S,
    )


def _with_turn_edges(event: EventEvidence | None, e: Any, turn: Any) -> EventEvidence | None:
    """The turn's edge evidence (`weak_edge`, `near_out`) for its start and end."""
    if event is None or turn is None or e.index not in (1, 2) or e.origin != "xsens":
        return event
    change = np.asarray(turn.step_change_rad, dtype=np.float64)
    hs = np.asarray(getattr(turn, "hs_ns", np.zeros(0)), dtype=np.int64)
    if len(change) < 3 or len(hs) != len(change) + 1 or turn.threshold_rad <= 0:
        return event
    i = int(np.searchsorted(hs, e.final_ns))
    if i >= len(hs) or int(hs[i]) != e.final_ns:
        return event
    inside, outside = (i, i - 1) if e.index == 1 else (i - 1, i)
    if not (0 <= inside < len(change)):
        return event
    typical = float(np.median(np.sort(change)[-3:]))
    weak = float(np.clip(1.0 - change[inside] / (0.5 * typical), 0.0, 1.0)) if typical > 0 else 0.0
    near = 0.0
    if 0 <= outside < len(change):
        near = max(0.0, float(change[outside]) / turn.threshold_rad - 0.5)
    return replace(event, weak_edge=weak, near_out=near)


def _clean_at(contacts: Any, t_ns: int) -> bool:
    i = int(np.clip(np.searchsorted(contacts.t_ns, t_ns), 0, len(contacts.t_ns) - 1))
    return not bool(contacts.bad[i])


def _extra_changes(contacts: Any, t_ns: int) -> int:
    """Raw contact changes (all four channels) within CHANGE_SPAN_S of `t_ns`, beyond a clean
    step's."""
    span = round(CHANGE_SPAN_S * NS_PER_S)
    lo = int(np.searchsorted(contacts.t_ns, t_ns - span))
    hi = int(np.searchsorted(contacts.t_ns, t_ns + span))
    raw = contacts.contacts[lo:hi]
    if len(raw) < 2:
        return 0
    changes = int(np.count_nonzero(np.diff(raw.astype(np.int16), axis=0)))
    return max(0, changes - CLEAN_CHANGES)


def _step_s(contacts: Any) -> float:
    if contacts is None:
        return 0.55
    ev = contacts.events
    strides: list[float] = []
    for foot in ("L", "R"):
        hs = np.sort(ev.loc[(ev["foot"] == foot) & (ev["event"] == "HS"), "t_ns"].to_numpy())
        d = np.diff(hs) / NS_PER_S
        strides.extend(d[(d > 0.4) & (d < 4.0)].tolist())
    return float(np.median(strides)) / 2 if strides else 0.55


def final_intervals(
    estimates: Sequence[TransitionEstimate],
    trial: SyncedTrial,
    params: LabelParameters,
    contacts: Any = None,
    freezes: Sequence[Any] = (),
    turn: Any = None,
) -> list[TransitionInterval]:
    """The interval of every final transition of a labelled trial.

    Args:
        estimates: the trial's transition estimates (labels.label_synced).
        trial: the synced trial (the walker's odometry, the suit's rate).
        params: the labelling parameters (JOY delay and VEL lag models).
        contacts: the labeller's contact evidence (labels._Contacts), None without Xsens.
        freezes: the trial's freezes (labels.Freeze); their two transitions follow the
            estimates' in the final stream.
        turn: the turn's steps as the heading showed them (kinematics.StepTurn), or None.

    Returns:
        One interval per estimate, in order, then two per freeze.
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
    step = _step_s(contacts)
    out = [
        transition_interval(
            e.final_ns,
            e.origin,
            e.index,
            has_event=e.xsens_ns is not None,
            window_ns=e.window,
            evidence=evidence,
            event=_with_turn_edges(
                _event_evidence(contacts, e.final_ns, e.index, e.origin, step), e, turn
            ),
        )
        for e in estimates
    ]
    for f in freezes:
        margin = f.standstill_s - params.freeze_min_s
        for k, t in ((1, f.start_ns), (0, f.end_ns)):  # a heel strike, then a heel-off
            found = _event_evidence(contacts, t, k, "xsens", step)
            event = replace(
                found if found is not None else EventEvidence("motion", 0.0, 0, step),
                freeze_margin_s=margin,
            )
            out.append(
                transition_interval(
                    t, "xsens", -1, has_event=True, window_ns=(t, t), evidence=evidence,
                    event=event,
                )
            )  # fmt: skip
    return out


def manual_intervals(
    transitions: pd.DataFrame, estimates: Sequence[TransitionEstimate]
) -> pd.DataFrame:
    """After a review: the moved (manual) final transitions get the reviewer's ±1 frame."""
    if "t_lo_ns" not in transitions.columns:
        return transitions
    out = transitions.copy()
    final = (out["stream"] == "final") & (out["index"] < len(estimates))
    rows = np.flatnonzero(final.to_numpy()).tolist()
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
