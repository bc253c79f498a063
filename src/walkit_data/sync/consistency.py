"""Consistency checks across a trial's streams: do its bag, its Xsens export and its schedule row
belong together?

Each file of a trial can be plausible on its own and still be another trial's (an MVNX of another
recording of the same length, another robot's odometry retimed as /walker/odom): the clock fit
then aligns what does not belong together, and the labels built on it look fine and are wrong.
The checks compare what sync already holds in memory (no stream is read twice) and refuse a trial
whose streams contradict each other beyond what the walker and a person walking with it can do:

- `odometry`: the walker follows its velocity commands. Its low-level PID regulates the wheels'
  encoder speed, which the odometry reports, to the reference: the mean speed ratio, their
  correlation and the lag of best correlation (a first-order lag of 0.3 s);
- `turn`: the pelvis's yaw against the odometry's heading over the same span; the odometry's turn
  against the schedule's circuit (direction, angle, radius R); without odometry (a folder export
  without the bag), the pelvis's turn against the circuit;
- `walking`: the suit walks while the walker moves and stands while it stands (a person holding
  its handles cannot stand while it drives off, nor walk into its frame while it stands);
- `recording_date` (over the acquisition): the MVNX recording date after the start trigger,
  against the same offset of the subject's other trials (one session, one MVN PC clock): one
  trial seconds or minutes away from the others is another recording, not start-up jitter.

The trial checks run in sync's read pass (before the trial's evidence is pooled), the recording
date check between the passes. A contradiction fails the trial with one line naming the two
files and the numbers; its synced folder is not written and the other trials go on. Each
check's verdict (`pass`, `waived`, `not applicable` and why), evidence and limits go to sync.json
`consistency`. A lab that knows better waives one check for one trial in acquisition.toml:

    [sync.waive."S01/T03"]
    turn = "the participant walked the mirrored circuit (lab book, 14 Nov)"

The reason is carried into sync.json and, as a sync warning, into the QC report. The thresholds
(`LIMITS`) come from the walker's hardware and from gait, none from one recording;
docs/internals.md lists them with their reasoning. Adding a check is one function and one line
in `CHECKS`.
"""

from __future__ import annotations

import math
from collections.abc import Callable, Iterable, Mapping, Sequence
from dataclasses import asdict, dataclass, field
from enum import StrEnum
from pathlib import Path
from typing import TYPE_CHECKING, Any

import numpy as np
import numpy.typing as npt

from walkit_data.config_keys import check_keys, nearest_key
from walkit_data.contracts import NS_PER_MS, NS_PER_S
from walkit_data.formats.json_fields import Fields
from walkit_data.formats.synced import ConsistencyCheck
from walkit_data.sync.clock import DEFAULT_FOLLOW_LAG_S, TrialEvidence
from walkit_data.sync.errors import SyncError

if TYPE_CHECKING:
    from walkit_data.sync.trial import WalkerStreams, XsensStreams

FloatArray = npt.NDArray[np.float64]
IntArray = npt.NDArray[np.int64]
BoolArray = npt.NDArray[np.bool_]


class ConsistencyError(SyncError):
    """A trial's streams contradict each other: they are not one recording of one trial."""


@dataclass(frozen=True)
class Limits:
    """The thresholds of the checks (docs/internals.md: each with its source or reasoning)."""

    # -- odometry against the commands -----------------------------------------------------
    speed_ratio: tuple[float, float] = (0.5, 1.5)  # mean |v_odom| / mean |v_cmd|
    min_correlation: float = 0.5  # of v_odom with v_cmd at the best lag
    lag_s: tuple[float, float] = (-0.25, 1.5)  # the start's lag: causal, within 5 PID constants
    max_lead_s: float = 0.25  # the odometry is never further ahead of its commands (causal)
    # -- turn --------------------------------------------------------------------------------
    pelvis_vs_odometry_deg: float = 60.0  # |pelvis yaw change - odometry heading change|
    odometry_vs_circuit_deg: float = 45.0  # | |odometry turn| - the protocol's turn angle |
    pelvis_vs_circuit_deg: float = 60.0  # the same for the pelvis when there is no odometry
    turning_deg: float = 45.0  # a turn this large has a direction to compare
    radius_ratio: float = 1.4  # the odometry's radius v/w against the circuit's R, either way
    turning_rate_fraction: float = 0.8  # the turn's steady part: |w| above this of its peak
    yaw_window_s: float = 1.0  # medians of the yaw at each end of the compared span
    min_span_s: float = 5.0  # the shortest common span worth comparing
    # -- walking and standing ----------------------------------------------------------------
    walker_moving_mps: float = 0.1  # the walker drives (its slowest turn is ~0.19 m/s)
    walker_still_mps: float = 0.02  # ... and stands, with |w| below walker_still_rad_s
    walker_still_rad_s: float = 0.05
    suit_standing_mps: float = 0.05  # pelvis speed (1 s mean) of a person standing
    suit_walking_mps: float = 0.2  # ... and of a person walking (a slow patient's 0.3 m/s)
    response_s: float = 1.5  # after the walker starts or stops: the person's response and lag
    smoothing_s: float = 1.0  # the pelvis speed's moving mean (about a step)
    standing_while_moving_s: float = 2.0  # longest stand while the walker drives
    walking_while_standing_s: float = 2.0  # longest walk while the walker stands
    # -- recording date ----------------------------------------------------------------------
    recording_date_s: float = 5.0  # |offset - the session's offset|
    session_min_trials: int = 3  # trials of a subject with a date and a trigger, to pool

    def of(self, names: Iterable[str]) -> dict[str, Any]:
        """The named limits as JSON values (sync.json `consistency.<check>.limits`)."""
        values = asdict(self)
        return {name: _json_value(values[name]) for name in names}


