"""JOY, VEL and Xsens labels of a synced trial, the final label and its transitions.

The rules (docs/design.md, dissertation 3.2.7):

- VEL: the walker's reference: v = 0 STOP; v > 0 and |w| small WALK; w < 0 TR; w > 0 TL.
- JOY: the operator's presses, debounced, aligned to the expected sequence
  STOP -> WALK -> TR|TL -> WALK -> STOP by a small dynamic programme that may skip an expected
  transition (missed press) or a press (extra press); VEL transitions anchor the expectation.
- Xsens, reference rule (the study's baseline): WALK at the trial's first heel-off, the last STOP
  at its last heel strike, the turn and the WALK after it at the heel strike immediately before
  their JOY press.
- Xsens, improved rule (`label_xsens`): the turn starts at the heel strike that opens the first
  step whose pelvis heading change (heel strike to heel strike, the per-foot swing offset
  removed) says "turning", and ends at the heel strike that closes the last such step; the JOY
  press and the VEL reference only bound where these heel strikes may be. Without pelvis
  orientation or yaw rate, the reference rule stands ("xsens-rule").
- Fallback where the contacts are unusable around a transition: for the turn, the half-height
  rise and fall of the stride-averaged heading rate ("kinematics"); otherwise a fusion of JOY
  and VEL shifted by their typical offsets to the motion ("fusion"), or either alone.
- `label`: Xsens where valid, else the fallback; each final transition records its origin
  (`sources.LabelSource`). The fallback order is one table, `TRANSITION_RULES`: the first rule
  that gives a time decides.
"""

from __future__ import annotations

import dataclasses
import math
from collections.abc import Callable
from dataclasses import dataclass, field
from pathlib import Path

import numpy as np
import numpy.typing as npt
import pandas as pd

from walkit_data.atomic import write_parquet
from walkit_data.contracts import (
    CLASS_NAMES,
    CONTACT_COLUMNS,
    FREEZE_MIN_S,
    LABELS_COLUMNS,
    LABELS_FILE,
    NO_LABEL,
    NS_PER_S,
    TRANSITIONS_COLUMNS,
    TRANSITIONS_FILE,
    Action,
    expected_actions,
)
from walkit_data.labelling import gait, intervals, kinematics, walker_motion
from walkit_data.labelling.sources import LabelSource
from walkit_data.labelling.trial import SyncedTrial, read_synced_trial

IntArray = npt.NDArray[np.int64]
FloatArray = npt.NDArray[np.float64]

STREAMS: tuple[str, ...] = ("joy", "vel", "xsens", "final")


@dataclass(frozen=True)
class LabelParameters:
    """Parameters of the labelling rules (defaults documented in the README of the stage).

    Attributes:
        vel_v_eps: |v| at or below this is standing (m/s).
        vel_w_eps: |w| at or below this is straight (rad/s).
        joy_debounce_s: presses closer than this to the previous one are one press (double press).
        joy_delay_s: typical operator delay after the motion (fallback fusion; docs/design.md).
        joy_delay_sd_s: its spread (weights of the fusion).
        joy_expected_after_vel_s: where a press is expected after its VEL transition (matching).
        joy_match_scale_s: tolerance scale of the matching cost.
        joy_early_s: a press less than this after its VEL transition is an early press (made at
            the circuit mark, not on the person's motion).
        vel_lag_s: typical delay of the person's motion after the VEL transition, per transition
            (walk start, turn start, turn end, stop).
        vel_lag_sd_s: its spread.
        search_before_vel_s: how far before the VEL transition the motion may change.
        search_after_s: how far after the bound (press or VEL) a turn change is searched.
        contact_guard_s: a dropout this close to a transition's search window makes it unusable.
        moving_speed: walker speed above which `1 1 1 1` contacts are implausible (m/s).
        default_stride_s: gait cycle assumed when the contacts do not give one.
        turn_end_before_vel_s: how far before the VEL straightening the turn may end.
        min_action_s: shortest action between two transitions' windows.
        kinematics_lead_s: without contacts, the turn starts this long before the heading
            rate's half-height rise and ends this long after its fall (half a typical ramp).
        freeze_min_s: a standstill on both feet inside the walk at least this long is a STOP
            (the label rule, contracts.FREEZE_MIN_S).
        freeze_bridge_s: gaps in the all-four-contacts run shorter than this are contact
            errors, not steps (the longest contact error of a patient's export, 12 samples).
        freeze_end_search_s: the heel-off that ends a freeze is searched this close to the end
            of its standstill.
        freeze_flat_speed: vertical foot speed (m/s) below which a planted foot is flat.
    """

    vel_v_eps: float = 1e-3
    vel_w_eps: float = 1e-3
    joy_debounce_s: float = 0.4
    joy_delay_s: float = 0.30
    joy_delay_sd_s: float = 0.10
    joy_expected_after_vel_s: float = 0.9
    joy_match_scale_s: float = 1.25  # clinical: slow last steps put a press 2-2.5 s late
    joy_early_s: float = 0.15
    vel_lag_s: tuple[float, float, float, float] = (0.5, 0.8, 0.8, 0.6)
    vel_lag_sd_s: float = 0.25
    search_before_vel_s: float = 0.2
    search_after_s: float = 2.5
    contact_guard_s: float = 0.3
    moving_speed: float = 0.05
    default_stride_s: float = 1.1
    turn_end_before_vel_s: float = 2.0
    min_action_s: float = 1.0
    kinematics_lead_s: float = 0.1
    freeze_min_s: float = FREEZE_MIN_S
    freeze_bridge_s: float = 0.21
    freeze_end_search_s: float = 0.3
    freeze_flat_speed: float = 0.01
    gait: gait.GaitParameters = field(default_factory=gait.GaitParameters)


@dataclass(frozen=True)
class PressMatch:
    """The JOY presses aligned to the expected transitions."""

    presses_ns: IntArray  # debounced presses
    raw_presses_ns: IntArray
    assigned: list[int | None]  # per expected transition: index into presses_ns, or None
    extra: list[int]  # indices of presses matched to nothing
    early: list[bool]  # per expected transition: the press came before the motion could
    doubles: int  # presses merged by the debounce

    def press_ns(self, k: int) -> int | None:
        i = self.assigned[k]
        return None if i is None else int(self.presses_ns[i])

    @property
    def missing(self) -> list[int]:
        return [k for k, i in enumerate(self.assigned) if i is None]


