"""The consistency checks' model: their limits, a verdict, and the trial streams they look at."""

from __future__ import annotations

import math
from collections.abc import Iterable, Mapping
from dataclasses import asdict, dataclass
from enum import StrEnum
from typing import TYPE_CHECKING, Any

import numpy as np
import numpy.typing as npt

from walkit_data.contracts import NS_PER_S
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


def _not_applicable(name: str, reason: str, evidence: dict[str, Any] | None = None) -> Verdict:
    return Verdict(name, Status.NOT_APPLICABLE, dict(evidence or {}), reason)


def _json_value(value: Any) -> Any:
    """A JSON value that compares equal after a round trip (no NaN, no tuple, no numpy)."""
    if isinstance(value, tuple | list):
        return [_json_value(v) for v in value]
    if isinstance(value, np.generic):
        value = value.item()
    if isinstance(value, float):
        return round(value, 6) if math.isfinite(value) else None
    return value