LIMITS = Limits()


class Status(StrEnum):
    """What a check made of a trial (a contradiction is either waived or refuses the trial)."""

    PASS = "pass"
    CONTRADICTION = "contradiction"
    WAIVED = "waived"
    NOT_APPLICABLE = "not applicable"


@dataclass(frozen=True)
class Verdict:
    """One check's finding on one trial."""

    check: str
    status: Status
    evidence: dict[str, Any]
    message: str = ""  # the contradiction in one line, or why the check does not apply
    waiver: str | None = None  # the lab's reason, when acquisition.toml waives the check

    def to_json(self) -> dict[str, Any]:
        """sync.json `consistency.<check>` (the limits are added by `section`)."""
        return {
            "status": str(self.status),
            "message": self.message or None,
            "waiver": self.waiver,
            "evidence": {key: _json_value(value) for key, value in self.evidence.items()},
        }


@dataclass(frozen=True)
class TrialStreams:
    """What the trial checks look at, all from sync's read pass (times: seconds from `start`)."""

    trial: str
    walker_name: str  # the files, as messages name them
    xsens_name: str
    schedule: Mapping[str, Any] | None  # the schedule row (circuit, direction, radius_m, ...)
    turn_angle_deg: float  # the protocol's turn
    time_base: str  # what `start` is: the start trigger, the motion fit or the bag's start
    odom_s: FloatArray
    odom_v: FloatArray
    odom_w: FloatArray
    cmd_s: FloatArray
    cmd_v: FloatArray
    xsens_s: FloatArray  # each Xsens frame's time on the walker clock, from `start`
    pelvis_yaw: FloatArray | None  # rad, unwrapped (Xsens world, z up: left is positive)
    pelvis_speed: FloatArray | None  # horizontal, m/s
    xsens_truncated: bool

    @classmethod
    def of(
        cls,
        evidence: TrialEvidence,
        walker: WalkerStreams,
        xsens: XsensStreams,
        schedule: Mapping[str, Any] | None,
        pelvis_velocity: tuple[FloatArray, FloatArray] | None,
        *,
        turn_angle_deg: float,
    ) -> TrialStreams:
        """The checks' view of one trial read by sync (no stream is read again).

        The Xsens frames are placed on the walker clock by the start trigger (the suit starts
        on it, 5-250 ms later), else by the motion fit, else at the bag's start: close enough
        for checks whose limits are seconds and tens of degrees.
        """
        start, time_base = _start(evidence)
        speed = None
        if pelvis_velocity is not None:
            speed = np.hypot(pelvis_velocity[0], pelvis_velocity[1]).astype(np.float64)
        # A sample the bag could not give a number for is no evidence either way.
        odom = np.isfinite(walker.odom_v) & np.isfinite(walker.odom_w)
        cmd = np.isfinite(walker.cmd_v)
        return cls(
            trial=evidence.key,
            walker_name=walker.bag_path.name,
            xsens_name=xsens.path.name,
            schedule=schedule,
            turn_angle_deg=float(turn_angle_deg),
            time_base=time_base,
            odom_s=(walker.odom_t[odom] - start).astype(np.float64) / NS_PER_S,
            odom_v=walker.odom_v[odom],
            odom_w=walker.odom_w[odom],
            cmd_s=(walker.cmd_t[cmd] - start).astype(np.float64) / NS_PER_S,
            cmd_v=walker.cmd_v[cmd],
            xsens_s=np.asarray(xsens.time_s, dtype=np.float64),
            pelvis_yaw=_pelvis_yaw(xsens.channels),
            pelvis_speed=speed,
            xsens_truncated=bool(xsens.truncated),
        )

    @property
    def circuit(self) -> str:
        """The circuit as messages name it."""
        if not self.schedule:
            return "no schedule row"
        return f"circuit {self.schedule.get('circuit') or self.schedule.get('direction') or '?'}"

    @property
    def expected_sign(self) -> int | None:
        """+1 for a left turn, -1 for a right one (yaw counter-clockwise), None: not stated."""
        direction = str((self.schedule or {}).get("direction") or "").lower()
        return {"left": 1, "right": -1}.get(direction)