@dataclass(frozen=True)
class TransitionEstimate:
    """One expected transition and what every source says about it."""

    index: int
    from_label: int
    to_label: int
    joy_ns: int | None
    vel_ns: int | None
    rule_ns: int | None  # reference rule (study baseline)
    xsens_ns: int | None  # improved rule, None when contacts are unusable
    final_ns: int
    origin: LabelSource  # of the final time
    window: tuple[int, int]  # search window (where the motion may change)
    flags: list[str]


@dataclass
class TrialLabels:
    """Labels of one trial: labels.parquet and transitions.parquet, plus what QC needs."""

    labels: pd.DataFrame
    transitions: pd.DataFrame
    estimates: list[TransitionEstimate] = field(default_factory=list)
    events: pd.DataFrame = field(default_factory=pd.DataFrame)
    dropouts: pd.DataFrame = field(default_factory=pd.DataFrame)
    strides: pd.DataFrame = field(default_factory=pd.DataFrame)
    presses: PressMatch | None = None
    vel: pd.DataFrame = field(default_factory=pd.DataFrame)
    direction: str | None = None
    heading: FloatArray | None = None  # pelvis heading at the xsens.parquet samples
    turn: kinematics.StepTurn | None = None
    freezes: list[Freeze] = field(default_factory=list)
    interval_features: list[dict[str, float]] = field(default_factory=list)  # per final row


@dataclass(frozen=True)
class Freeze:
    """A STOP inside the walk (the freeze rule, contracts.FREEZE_MIN_S).

    Attributes:
        start_ns: the heel strike that ended the last step before the standstill.
        end_ns: the heel-off that starts the next step.
        label: the action it interrupts (WALK, TR or TL).
        standstill_s: how long all four contacts stayed on.
        end_source: where the heel-off came from (contacts | motion | run-end).
    """

    start_ns: int
    end_ns: int
    label: int
    standstill_s: float
    end_source: str


def find_freezes(
    contacts: _Contacts | None, estimates: list[TransitionEstimate], p: LabelParameters
) -> list[Freeze]:
    """The freezes of a labelled trial (the rule of contracts.FREEZE_MIN_S), between the walk's
    start and its stop, outside dropouts.

    The person stands on both feet where both feet are flat and still (horizontal foot speed
    below its still speed, vertical below `freeze_flat_speed`: a landing forefoot or a rising
    heel moves) and each has a contact on (heel or toe: a toe-only step's heel never reads on),
    gaps shorter than `freeze_bridge_s` bridged; without foot positions, where all four
    contacts are on. The standstill runs from the leading foot coming flat to the heel-off
    that ends it (the heel-off nearest the run's end, else the run's end); lasting
    `freeze_min_s`, it is a STOP from the heel strike before it to that heel-off.
    """
    if contacts is None or len(estimates) < 2:
        return []
    t = contacts.t_ns
    rate = NS_PER_S / float(np.median(np.diff(t)))
    debounce = max(1, round(p.gait.debounce_s * rate))
    channels = (
        np.column_stack([gait.debounce(contacts.contacts[:, j], debounce) for j in range(4)]) == 1
    )
    if contacts.positions:
        ts = t.astype(np.float64) / NS_PER_S
        still_speed = gait.FootMotionParameters().still_speed
        planted = [
            (np.hypot(np.gradient(xyz[:, 0], ts), np.gradient(xyz[:, 1], ts)) < still_speed)
            & (np.abs(np.gradient(xyz[:, 2], ts)) < p.freeze_flat_speed)
            for xyz in (contacts.positions["L"], contacts.positions["R"])
        ]
        standing = (
            planted[0] & planted[1] & (channels[:, 0] | channels[:, 1])
            & (channels[:, 2] | channels[:, 3])
        )  # fmt: skip
    else:
        standing = channels.all(axis=1)
    if contacts.positions:  # inside a contact dropout the feet's motion alone tells
        standing |= contacts.bad & planted[0] & planted[1]
    else:
        standing &= ~contacts.bad
    on = gait.merge_short_runs(standing.astype(np.int8), max(1, round(p.freeze_bridge_s * rate)))
    starts, ends, values = gait.runs(on)
    walk_start, walk_stop = estimates[0].final_ns, estimates[-1].final_ns
    search = int(p.freeze_end_search_s * NS_PER_S)
    offs = contacts.heel_offs
    out: list[Freeze] = []
    for a, b, v in zip(starts, ends, values, strict=True):
        if not v or b >= len(t) or t[a] <= walk_start or t[b] >= walk_stop:
            continue
        run_end = int(gait.change_time(t, np.array([b]))[0])
        near = np.flatnonzero(np.abs(offs - run_end) <= search)
        if len(near):
            i = int(near[np.argmin(np.abs(offs[near] - run_end))])
            end_ns = int(offs[i])
            sources = contacts.heel_off_sources
            source = sources[i] if i < len(sources) else "contacts"
        else:
            end_ns, source = run_end, "run-end"
        before = contacts.heel_strikes[contacts.heel_strikes <= t[a]]
        if not len(before):
            continue
        start_ns = int(before[-1])
        standstill = (end_ns - int(t[a])) / NS_PER_S
        if standstill < p.freeze_min_s:
            continue
        change = np.array([e.final_ns for e in estimates], dtype=np.int64)
        label = int(
            labels_at(
                np.array([start_ns]), change, np.array([e.to_label for e in estimates]),
                estimates[0].from_label,
            )[0]
        )  # fmt: skip
        inside = (change >= start_ns) & (change <= end_ns)
        if label == int(Action.STOP) or inside.any():
            continue  # it would cut a transition: the main rules decide there
        out.append(Freeze(start_ns, end_ns, label, standstill, source))
    return out


def with_freezes(t_ns: IntArray, labels: IntArray, freezes: list[Freeze]) -> IntArray:
    """Labels with every freeze's span set to STOP."""
    out = labels.copy()
    for f in freezes:
        out[(t_ns >= f.start_ns) & (t_ns < f.end_ns)] = int(Action.STOP)
    return out


# ---------------------------------------------------------------------------------------- VEL