def _start(evidence: TrialEvidence) -> tuple[int, str]:
    if evidence.trigger_start_ns is not None:
        return evidence.trigger_start_ns, "start trigger"
    motion = evidence.motion
    if motion is not None:
        start = motion.t_ref_ns - motion.s_ref * NS_PER_S + DEFAULT_FOLLOW_LAG_S * NS_PER_S
        return round(start), "motion fit"
    return evidence.bag_start_ns or 0, "bag start"


def _pelvis_yaw(channels: Mapping[str, FloatArray]) -> FloatArray | None:
    names = [f"Pelvis_orientation_q{k}" for k in range(4)]
    if not all(name in channels for name in names):
        return None
    q0, q1, q2, q3 = (np.asarray(channels[name], dtype=np.float64) for name in names)
    yaw = np.arctan2(2.0 * (q0 * q3 + q1 * q2), 1.0 - 2.0 * (q2 * q2 + q3 * q3))
    finite = np.isfinite(yaw)
    if finite.sum() < 2:
        return None
    out = np.full(yaw.size, np.nan)
    out[finite] = np.unwrap(yaw[finite])
    return out


# -- odometry against the commands -------------------------------------------------------------


def check_odometry(s: TrialStreams, limits: Limits = LIMITS) -> Verdict:
    """The walker follows its velocity commands: speed ratio, correlation, lag (PID loop).

    A user may hold the frame for a while (a patient's hesitation): the walker then resumes
    late by the hold, so the odometry is compared with the commands along the path, at equal
    fractions of the distance each covers, rather than at one lag. Over the span both cover:
    the mean speeds' ratio; the lag at 5 % of the path (the start, before any hold: the PID's
    lag alone); how far the odometry ever runs ahead of its commands (it cannot: causality);
    the correlation of the odometry's speed with the speed commanded where the walker is on the
    path at that time (a hold costs only its own seconds).
    """
    name = "odometry"
    if s.odom_s.size < 10 or s.cmd_s.size == 0:
        return _not_applicable(name, f"no odometry or no velocity commands in {s.walker_name}")
    step = 0.05
    grid = np.arange(max(s.odom_s[0], s.cmd_s[0]), s.odom_s[-1], step)
    cmd = np.abs(_hold(s.cmd_s, s.cmd_v, grid))
    odom = np.abs(np.interp(grid, s.odom_s, s.odom_v))
    if np.sum(cmd >= limits.walker_moving_mps) * step < 2.0:
        return _not_applicable(name, f"the velocity commands in {s.walker_name} do not drive")
    odom_mean, cmd_mean = float(np.mean(odom)), float(np.mean(cmd))
    ratio = odom_mean / cmd_mean
    evidence: dict[str, Any] = {
        "span_s": [float(grid[0]), float(grid[-1])],
        "odometry_mean_speed_mps": odom_mean,
        "commanded_mean_speed_mps": cmd_mean,
        "speed_ratio": ratio,
        "correlation": None,
        "lag_s": None,
        "lead_s": None,
        "lag_max_s": None,
        "time_base": s.time_base,
    }
    lo, hi = limits.speed_ratio
    lag_lo, lag_hi = limits.lag_s
    d_cmd, d_odom = _distance(grid, cmd), _distance(grid, odom)
    if d_odom[-1] > 0:
        fractions = np.linspace(0.05, 0.95, 91)
        lags = _reach(grid, d_odom, fractions) - _reach(grid, d_cmd, fractions)
        # the command's speed where the walker is on the path at each time, against its speed
        where = _reach(grid, d_cmd, d_odom / d_odom[-1])
        commanded_there = np.interp(where, grid, cmd)
        evidence["correlation"] = float(_row_correlation(odom, commanded_there[None, :])[0])
        evidence["lag_s"] = float(lags[0])
        evidence["lead_s"] = float(max(0.0, -lags.min()))
        evidence["lag_max_s"] = float(lags.max())
    corr, lag, lead = evidence["correlation"], evidence["lag_s"], evidence["lead_s"]
    if (
        lo <= ratio <= hi
        and corr is not None
        and corr >= limits.min_correlation
        and lag_lo <= lag <= lag_hi
        and lead <= limits.max_lead_s
    ):
        return Verdict(name, Status.PASS, evidence)
    along = (
        "it does not move"
        if corr is None
        else (
            f"correlation {corr:.2f} along the path, it starts {lag:+.2f} s after them and runs "
            f"up to {lead:.2f} s ahead of them"
        )
    )
    message = (
        f"the odometry in {s.walker_name} does not follow its velocity commands: mean speed "
        f"{odom_mean:.2f} m/s against a commanded {cmd_mean:.2f} m/s (ratio {ratio:.2f}), "
        f"{along} (a walker following its commands: ratio {lo:g}-{hi:g}, correlation >= "
        f"{limits.min_correlation:g}, start {lag_lo:g} to {lag_hi:g} s after them, never more "
        f"than {limits.max_lead_s:g} s ahead): another robot's or another trial's odometry?"
    )
    return Verdict(name, Status.CONTRADICTION, evidence, message)


def _distance(grid: FloatArray, speed: FloatArray) -> FloatArray:
    """The distance covered from the grid's start (trapezoid rule)."""
    return np.concatenate([[0.0], np.cumsum(0.5 * (speed[1:] + speed[:-1]) * np.diff(grid))])


def _reach(grid: FloatArray, distance: FloatArray, fractions: FloatArray) -> FloatArray:
    """When a non-decreasing distance first reaches each fraction of its total (interpolated:
    a pause adds no distance, so it drops out)."""
    target = np.asarray(fractions, dtype=np.float64) * distance[-1]
    index = np.clip(np.searchsorted(distance, target, side="left"), 1, grid.size - 1)
    before, after = distance[index - 1], distance[index]
    with np.errstate(invalid="ignore", divide="ignore"):
        weight = np.where(after > before, (target - before) / (after - before), 1.0)
    span = grid[index] - grid[index - 1]
    return np.asarray(grid[index - 1] + np.clip(weight, 0.0, 1.0) * span, dtype=np.float64)


def _hold(times: FloatArray, values: FloatArray, at: FloatArray) -> FloatArray:
    """Zero-order hold; the first value before the first time (a command stands until changed)."""
    index = np.clip(np.searchsorted(times, at, side="right") - 1, 0, times.size - 1)
    return np.asarray(values[index], dtype=np.float64)


def _row_correlation(x: FloatArray, rows: FloatArray) -> FloatArray:
    """Pearson correlation of `x` with each row (0 where either is constant)."""
    dx = x - x.mean()
    dr = rows - rows.mean(axis=1, keepdims=True)
    denominator = np.sqrt((dx * dx).sum() * (dr * dr).sum(axis=1))
    with np.errstate(invalid="ignore", divide="ignore"):
        value = (dr @ dx) / denominator
    return np.asarray(np.where(denominator > 0, value, 0.0), dtype=np.float64)


# -- turn --------------------------------------------------------------------------------------