def vel_state(events: pd.DataFrame, frames: pd.DataFrame | None = None) -> pd.DataFrame:
    """The velocity reference over time, one row per cmd_vel message (t_ns, v, w).

    Args:
        events: events.parquet rows; source "vel", kinds "v" and "w".
        frames: frames.parquet, used (v_ref, w_ref) only when events carry no VEL rows.

    Returns:
        DataFrame t_ns, v, w sorted by time, values held from the previous message.
    """
    vel = events.loc[events["source"] == "vel", ["kind", "t_ns", "value"]]
    if len(vel) == 0:
        if frames is None:
            return pd.DataFrame({"t_ns": np.zeros(0, np.int64), "v": [], "w": []})
        # Without cmd_vel events, the reference as sync resampled it; frames where it is not
        # known (NaN) carry no VEL information at all.
        state = pd.DataFrame(
            {
                "t_ns": frames["t_ns"].to_numpy(np.int64),
                "v": frames["v_ref"].to_numpy(np.float64),
                "w": frames["w_ref"].to_numpy(np.float64),
            }
        )
        known: pd.DataFrame = state[np.isfinite(state["v"]) & np.isfinite(state["w"])]
        return known.reset_index(drop=True)
    wide = vel.pivot_table(index="t_ns", columns="kind", values="value", aggfunc="last")
    for column in ("v", "w"):
        if column not in wide.columns:
            wide[column] = np.nan
    wide = wide[["v", "w"]].sort_index().ffill().fillna(0.0)
    return pd.DataFrame(
        {
            "t_ns": wide.index.to_numpy(np.int64),
            "v": wide["v"].to_numpy(np.float64),
            "w": wide["w"].to_numpy(np.float64),
        }
    )


def vel_classify(v: FloatArray, w: FloatArray, v_eps: float, w_eps: float) -> IntArray:
    """VEL class of each (v, w): STOP, WALK, TR (w < 0) or TL (w > 0).

    Args:
        v: linear reference (m/s).
        w: angular reference (rad/s, right turns negative).
        v_eps: standing threshold.
        w_eps: straight threshold.

    Returns:
        int64 class ids.
    """
    out = np.full(len(v), int(Action.WALK), dtype=np.int64)
    out[np.abs(v) <= v_eps] = int(Action.STOP)
    out[w < -w_eps] = int(Action.TR)
    out[w > w_eps] = int(Action.TL)
    return out


def label_changes(t_ns: IntArray, labels: IntArray) -> pd.DataFrame:
    """Where a label sequence changes: t_ns, from_label, to_label.

    Args:
        t_ns: times of the samples.
        labels: class per sample.

    Returns:
        One row per change, at the time of the first sample with the new label.
    """
    idx = np.flatnonzero(labels[1:] != labels[:-1]) + 1
    return pd.DataFrame(
        {
            "t_ns": t_ns[idx].astype(np.int64),
            "from_label": labels[idx - 1].astype(np.int64),
            "to_label": labels[idx].astype(np.int64),
        }
    )


def align_vel(changes: pd.DataFrame, expected: tuple[Action, ...]) -> list[int | None]:
    """Pick, for each expected transition, the VEL change that realises it (in order).

    Args:
        changes: from `label_changes` on the VEL classes.
        expected: the expected actions, e.g. STOP, WALK, TR, WALK, STOP.

    Returns:
        Per expected transition, the VEL time or None.
    """
    out: list[int | None] = []
    pos = 0
    rows = list(zip(changes["t_ns"], changes["from_label"], changes["to_label"], strict=True))
    for k in range(len(expected) - 1):
        a, b = int(expected[k]), int(expected[k + 1])
        found = None
        for j in range(pos, len(rows)):
            if rows[j][1] == a and rows[j][2] == b:
                found = j
                break
        if found is None:
            out.append(None)
        else:
            out.append(int(rows[found][0]))
            pos = found + 1
    return out


# ---------------------------------------------------------------------------------------- JOY


def debounce_presses(presses_ns: IntArray, min_gap_s: float) -> IntArray:
    """Merge presses closer than `min_gap_s` to the last kept press (double presses).

    Args:
        presses_ns: press times, sorted.
        min_gap_s: shortest gap between two real marks.

    Returns:
        The kept press times.
    """
    kept: list[int] = []
    for t in np.sort(np.asarray(presses_ns, dtype=np.int64)):
        if not kept or (int(t) - kept[-1]) >= min_gap_s * NS_PER_S:
            kept.append(int(t))
    return np.array(kept, dtype=np.int64)


def match_presses(
    presses_ns: IntArray,
    expected_ns: list[int | None],
    *,
    scale_s: float,
    skip_cost: float = 2.0,
) -> tuple[list[int | None], list[int]]:
    """Align presses (in order) to expected transitions (in order), allowing gaps on both sides.

    Cost of a pair: (|press - expected| / scale)², capped; a skipped expected transition or an
    unmatched press costs `skip_cost`. An expected time of None matches any press at a flat cost
    (the order alone then decides).

    Args:
        presses_ns: debounced press times.
        expected_ns: where each transition's press is expected (None if unknown).
        scale_s: tolerance scale.
        skip_cost: cost of a missing or an extra press.

    Returns:
        (per expected transition the press index or None, indices of extra presses)
    """
    n, m = len(presses_ns), len(expected_ns)
    inf = math.inf
    cost = np.full((n + 1, m + 1), inf)
    back = np.zeros((n + 1, m + 1), dtype=np.int64)  # 0 diag, 1 extra press, 2 missing
    cost[0, 0] = 0.0
    for i in range(n + 1):
        for k in range(m + 1):
            if i == 0 and k == 0:
                continue
            best, how = inf, 0
            if i > 0 and k > 0:
                e = expected_ns[k - 1]
                pair = 1.0 if e is None else ((presses_ns[i - 1] - e) / (scale_s * NS_PER_S)) ** 2
                if pair < 2 * skip_cost:
                    best, how = cost[i - 1, k - 1] + pair, 0
            if i > 0 and cost[i - 1, k] + skip_cost < best:
                best, how = cost[i - 1, k] + skip_cost, 1
            if k > 0 and cost[i, k - 1] + skip_cost < best:
                best, how = cost[i, k - 1] + skip_cost, 2
            cost[i, k], back[i, k] = best, how
    assigned: list[int | None] = [None] * m
    extra: list[int] = []
    i, k = n, m
    while i > 0 or k > 0:
        how = back[i, k]
        if how == 0 and i > 0 and k > 0:
            assigned[k - 1] = i - 1
            i, k = i - 1, k - 1
        elif how == 1:
            extra.append(i - 1)
            i -= 1
        else:
            k -= 1
    return assigned, sorted(extra)