def check_turn(s: TrialStreams, limits: Limits = LIMITS) -> Verdict:
    """The pelvis turns as the walker turns, and the walker as the schedule's circuit says."""
    name = "turn"
    evidence: dict[str, Any] = {
        "circuit": (s.schedule or {}).get("circuit"),
        "direction": (s.schedule or {}).get("direction"),
        "expected_turn_deg": s.turn_angle_deg if s.expected_sign is not None else None,
        "time_base": s.time_base,
    }
    has_odometry = s.odom_s.size >= 10
    odometry_turn = _odometry_turn(s, limits) if has_odometry else None
    pelvis_turn = _pelvis_turn(s, limits, over_odometry=has_odometry)
    if odometry_turn is None and pelvis_turn is None:
        return _not_applicable(name, "no odometry and no pelvis orientation", evidence)
    messages: list[str] = []
    if pelvis_turn is not None:
        evidence["pelvis_turn_deg"], evidence["pelvis_span_s"] = pelvis_turn[0], pelvis_turn[1]
    if odometry_turn is not None:
        whole, complete, radius = odometry_turn
        evidence.update(odometry_turn_deg=whole, odometry_complete=complete)
        evidence["odometry_radius_m"] = radius
    if pelvis_turn is not None and has_odometry:
        pelvis, span = pelvis_turn
        over_span = _heading_change(s, span, limits)
        evidence["odometry_turn_over_span_deg"] = over_span
        if abs(pelvis - over_span) > limits.pelvis_vs_odometry_deg:
            messages.append(
                f"{s.xsens_name} {_turns(pelvis)} where the odometry in {s.walker_name} "
                f"{_turns(over_span)} ({s.circuit})"
            )
    if odometry_turn is not None:
        messages += _against_circuit(
            s, f"the odometry in {s.walker_name}", *odometry_turn[:2],
            limits.odometry_vs_circuit_deg, limits,
        )  # fmt: skip
        messages += _radius(s, odometry_turn, limits)
    elif pelvis_turn is not None:
        messages += _against_circuit(
            s, s.xsens_name, pelvis_turn[0], not s.xsens_truncated,
            limits.pelvis_vs_circuit_deg, limits,
        )  # fmt: skip
    if messages:
        return Verdict(name, Status.CONTRADICTION, evidence, "; ".join(messages))
    return Verdict(name, Status.PASS, evidence)


def _turns(degrees: float) -> str:
    if abs(degrees) < 10.0:
        return f"does not turn ({degrees:+.0f}°)"
    return f"turns {'left' if degrees > 0 else 'right'} {abs(degrees):.0f}°"


def _odometry_turn(s: TrialStreams, limits: Limits) -> tuple[float, bool, float | None]:
    """The whole odometry's heading change (deg), whether it starts and ends at rest, radius."""
    heading = _heading(s.odom_s, s.odom_w)
    rest = limits.walker_moving_mps
    complete = bool(abs(s.odom_v[0]) < rest and abs(s.odom_v[-1]) < rest)
    radius = None
    peak = float(np.max(np.abs(s.odom_w)))
    if peak > limits.walker_still_rad_s:
        # The steady part of the turn (v = w R there): the PID's ramps in and out skew v / w.
        turning = np.abs(s.odom_w) >= limits.turning_rate_fraction * peak
        radius = float(np.median(np.abs(s.odom_v[turning]) / np.abs(s.odom_w[turning])))
    return float(np.degrees(heading[-1] - heading[0])), complete, radius


def _heading(times_s: FloatArray, w: FloatArray) -> FloatArray:
    steps = 0.5 * (w[1:] + w[:-1]) * np.diff(times_s)
    return np.concatenate([[0.0], np.cumsum(steps)])


def _windows(
    xs: FloatArray, span: tuple[float, float], width: float
) -> tuple[BoolArray, BoolArray]:
    lo, hi = span
    return (xs >= lo) & (xs <= lo + width), (xs >= hi - width) & (xs <= hi)


def _pelvis_turn(
    s: TrialStreams, limits: Limits, *, over_odometry: bool
) -> tuple[float, tuple[float, float]] | None:
    """The pelvis's yaw change (deg) between the ends of the span it shares with the odometry."""
    yaw = s.pelvis_yaw
    if yaw is None:
        return None
    finite = np.isfinite(yaw)
    xs = s.xsens_s[finite]
    if xs.size < 2:
        return None
    lo, hi = float(xs[0]), float(xs[-1])
    if over_odometry:
        lo, hi = max(lo, float(s.odom_s[0])), min(hi, float(s.odom_s[-1]))
    if hi - lo < limits.min_span_s:
        return None
    first, last = _windows(xs, (lo, hi), limits.yaw_window_s)
    if not (first.any() and last.any()):
        return None
    values = yaw[finite]
    change = float(np.degrees(np.median(values[last]) - np.median(values[first])))
    return change, (lo, hi)


def _heading_change(s: TrialStreams, span: tuple[float, float], limits: Limits) -> float:
    """The odometry's heading change between the same end windows as the pelvis's."""
    heading = _heading(s.odom_s, s.odom_w)
    yaw = s.pelvis_yaw
    xs = s.xsens_s if yaw is None else s.xsens_s[np.isfinite(yaw)]
    first, last = _windows(xs, span, limits.yaw_window_s)
    at = np.interp(xs, s.odom_s, heading)
    return float(np.degrees(np.median(at[last]) - np.median(at[first])))


def _against_circuit(
    s: TrialStreams, what: str, turn: float, complete: bool, tolerance: float, limits: Limits
) -> list[str]:
    sign = s.expected_sign
    if sign is None:
        return []
    angle = s.turn_angle_deg
    expected = f"{s.circuit} turns {'left' if sign > 0 else 'right'} {angle:.0f}°"
    if abs(turn) >= limits.turning_deg and np.sign(turn) != sign:
        return [f"{what} {_turns(turn)} where {expected}"]
    if complete and abs(abs(turn) - angle) > tolerance:
        return [f"{what} {_turns(turn)} where {expected}"]
    return []


def _radius(
    s: TrialStreams, odometry_turn: tuple[float, bool, float | None], limits: Limits
) -> list[str]:
    turn, _, radius = odometry_turn
    wanted = (s.schedule or {}).get("radius_m")
    if radius is None or wanted is None or abs(turn) < limits.turning_deg:
        return []
    try:
        wanted_m = float(wanted)
    except (TypeError, ValueError):
        return []
    if wanted_m <= 0 or 1.0 / limits.radius_ratio <= radius / wanted_m <= limits.radius_ratio:
        return []
    return [
        f"the odometry in {s.walker_name} turns on a radius of {radius:.2f} m where {s.circuit} "
        f"has R = {wanted_m:g} m"
    ]


# -- walking and standing ----------------------------------------------------------------------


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


# -- recording date (acquisition scope) --------------------------------------------------------


def check_recording_dates(
    evidences: Sequence[TrialEvidence], limits: Limits = LIMITS
) -> dict[str, Verdict]:
    """Each trial's recording date after its start trigger against its session's (subject's).

    The MVNX `recDateMSecsSinceEpoch` is the MVN PC's clock at the recording's start. Over one
    session that clock's offset from the walker's is one constant, plus the software's
    start-up (milliseconds) and the PC clock's drift (under a second over hours). A trial whose
    offset lies seconds or minutes from the session's holds another recording: recordings of
    one session do not overlap, so another trial's starts at least one trial length away.
    The session's offset is the median over the subject's trials within the limit of their
    median; without a majority there, the dates do not share a clock and nothing is judged.

    Args:
        evidences: every trial's evidence (read pass).
        limits: the thresholds.

    Returns:
        Trial key -> its verdict, for every trial given.
    """
    name = "recording_date"
    offsets: dict[str, dict[str, float]] = {}
    verdicts: dict[str, Verdict] = {}
    for e in evidences:
        if e.rec_date_ms is None or e.trigger_start_ns is None:
            reason = "no start trigger"
            if e.rec_date_ms is None:
                reason = "no recording date (recDateMSecsSinceEpoch) in the export"
            verdicts[e.key] = _not_applicable(name, reason)
            continue
        offset_ns = e.rec_date_ms * NS_PER_MS + NS_PER_MS // 2 - e.trigger_start_ns
        offsets.setdefault(e.subject, {})[e.key] = offset_ns / NS_PER_S
    by_key = {e.key: e for e in evidences}
    for subject, trials in offsets.items():
        count = len(trials)
        values = np.asarray(list(trials.values()))
        median = float(np.median(values))
        inliers = [v for v in values if abs(v - median) <= limits.recording_date_s]
        base = {"offset_s": None, "session_offset_s": None, "session_trials": count}
        if count < limits.session_min_trials:
            reason = (
                f"{count} trial{'s' if count != 1 else ''} of {subject} with a recording date "
                f"and a start trigger: too few (< {limits.session_min_trials}) to pool"
            )
            for key, value in trials.items():
                verdicts[key] = _not_applicable(name, reason, {**base, "offset_s": value})
            continue
        if len(inliers) * 2 <= count:
            reason = (
                f"the recording dates of {subject} scatter ({len(inliers)} of {count} within "
                f"{limits.recording_date_s:g} s of their median): they share no clock to judge by"
            )
            for key, value in trials.items():
                verdicts[key] = _not_applicable(name, reason, {**base, "offset_s": value})
            continue
        session = float(np.median(inliers))
        for key, value in trials.items():
            deviation = value - session
            evidence = {
                "offset_s": value,
                "session_offset_s": session,
                "deviation_s": deviation,
                "session_trials": len(inliers),
            }
            if abs(deviation) <= limits.recording_date_s:
                verdicts[key] = Verdict(name, Status.PASS, evidence)
                continue
            e = by_key[key]
            message = (
                f"{_name(e.xsens_file)} starts {value:+.3f} s from the start trigger in "
                f"{_name(e.walker_file)} by its recording date, the other {len(inliers)} trials "
                f"of {subject} {session:+.3f} s: {_duration(deviation)} off the session's MVN "
                f"clock (limit +-{limits.recording_date_s:g} s), another recording, not jitter"
            )
            verdicts[key] = Verdict(name, Status.CONTRADICTION, evidence, message)
    return verdicts