# ---------------------------------------------------------------------------------------- Xsens


@dataclass(frozen=True)
class _Contacts:
    t_ns: IntArray
    contacts: npt.NDArray[np.int8]
    events: pd.DataFrame
    dropouts: pd.DataFrame
    bad: npt.NDArray[np.bool_]
    heel_offs: IntArray
    heel_strikes: IntArray
    motion: bool  # foot positions fill in the events inside dropouts
    heel_off_sources: tuple[str, ...] = ()  # per heel-off: contacts | motion
    motion_offsets_s: dict[str, float] = field(default_factory=dict)  # contact - motion, per kind
    heel_off_residuals_ns: IntArray = field(default_factory=lambda: np.zeros(0, np.int64))
    positions: dict[str, FloatArray] = field(default_factory=dict)  # per foot (n, 3), or none


def _contacts(trial: SyncedTrial, vel: pd.DataFrame, p: LabelParameters) -> _Contacts | None:
    xs = trial.xsens
    if xs is None or len(xs) < 2:
        return None
    t = xs["t_ns"].to_numpy(np.int64)
    contacts = xs[list(CONTACT_COLUMNS)].to_numpy(np.int8)
    if (contacts < 0).all():
        return None
    # The walker moving is known without Xsens; frozen `1 1 1 1` is only implausible then.
    moving: npt.NDArray[np.bool_] | None = None
    if len(vel):
        vt = vel["t_ns"].to_numpy(np.int64)
        idx = np.clip(np.searchsorted(vt, t, side="right") - 1, 0, None)
        moving = (vel["v"].to_numpy(np.float64)[idx] > p.moving_speed) & (t >= vt[0])
        odom = walker_motion.odometry_speed(trial.frames, t)
        if odom is not None:
            # A walker its user holds still (a freeze) does not move, whatever VEL says.
            moving &= ~(odom <= p.moving_speed)
    dropouts = gait.find_dropouts(t, contacts, moving, p.gait)
    events = gait.detect_events(t, contacts, dropouts, p.gait)
    events = gait.correct_sliding_toe_offs(t, events, gait.foot_positions(xs))
    events["source"] = pd.Series(["contacts"] * len(events), dtype="string")
    events["residual_ns"] = np.zeros(len(events), dtype=np.int64)
    bad = np.zeros(len(t), dtype=bool)
    for s, e in zip(dropouts["start_sample"], dropouts["end_sample"], strict=True):
        bad[int(s) : int(e)] = True
    rate_hz = NS_PER_S / float(np.median(np.diff(t)))
    guard = max(1, round(p.gait.edge_guard_s * rate_hz))
    bad_guarded = bad.copy()
    spans = []
    for s, e in zip(dropouts["start_sample"], dropouts["end_sample"], strict=True):
        bad_guarded[max(0, int(s) - guard) : int(e) + guard] = True
        spans.append((int(s) - guard, int(e) + guard))
    offs = gait.heel_offs(t, contacts, bad_guarded, p.gait)
    off_sources: tuple[str, ...] = ("contacts",) * len(offs)
    off_residuals = np.zeros(len(offs), dtype=np.int64)
    motion = gait.foot_channels(list(xs.columns))
    offsets: dict[str, float] = {}
    if motion:
        # One event per step of the feet's motion: artefacts that outlast the debounce go.
        rec = gait.reconcile_with_motion(
            t, contacts, events, gait.foot_positions(xs), bad_guarded, p.gait
        )
        events, offs, off_sources, offsets = (
            rec.events, rec.heel_offs, rec.heel_off_sources, rec.offsets_s
        )  # fmt: skip
        off_residuals = rec.heel_off_residuals_ns
    # Inside contact dropouts, the feet's motion still shows the events (zero-velocity detection).
    if motion and spans:
        positions = {
            foot: xs[[f"{seg}_position_{c}" for c in "xyz"]].to_numpy(np.float64)
            for foot, seg in gait.FOOT_SEGMENTS
        }
        found = gait.motion_events(t, positions, spans)
        found["source"] = pd.Series(["motion"] * len(found), dtype="string")
        found["residual_ns"] = np.zeros(len(found), dtype=np.int64)
        hs_to = found[found["event"].isin(["HS", "TO"])]
        events = (
            pd.concat([events, hs_to], ignore_index=True)
            .sort_values(["t_ns", "foot", "event"], kind="stable")
            .reset_index(drop=True)
        )
        found_offs = found.loc[found["event"] == "HO", "t_ns"].to_numpy(np.int64)
        order = np.argsort(np.concatenate([offs, found_offs]), kind="stable")
        offs = np.concatenate([offs, found_offs])[order]
        off_residuals = np.concatenate([off_residuals, np.zeros(len(found_offs), np.int64)])[order]
        off_sources = tuple(np.array([*off_sources, *["motion"] * len(found_offs)])[order].tolist())
    hs = np.sort(events.loc[events["event"] == "HS", "t_ns"].to_numpy(np.int64))
    return _Contacts(
        t, contacts, events, dropouts, bad, offs, hs, motion, off_sources, offsets, off_residuals,
        gait.foot_positions(xs),
    )  # fmt: skip


def _window_clean(c: _Contacts, window: tuple[int, int], guard_s: float) -> bool:
    """True when no contact dropout touches the window (widened by the guard)."""
    lo = window[0] - int(guard_s * NS_PER_S)
    hi = window[1] + int(guard_s * NS_PER_S)
    if lo < c.t_ns[0] or hi > c.t_ns[-1]:
        return False
    d = c.dropouts
    return not bool(((d["start_ns"] < hi) & (d["end_ns"] > lo)).any())