def _name(path: str | None) -> str:
    return Path(path).name if path else "the Xsens recording"


def _duration(seconds: float) -> str:
    value = abs(seconds)
    if value >= 120:
        return f"{value / 60:.1f} min"
    return f"{value:.1f} s"


# -- the registry ------------------------------------------------------------------------------


class Scope(StrEnum):
    """What a check looks at: one trial's streams, or every trial's evidence."""

    TRIAL = "trial"
    ACQUISITION = "acquisition"


@dataclass(frozen=True)
class Check:
    """One registered check: its name (sync.json, acquisition.toml waivers), scope, limits."""

    name: str
    scope: Scope
    summary: str
    limits: tuple[str, ...]
    func: Callable[[TrialStreams, Limits], Verdict] | None = None  # trial checks


CHECKS: tuple[Check, ...] = (
    Check(
        "odometry", Scope.TRIAL, "the odometry follows the velocity commands",
        ("speed_ratio", "min_correlation", "lag_s", "max_lead_s", "walker_moving_mps"),
        check_odometry,
    ),
    Check(
        "turn", Scope.TRIAL, "the pelvis turns as the odometry, the odometry as the circuit",
        ("pelvis_vs_odometry_deg", "odometry_vs_circuit_deg", "pelvis_vs_circuit_deg",
         "turning_deg", "radius_ratio", "turning_rate_fraction", "yaw_window_s", "min_span_s"),
        check_turn,
    ),
    Check(
        "walking", Scope.TRIAL, "the suit walks while the walker drives and stands while it stands",
        ("walker_moving_mps", "walker_still_mps", "walker_still_rad_s", "suit_standing_mps",
         "suit_walking_mps", "response_s", "smoothing_s", "standing_while_moving_s",
         "walking_while_standing_s"),
        check_walking,
    ),
    Check(
        "recording_date", Scope.ACQUISITION,
        "the recording date after the trigger agrees with the session's",
        ("recording_date_s", "session_min_trials"),
    ),
)  # fmt: skip
CHECK_NAMES: tuple[str, ...] = tuple(check.name for check in CHECKS)
_BY_NAME = {check.name: check for check in CHECKS}


def _not_applicable(name: str, reason: str, evidence: dict[str, Any] | None = None) -> Verdict:
    return Verdict(name, Status.NOT_APPLICABLE, dict(evidence or {}), reason)


def settle(verdict: Verdict, waivers: Mapping[str, str]) -> Verdict:
    """The verdict with the lab's waiver applied: a waived contradiction lets the trial through."""
    reason = waivers.get(verdict.check)
    if reason is None:
        return verdict
    status = Status.WAIVED if verdict.status is Status.CONTRADICTION else verdict.status
    return Verdict(verdict.check, status, verdict.evidence, verdict.message, reason)


def refusal(verdicts: Iterable[Verdict], trial: str) -> str | None:
    """The one line that refuses the trial (its first contradiction), None when none is left."""
    contradictions = [v for v in verdicts if v.status is Status.CONTRADICTION]
    if not contradictions:
        return None
    first = contradictions[0]
    also = ""
    if len(contradictions) > 1:
        others = ", ".join(v.check for v in contradictions[1:])
        also = f"; {others} also disagree{'s' if len(contradictions) == 2 else ''}"
    hint = f'if the lab knows better: acquisition.toml [sync.waive."{trial}"] {first.check} = "why"'
    return f"{first.message} ({hint}{also})"


def check_trial(
    streams: TrialStreams, waivers: Mapping[str, str], *, where: Path | str | None = None
) -> list[dict[str, Any]]:
    """Run every trial check of the registry on one trial (sync's read pass).

    Args:
        streams: the trial's streams.
        waivers: check name -> the lab's reason, for this trial.
        where: the raw trial, for the error.

    Returns:
        Each check's verdict as JSON, in registry order (the trial cache keeps them).

    Raises:
        ConsistencyError: a contradiction the lab did not waive.
    """
    verdicts = [
        settle(check.func(streams, LIMITS), waivers) for check in CHECKS if check.func is not None
    ]
    reason = refusal(verdicts, streams.trial)
    if reason is not None:
        raise ConsistencyError(reason, path=where, trial=streams.trial)
    return [{"check": v.check, **v.to_json()} for v in verdicts]