def _window_covered(c: _Contacts, window: tuple[int, int], guard_s: float) -> bool:
    """True when the Xsens recording covers the window (widened by the guard)."""
    guard = int(guard_s * NS_PER_S)
    return bool(window[0] - guard >= c.t_ns[0] and window[1] + guard <= c.t_ns[-1])


def _last_before(times: IntArray, t: int) -> int | None:
    i = int(np.searchsorted(times, t, side="right")) - 1
    return int(times[i]) if i >= 0 else None


def label_synced(trial: SyncedTrial, params: LabelParameters | None = None) -> TrialLabels:
    """Label one trial (already read): JOY, VEL, Xsens and final labels and transitions.

    Args:
        trial: the synced trial.
        params: rule parameters.

    Returns:
        TrialLabels with labels.parquet and transitions.parquet frames and the evidence.
    """
    p = params or LabelParameters()
    frames_t = trial.frames["t_ns"].to_numpy(np.int64)

    vel = vel_state(trial.events, trial.frames)
    vel_classes = vel_classify(
        vel["v"].to_numpy(np.float64), vel["w"].to_numpy(np.float64), p.vel_v_eps, p.vel_w_eps
    )
    vel_changes = label_changes(vel["t_ns"].to_numpy(np.int64), vel_classes)
    direction = trial.direction
    if direction is None:
        turning = vel_classes[vel_classes >= int(Action.TR)]
        direction = "right" if len(turning) and turning[0] == int(Action.TR) else "left"
    expected = expected_actions(direction)
    vel_at = align_vel(vel_changes, expected)

    raw_presses = trial.events.loc[
        (trial.events["source"] == "joy") & (trial.events["kind"] == "press"), "t_ns"
    ].to_numpy(np.int64)
    presses = debounce_presses(raw_presses, p.joy_debounce_s)
    expected_press = [
        None if v is None else int(v + p.joy_expected_after_vel_s * NS_PER_S)
        for v in walker_motion.anchors(trial.frames, vel_at)  # VEL, or the walker's lagging motion
    ]
    assigned, extra = match_presses(presses, expected_press, scale_s=p.joy_match_scale_s)
    early = [
        _is_early(None if a is None else int(presses[a]), vel_at[k], p.joy_early_s)
        for k, a in enumerate(assigned)
    ]
    match = PressMatch(
        presses, np.sort(raw_presses), assigned, extra, early, len(raw_presses) - len(presses)
    )

    contacts = _contacts(trial, vel, p)
    heading = kinematics.pelvis_heading(trial.xsens) if trial.xsens is not None else None
    estimates, fit = _estimate_transitions(expected, vel_at, match, contacts, heading, trial, p)

    freezes = find_freezes(contacts, estimates, p)
    labels = _frame_labels(frames_t, trial, expected, estimates, match, vel, vel_classes, contacts)
    for column in ("label", "label_xsens"):
        known = labels[column].to_numpy(np.int64) != NO_LABEL
        frozen = with_freezes(frames_t, labels[column].to_numpy(np.int64), freezes)
        labels[column] = np.where(known, frozen, NO_LABEL).astype(np.int8)
    transitions = _transition_table(estimates, match, expected, vel_changes, freezes)
    spans = intervals.final_intervals(estimates, trial, p, contacts, freezes, fit)
    transitions = intervals.interval_columns(transitions, spans)  # 95 % interval, confidence
    strides = (
        gait.stride_anomalies(
            contacts.events,
            (estimates[0].final_ns, estimates[-1].final_ns) if estimates else None,
            p.gait,
        )
        if contacts is not None
        else pd.DataFrame(columns=["foot", "start_ns", "end_ns", "stride_s"])
    )
    return TrialLabels(
        labels=labels,
        transitions=transitions,
        estimates=estimates,
        events=contacts.events if contacts is not None else pd.DataFrame(),
        dropouts=contacts.dropouts if contacts is not None else pd.DataFrame(),
        strides=strides,
        presses=match,
        vel=vel,
        direction=direction,
        heading=heading,
        turn=fit,
        freezes=freezes,
        interval_features=[span.features for span in spans],
    )


@dataclass(frozen=True)
class _TransitionEvidence:
    """What every source says about the expected transitions of one trial (the rules' input)."""

    expected: tuple[Action, ...]
    vel_at: list[int | None]
    joy: list[int | None]  # matched presses
    usable_joy: list[int | None]  # without the early presses
    windows: list[tuple[int, int]]
    rule: list[int | None]  # the study's reference rule
    xsens_t: list[int | None]  # the improved rule, None where the contacts cannot say
    clean: list[bool]  # no contact dropout touches the window
    by_motion: list[bool]  # a dropout touches it, but foot motion stands in for the contacts
    kin_ok: bool  # the pelvis heading gave the turn's steps
    rate_times: tuple[int, int] | None  # the heading rate's half-height rise and fall
    joy_delay_ns: float
    p: LabelParameters
    anchor_at: list[int | None]  # VEL, or the odometry where the walker lags VEL (fusion's anchor)


@dataclass(frozen=True)
class _Pick:
    """What a rule says about transition k: its time (None: it cannot say) and why."""

    t_ns: int | None
    origin: LabelSource = LabelSource.NONE
    flags: tuple[str, ...] = ()


def _from_xsens(ev: _TransitionEvidence, k: int) -> _Pick:
    """The Xsens rules: improved where the heading gave the turn, else the reference rule."""
    t = ev.xsens_t[k]
    if t is None:
        return _Pick(None, flags=("contacts-unusable" if not ev.clean[k] else "no-turning-step",))
    if ev.by_motion[k]:
        return _Pick(t, LabelSource.KINEMATICS, ("contacts-unusable",))
    improved = ev.kin_ok or k in (0, 3)
    return _Pick(t, LabelSource.XSENS if improved else LabelSource.XSENS_RULE)


def _from_heading_rate(ev: _TransitionEvidence, k: int) -> _Pick:
    """The turn without contacts: the heading rate's rise and fall, widened by half a ramp."""
    if ev.rate_times is None or k not in (1, 2):
        return _Pick(None)
    lead = int(ev.p.kinematics_lead_s * NS_PER_S)
    t = ev.rate_times[0] - lead if k == 1 else ev.rate_times[1] + lead
    return _Pick(t, LabelSource.KINEMATICS)


def _from_joy_vel(ev: _TransitionEvidence, k: int) -> _Pick:
    """JOY and VEL fused, or either alone (`_fuse`)."""
    t, origin = _fuse(ev.usable_joy[k], ev.anchor_at[k], ev.joy_delay_ns, k, ev.p)
    return _Pick(t, origin)


def _window_middle(ev: _TransitionEvidence, k: int) -> _Pick:
    """Nothing at all: keep the order with the window's middle, and say so."""
    lo, hi = ev.windows[k]
    return _Pick((lo + hi) // 2, LabelSource.NONE, ("no-source",))


TRANSITION_RULES: tuple[tuple[str, Callable[[_TransitionEvidence, int], _Pick]], ...] = (
    # The fallback order: the first rule that gives a time decides the final transition.
    ("xsens", _from_xsens),
    ("heading-rate", _from_heading_rate),
    ("joy-vel", _from_joy_vel),
    ("window-middle", _window_middle),
)


def _estimate_transitions(
    expected: tuple[Action, ...],
    vel_at: list[int | None],
    match: PressMatch,
    contacts: _Contacts | None,
    heading: FloatArray | None,
    trial: SyncedTrial,
    p: LabelParameters,
) -> tuple[list[TransitionEstimate], kinematics.StepTurn | None]:
    ev, turn = _transition_evidence(expected, vel_at, match, contacts, heading, trial, p)
    estimates = [_estimate(ev, match, k) for k in range(len(expected) - 1)]
    return _keep_order(estimates), turn


def _estimate(ev: _TransitionEvidence, match: PressMatch, k: int) -> TransitionEstimate:
    """Transition k from the first rule of TRANSITION_RULES that gives a time."""
    flags: list[str] = []
    if ev.joy[k] is None:
        flags.append("joy-missing")
    elif match.early[k]:
        flags.append("joy-early")
    if ev.vel_at[k] is None:
        flags.append("vel-missing")
    pick = _Pick(None)
    for _, rule in TRANSITION_RULES:
        pick = rule(ev, k)
        flags.extend(pick.flags)
        if pick.t_ns is not None:
            break
    if pick.t_ns is None:  # the last rule always gives a time
        raise AssertionError(f"no labelling rule gave transition {k} a time")
    return TransitionEstimate(
        index=k,
        from_label=int(ev.expected[k]),
        to_label=int(ev.expected[k + 1]),
        joy_ns=ev.joy[k],
        vel_ns=ev.vel_at[k],
        rule_ns=ev.rule[k],
        xsens_ns=ev.xsens_t[k],
        final_ns=int(pick.t_ns),
        origin=pick.origin,
        window=ev.windows[k],
        flags=flags,
    )


def _keep_order(estimates: list[TransitionEstimate]) -> list[TransitionEstimate]:
    """Keep the final transitions in order even when a fallback overshoots a neighbour."""
    for k in range(1, len(estimates)):
        if estimates[k].final_ns <= estimates[k - 1].final_ns:
            e = estimates[k]
            estimates[k] = dataclasses.replace(
                e, final_ns=estimates[k - 1].final_ns + 1, flags=[*e.flags, "reordered"]
            )
    return estimates


def _transition_evidence(
    expected: tuple[Action, ...],
    vel_at: list[int | None],
    match: PressMatch,
    contacts: _Contacts | None,
    heading: FloatArray | None,
    trial: SyncedTrial,
    p: LabelParameters,
) -> tuple[_TransitionEvidence, kinematics.StepTurn | None]:
    """Every source's times of the expected transitions, before any fallback is chosen."""
    n = len(expected) - 1
    joy = [match.press_ns(k) for k in range(n)]
    usable_joy = [None if match.early[k] else joy[k] for k in range(n)]
    anchor_at = walker_motion.anchors(trial.frames, vel_at)  # VEL, or the walker's lagging motion
    windows = _windows(anchor_at, usable_joy, trial, p)
    rule, xsens_t, clean = _contact_rules(contacts, joy, windows, p)
    sign = -1.0 if expected[2] == Action.TR else 1.0
    turn, rate_times = _turn_from_heading(heading, contacts, trial, windows, sign, p)
    for k in (1, 2):
        if turn is not None:
            xsens_t[k] = turn.start_ns if k == 1 else turn.end_ns
        elif heading is None and contacts is not None and clean[k]:
            xsens_t[k] = rule[k]  # no kinematics: the reference rule is the best Xsens can do
    # Where a dropout touches the window, only foot motion can stand in for the contacts.
    by_motion = [
        not clean[k]
        and contacts is not None
        and contacts.motion
        and _window_covered(contacts, windows[k], p.contact_guard_s)
        for k in range(n)
    ]
    for k in range(n):
        if not clean[k] and not by_motion[k]:
            xsens_t[k] = None
    # Typical JOY delay, from this trial's own valid transitions where there are some.
    delays = [
        uj - xt
        for uj, xt in zip(usable_joy, xsens_t, strict=True)
        if uj is not None and xt is not None
    ]
    joy_delay = float(np.median(delays)) if delays else p.joy_delay_s * NS_PER_S
    evidence = _TransitionEvidence(
        expected, vel_at, joy, usable_joy, windows, rule, xsens_t, clean, by_motion,
        turn is not None, rate_times, joy_delay, p, anchor_at,
    )  # fmt: skip
    return evidence, turn


def _contact_rules(
    contacts: _Contacts | None,
    joy: list[int | None],
    windows: list[tuple[int, int]],
    p: LabelParameters,
) -> tuple[list[int | None], list[int | None], list[bool]]:
    """The reference rule, the walk start and stop from the contacts, and the clean windows."""
    n = len(windows)
    rule: list[int | None] = [None] * n
    xsens_t: list[int | None] = [None] * n
    if contacts is None:
        return rule, xsens_t, [False] * n
    offs, hs = contacts.heel_offs, contacts.heel_strikes
    clean = [_window_clean(contacts, w, p.contact_guard_s) for w in windows]
    # The reference rule, as the study applied it.
    rule[0] = int(offs[0]) if len(offs) else None
    rule[3] = int(hs[-1]) if len(hs) else None
    for k in (1, 2):
        press = joy[k]
        rule[k] = None if press is None else _last_before(hs, press)
    # Walk start and stop: the rule's events, searched where the walk can start or end.
    sel = offs[(offs >= windows[0][0]) & (offs <= windows[0][1])]
    xsens_t[0] = int(sel[0]) if len(sel) else None
    sel = hs[(hs >= windows[3][0]) & (hs <= windows[3][1])]
    xsens_t[3] = int(sel[-1]) if len(sel) else None
    return rule, xsens_t, clean


def _turn_from_heading(
    heading: FloatArray | None,
    contacts: _Contacts | None,
    trial: SyncedTrial,
    windows: list[tuple[int, int]],
    sign: float,
    p: LabelParameters,
) -> tuple[kinematics.StepTurn | None, tuple[int, int] | None]:
    """The turn's first and last turning step from the pelvis heading at each heel strike;
    where contacts fail, the heading's rate alone (its half-height rise and fall)."""
    if heading is None or trial.xsens is None:
        return None, None
    turn: kinematics.StepTurn | None = None
    t_x = trial.xsens["t_ns"].to_numpy(np.int64)
    if contacts is not None and len(contacts.heel_strikes) >= 4:
        ev = contacts.events
        hs_ev = ev[ev["event"] == "HS"].sort_values("t_ns")
        hs_t = hs_ev["t_ns"].to_numpy(np.int64)
        turn = kinematics.step_turn(
            hs_t,
            hs_ev["foot"].astype(str).tolist(),
            kinematics.values_at(t_x, heading, hs_t),
            sign,
            windows[1][0],
            windows[2][1],
            windows[1],
            windows[2],
        )
    lo = windows[1][0] - int(1.0 * NS_PER_S)
    hi = windows[2][1] + int(p.search_after_s * NS_PER_S)
    rate_times = kinematics.rate_turn(t_x, heading, (lo, hi), sign, stride_s=_stride_s(contacts, p))
    return turn, rate_times


def _windows(
    vel_at: list[int | None], joy: list[int | None], trial: SyncedTrial, p: LabelParameters
) -> list[tuple[int, int]]:
    """Where each transition's motion change can lie.

    The person moves after the walker (VEL) and before the operator's press (who reacts to
    what they see); an early or missing press bounds nothing, and VEL plus a generous delay
    takes its place. The turn may end before the walker's reference straightens fully.
    """
    ns = NS_PER_S
    out: list[tuple[int, int]] = []
    before = (p.search_before_vel_s, p.search_before_vel_s, p.turn_end_before_vel_s, 1.0)
    first = int(trial.frames["t_ns"].iloc[0])
    for k in range(len(vel_at)):
        v, j = vel_at[k], joy[k]
        prev_lo = out[-1][0] if out else first
        if v is not None:
            lo = int(v - before[k] * ns)
            hi = j if j is not None else int(v + p.search_after_s * ns)
        elif j is not None:
            lo, hi = int(j - 3 * ns), j
        else:
            lo = prev_lo + int(p.min_action_s * ns)
            hi = lo + int(p.search_after_s * ns)
        if out:
            lo = max(lo, prev_lo + int(p.min_action_s * ns))
        out.append((lo, max(hi, lo + int(0.2 * ns))))
    return out


def _stride_s(contacts: _Contacts | None, p: LabelParameters) -> float:
    """Median same-foot heel-strike interval of the trial (the gait cycle), within bounds."""
    if contacts is None:
        return p.default_stride_s
    ev = contacts.events
    strides: list[float] = []
    for foot in gait.FEET:
        hs = np.sort(ev.loc[(ev["foot"] == foot) & (ev["event"] == "HS"), "t_ns"].to_numpy())
        d = np.diff(hs) / NS_PER_S
        strides.extend(d[(d >= p.gait.stride_min_s) & (d <= p.gait.stride_max_s)].tolist())
    return float(np.median(strides)) if strides else p.default_stride_s


def _is_early(press: int | None, vel: int | None, early_s: float) -> bool:
    """A press before the person could have moved: made at the circuit mark (the VEL change)."""
    return press is not None and vel is not None and press < vel + early_s * NS_PER_S


def _fuse(
    joy: int | None, vel: int | None, joy_delay_ns: float, k: int, p: LabelParameters
) -> tuple[int | None, LabelSource]:
    """JOY/VEL fusion: each shifted by its typical offset, weighted by the inverse variance."""
    ns = NS_PER_S
    est_j = None if joy is None else joy - joy_delay_ns
    est_v = None if vel is None else vel + p.vel_lag_s[k] * ns
    if est_j is not None and est_v is not None:
        wj, wv = 1 / p.joy_delay_sd_s**2, 1 / p.vel_lag_sd_s**2
        return round((wj * est_j + wv * est_v) / (wj + wv)), LabelSource.FUSION
    if est_j is not None:
        return round(est_j), LabelSource.JOY
    if est_v is not None:
        return round(est_v), LabelSource.VEL
    return None, LabelSource.NONE


def labels_at(t_ns: IntArray, change_ns: IntArray, to_labels: IntArray, initial: int) -> IntArray:
    """Label of each time from a list of transitions (in force at or before it).

    Args:
        t_ns: query times.
        change_ns: transition times, sorted.
        to_labels: the label each transition starts.
        initial: the label before the first transition.

    Returns:
        int64 labels.
    """
    idx = np.searchsorted(np.asarray(change_ns, dtype=np.int64), t_ns, side="right") - 1
    lab = np.concatenate(([initial], np.asarray(to_labels, dtype=np.int64)))
    return lab[idx + 1].astype(np.int64)


def _frame_labels(
    t: IntArray,
    trial: SyncedTrial,
    expected: tuple[Action, ...],
    estimates: list[TransitionEstimate],
    match: PressMatch,
    vel: pd.DataFrame,
    vel_classes: IntArray,
    contacts: _Contacts | None,
) -> pd.DataFrame:
    initial = int(expected[0])
    to = np.array([e.to_label for e in estimates], dtype=np.int64)
    final = labels_at(t, np.array([e.final_ns for e in estimates], dtype=np.int64), to, initial)

    # VEL: the class of the reference in force at each frame.
    if len(vel):
        vi = np.searchsorted(vel["t_ns"].to_numpy(np.int64), t, side="right") - 1
        label_vel = np.where(vi >= 0, vel_classes[np.clip(vi, 0, None)], initial)
    else:
        label_vel = np.full(len(t), NO_LABEL)
    label_vel = label_vel.astype(np.int64)

    # JOY: from the matched presses; across a missed press the label is unknown (-1).
    label_joy = _with_gaps(t, [e.joy_ns for e in estimates], to, initial)
    label_xsens = _with_gaps(t, [e.xsens_ns for e in estimates], to, initial)
    if contacts is None:
        label_xsens[:] = NO_LABEL
    else:
        outside = (t < contacts.t_ns[0]) | (t > contacts.t_ns[-1])
        label_xsens[outside] = NO_LABEL
    return pd.DataFrame(
        {
            "frame_index": trial.frames["frame_index"].to_numpy(np.int64),
            "t_ns": t,
            "label_joy": label_joy.astype(np.int8),
            "label_vel": label_vel.astype(np.int8),
            "label_xsens": label_xsens.astype(np.int8),
            "label": final.astype(np.int8),
        }
    )[list(LABELS_COLUMNS)]


def _with_gaps(t: IntArray, times: list[int | None], to: IntArray, initial: int) -> IntArray:
    known = [(tt, int(lab)) for tt, lab in zip(times, to, strict=True) if tt is not None]
    out = labels_at(
        t,
        np.array([k[0] for k in known], dtype=np.int64),
        np.array([k[1] for k in known], dtype=np.int64),
        initial,
    )
    # A missing transition k: between the known transitions around it, the label is unknown.
    for k, tt in enumerate(times):
        if tt is not None:
            continue
        before = [x for x in times[:k] if x is not None]
        after = [x for x in times[k + 1 :] if x is not None]
        lo = before[-1] if before else int(t[0])
        hi = after[0] if after else int(t[-1]) + 1
        out[(t >= lo) & (t < hi)] = NO_LABEL
    return out


def _transition_table(
    estimates: list[TransitionEstimate],
    match: PressMatch,
    expected: tuple[Action, ...],
    vel_changes: pd.DataFrame,
    freezes: list[Freeze] | None = None,
) -> pd.DataFrame:
    rows: list[tuple[str, int, int, int, int, str]] = []
    index = 0
    for e in estimates:
        if e.joy_ns is not None:
            rows.append(
                (
                    "joy",
                    index,
                    e.from_label,
                    e.to_label,
                    e.joy_ns,
                    LabelSource.JOY_EARLY if "joy-early" in e.flags else LabelSource.JOY,
                )
            )
            index += 1
    # VEL: every change of the reference class, in order (not only the expected ones).
    for index, (tt, a, b) in enumerate(
        zip(vel_changes["t_ns"], vel_changes["from_label"], vel_changes["to_label"], strict=True)
    ):
        rows.append(("vel", index, int(a), int(b), int(tt), LabelSource.VEL))
    index = 0
    for e in estimates:
        if e.xsens_ns is not None:
            xsens_rule = e.origin == LabelSource.XSENS_RULE
            origin = LabelSource.XSENS_RULE if xsens_rule else LabelSource.XSENS
            rows.append(("xsens", index, e.from_label, e.to_label, e.xsens_ns, origin))
            index += 1
    for e in estimates:
        rows.append(("final", e.index, e.from_label, e.to_label, e.final_ns, e.origin))
    # A freeze's two transitions follow the expected ones (index 4, 5, ... in time order).
    index = len(estimates)
    for f in freezes or []:
        stop = int(Action.STOP)
        rows.append(("final", index, f.label, stop, f.start_ns, LabelSource.XSENS))
        rows.append(("final", index + 1, stop, f.label, f.end_ns, LabelSource.XSENS))
        index += 2
    frame = pd.DataFrame(rows, columns=list(TRANSITIONS_COLUMNS))
    return frame.astype(
        {
            "stream": "string",
            "index": np.int64,
            "from_label": np.int64,
            "to_label": np.int64,
            "t_ns": np.int64,
            "origin": "string",
        }
    )


def label_trial(synced_trial_dir: Path, params: LabelParameters | None = None) -> TrialLabels:
    """Label one synced trial folder.

    Args:
        synced_trial_dir: e.g. synced/S01/T01.
        params: rule parameters (defaults when None).

    Returns:
        TrialLabels; `.labels` and `.transitions` are the labels.parquet and
        transitions.parquet contents.

    Raises:
        LabellingError: an input file is missing, unreadable or lacks a column.
    """
    return label_synced(read_synced_trial(Path(synced_trial_dir)), params)


def write_labels(trial_dir: Path, labels: TrialLabels) -> None:
    """Write labels.parquet and transitions.parquet into a synced trial folder (atomically).

    Args:
        trial_dir: the synced trial folder.
        labels: from `label_trial`.
    """
    trial_dir = Path(trial_dir)
    subject, trial = trial_dir.parent.name, trial_dir.name
    write_parquet(trial_dir / LABELS_FILE, for_queries(labels.labels, subject, trial))
    write_parquet(trial_dir / TRANSITIONS_FILE, for_queries(labels.transitions, subject, trial))


def label_names(ids: pd.Series) -> pd.Series:
    """Class ids as a categorical of their names (STOP/WALK/TR/TL); -1 (no label) is null."""
    codes = ids.fillna(NO_LABEL).astype("int64").to_numpy()
    codes = np.where((codes >= 0) & (codes < len(CLASS_NAMES)), codes, -1)
    names = pd.Categorical.from_codes(codes, dtype=pd.CategoricalDtype(list(CLASS_NAMES)))
    return pd.Series(names, index=ids.index)


def for_queries(frame: pd.DataFrame, subject: str, trial: str) -> pd.DataFrame:
    """A labels or transitions table as written: `subject`, `trial` first, every label id
    column followed by its name (`label` -> `label_name`, dictionary-encoded in Parquet)."""
    data: dict[str, pd.Series] = {
        "subject": pd.Series([subject] * len(frame), index=frame.index, dtype="string"),
        "trial": pd.Series([trial] * len(frame), index=frame.index, dtype="string"),
    }
    for name in frame.columns:
        data[name] = frame[name]
        if name.startswith("label") or name in ("from_label", "to_label"):
            data[f"{name}_name"] = label_names(frame[name])
    return pd.DataFrame(data, index=frame.index)