def section(
    trial_verdicts: Sequence[Mapping[str, Any]], recording_date: Mapping[str, Any] | None
) -> dict[str, ConsistencyCheck]:
    """sync.json `consistency`: check name -> status, message, waiver, evidence, limits.

    Args:
        trial_verdicts: `check_trial`'s output (from the trial cache).
        recording_date: the recording date check's verdict as JSON, None when it did not run.
    """
    records = {str(v["check"]): {k: val for k, val in v.items() if k != "check"}
               for v in trial_verdicts}  # fmt: skip
    if recording_date is not None:
        records["recording_date"] = dict(recording_date)
    out: dict[str, ConsistencyCheck] = {}
    for name in CHECK_NAMES:
        if name in records:
            found = {**records[name], "limits": LIMITS.of(_BY_NAME[name].limits)}
            out[name] = ConsistencyCheck.read(Fields(found, where=f"consistency.{name}."))
    return out


def waiver_warnings(consistency: Mapping[str, ConsistencyCheck]) -> list[str]:
    """A warning per waived contradiction (the QC report shows sync's warnings)."""
    return [
        f"consistency check {name} waived by acquisition.toml [sync.waive]: {record.waiver} "
        f"(it found: {record.message})"
        for name, record in consistency.items()
        if record.status == Status.WAIVED
    ]


# -- waivers (acquisition.toml [sync.waive]) ---------------------------------------------------


@dataclass(frozen=True)
class Waivers:
    """acquisition.toml `[sync.waive]`: trial -> check -> the lab's reason."""

    by_trial: Mapping[str, Mapping[str, str]] = field(default_factory=dict)

    @classmethod
    def from_sync_table(cls, table: Mapping[str, Any], *, path: Path | str) -> Waivers:
        """Read the `[sync]` table of acquisition.toml.

        Raises:
            SyncError: an unknown key, a check nobody runs (named with the nearest), or a reason
                that is not a non-empty string.
        """
        check_keys(table, ("waive",), "[sync]", path=path, error=SyncError)
        waive = table.get("waive", {})
        if not isinstance(waive, Mapping):
            raise SyncError("[sync.waive] must be a table of trials", path=path)
        by_trial: dict[str, dict[str, str]] = {}
        for trial, checks in waive.items():
            where = f'[sync.waive."{trial}"]'
            if not isinstance(checks, Mapping):
                raise SyncError(
                    f'{where} must be a table: check = "reason" (checks: {", ".join(CHECK_NAMES)})',
                    path=path,
                )
            check_keys(checks, CHECK_NAMES, where, path=path, error=SyncError)
            for check, reason in checks.items():
                if not isinstance(reason, str) or not reason.strip():
                    raise SyncError(
                        f"{where} {check}: the reason must be a non-empty string (it goes into "
                        "sync.json and the QC report)",
                        path=path,
                    )
            by_trial[str(trial)] = {str(k): str(v).strip() for k, v in checks.items()}
        return cls(by_trial)

    def for_trial(self, key: str, source_key: str | None = None) -> dict[str, str]:
        """The waivers of one trial, named canonically (S01/T01) or as raw/ names it."""
        out: dict[str, str] = {}
        for name in (source_key, key):
            if name is not None:
                out.update(self.by_trial.get(name, {}))
        return out

    def check_trials(self, known: Mapping[str, str], *, path: Path | str) -> None:
        """Refuse a waiver of a trial the acquisition does not hold.

        Args:
            known: every trial name (canonical and as raw/ names it) -> its canonical key.
            path: acquisition.toml, for the error.

        Raises:
            SyncError: naming the trial and the nearest trial there is.
        """
        for trial in self.by_trial:
            if trial in known:
                continue
            nearest = nearest_key(trial, known)
            hint = f"did you mean {nearest!r}?" if nearest else "name it S01/T01"
            raise SyncError(
                f"[sync.waive] names the trial {trial!r}, which the acquisition does not hold "
                f"({hint})",
                path=path,
            )


def _json_value(value: Any) -> Any:
    """A JSON value that compares equal after a round trip (no NaN, no tuple, no numpy)."""
    if isinstance(value, tuple | list):
        return [_json_value(v) for v in value]
    if isinstance(value, np.generic):
        value = value.item()
    if isinstance(value, float):
        return round(value, 6) if math.isfinite(value) else None
    return value
