"""The walker's automatic trajectory mode: reference v(t), w(t), wheel velocities, PID response.

Mirrors the WALKit C++ ROS node (dissertation 3.2.6). For one circuit and gait speed the reference
is: stand, accelerate (max linear acceleration) to the speed, walk the first straight, a quarter
circle about an instantaneous centre of curvature (ICC), the second straight, decelerate, stand.

Turn geometry. In the turn the walker rotates about the ICC at the circuit radius R, so
v = |w| R. |w| is the walking speed over R, capped at `max_angular_velocity_rad_s` (turns stay
walkable and long enough to label); when the cap binds, v is lower in the turn than on the
straights, and the walker slows down (max linear acceleration) on the straight before the turn
and speeds up again after it. Right turns have negative w (ROS convention).

The reference curvature changes in one step at the turn's entry and exit (v stays continuous, w
jumps to v/R), so every reference sample of the turn holds |v/w| = R exactly and the VEL label
changes at one instant. The angular-acceleration limit is the low-level controller's: the wheels
follow the reference through a rate limiter (max linear / angular acceleration) and a first-order
lag (the PID response, `velocity_time_constant_s`). That actual motion is integrated into the pose;
the measured velocities (encoders) add small noise to it.

Wheel velocities are eq. 3.1: [V_left, V_right] = [[1, -l/2], [1, l/2]] [v, w], which in a left
turn reads [w (R - l/2), w (R + l/2)] (eq. 3.2).

Times are float seconds of plan time: 0 is the start of the trajectory (the hardware trigger).
"""

from __future__ import annotations

import dataclasses
import math
from dataclasses import dataclass

import numpy as np
import numpy.typing as npt
import pandas as pd
from scipy.signal import lfilter

from walkit_data.contracts import Action
from walkit_data.errors import WalkitError
from walkit_data.protocols import Protocol, TrialSpec

FloatArray = npt.NDArray[np.float64]

# Encoder noise of the measured velocities (odometry), white per sample.
ENCODER_NOISE_V_MPS = 0.004
ENCODER_NOISE_W_RAD_S = 0.008


class PlannerError(WalkitError):
    """A circuit or speed the automatic trajectory mode cannot drive."""


@dataclass(frozen=True)
class PlanPhase:
    """One phase of the reference, in plan seconds (a phase may have zero length)."""

    name: str
    start_s: float
    end_s: float


@dataclass(frozen=True)
class TrajectoryPlan:
    """The automatic trajectory mode's reference and the walker's response, sampled uniformly.

    Arrays have one row per sample of `times`. `pose_ref` integrates the reference, `pose` the
    actual (rate-limited, lagged) motion; both are (N, 3): x, y (m, x forward at the start, y to
    the left) and heading (rad, CCW). `v_act`/`w_act` are the actual velocities, `v_meas`/`w_meas`
    the encoders' view of them (plus noise when an rng was given).
    """

    circuit: str
    direction: str
    radius_m: float
    speed_mps: float
    wheel_separation_m: float
    turn_speed_mps: float  # v in the turn (= |w| R)
    turn_rate_rad_s: float  # signed w in the turn
    rate_hz: float
    times: FloatArray
    v_ref: FloatArray
    w_ref: FloatArray
    wheel_left: FloatArray
    wheel_right: FloatArray
    v_act: FloatArray
    w_act: FloatArray
    v_meas: FloatArray
    w_meas: FloatArray
    pose_ref: FloatArray
    pose: FloatArray
    icc_xy: tuple[float, float]  # centre of the reference turn (world frame)
    phases: tuple[PlanPhase, ...]
    vel_changes: tuple[tuple[float, int], ...]  # (plan time s, new VEL label), 4 transitions

    def phase(self, name: str) -> PlanPhase:
        """The phase called `name`.

        Raises:
            KeyError: no phase has that name.
        """
        for phase in self.phases:
            if phase.name == name:
                return phase
        raise KeyError(name)

    @property
    def end_s(self) -> float:
        """End of the trajectory (end of the final standing phase)."""
        return self.phases[-1].end_s

    @property
    def turn_duration_s(self) -> float:
        """Duration of the turn in the reference."""
        turn = self.phase("turn")
        return turn.end_s - turn.start_s


@dataclass(frozen=True)
class _Straight:
    """Velocity knots of one straight: times from its start, speeds at those times."""

    times: tuple[float, ...]
    speeds: tuple[float, ...]
    names: tuple[str, ...]  # the phase of each interval between knots


def wheel_velocities(
    v: FloatArray, w: FloatArray, wheel_separation_m: float
) -> tuple[FloatArray, FloatArray]:
    """Eq. 3.1: the wheel velocities that realise (v, w) on a differential drive.

    Args:
        v: linear velocity (m/s).
        w: angular velocity (rad/s, CCW positive).
        wheel_separation_m: distance l between the wheels.

    Returns:
        (V_left, V_right) in m/s.
    """
    half = wheel_separation_m / 2.0
    return v - half * w, v + half * w


def turn_velocities(protocol: Protocol, radius_m: float, speed_mps: float) -> tuple[float, float]:
    """Linear speed and |w| of the turn: |w| = speed / R capped at the walker's limit, v = |w| R.

    Args:
        protocol: gives the walker's max angular velocity.
        radius_m: the circuit's radius.
        speed_mps: the trial's gait speed.

    Returns:
        (v_turn, |w_turn|).
    """
    rate = min(speed_mps / radius_m, protocol.walker.max_angular_velocity_rad_s)
    return rate * radius_m, rate


def _straight(
    distance: float, v_start: float, v_end: float, v_cruise: float, accel: float, label: str
) -> _Straight:
    """Trapezoidal (or triangular) speed profile covering `distance` exactly."""
    d_up = (v_cruise**2 - v_start**2) / (2 * accel)
    d_down = (v_cruise**2 - v_end**2) / (2 * accel)
    if d_up + d_down <= distance:
        t_up = (v_cruise - v_start) / accel
        t_cruise = (distance - d_up - d_down) / v_cruise
        t_down = (v_cruise - v_end) / accel
        return _Straight(
            times=(0.0, t_up, t_up + t_cruise, t_up + t_cruise + t_down),
            speeds=(v_start, v_cruise, v_cruise, v_end),
            names=(f"speed_up_{label}", f"walk_{label}", f"slow_down_{label}"),
        )
    peak = math.sqrt((2 * accel * distance + v_start**2 + v_end**2) / 2)
    if peak < max(v_start, v_end) - 1e-12:
        raise PlannerError(
            f"a {distance:g} m straight is too short to change speed from {v_start:g} to "
            f"{v_end:g} m/s at {accel:g} m/s²"
        )
    t_up = (peak - v_start) / accel
    t_down = (peak - v_end) / accel
    return _Straight(
        times=(0.0, t_up, t_up, t_up + t_down),
        speeds=(v_start, peak, peak, v_end),
        names=(f"speed_up_{label}", f"walk_{label}", f"slow_down_{label}"),
    )


def _rename(name: str) -> str:
    # Readable phase names: the first straight speeds up from rest, the second slows to rest.
    return {
        "speed_up_before": "accelerate",
        "walk_before": "walk_before",
        "slow_down_before": "slow_for_turn",
        "speed_up_after": "speed_up",
        "walk_after": "walk_after",
        "slow_down_after": "decelerate",
    }[name]


def plan_trajectory(
    protocol: Protocol,
    spec: TrialSpec,
    *,
    rate_hz: float = 240.0,
    lead_s: float = 0.0,
    tail_s: float = 0.0,
    rng: np.random.Generator | None = None,
) -> TrajectoryPlan:
    """The automatic trajectory mode's plan for one trial, sampled at `rate_hz`.

    Args:
        protocol: phases and walker limits.
        spec: the trial (direction, radius, speed).
        rate_hz: sample rate of the arrays.
        lead_s: seconds sampled before the trajectory starts (walker at rest).
        tail_s: seconds sampled after the trajectory ends (walker at rest).
        rng: draws the encoder noise of the measured velocities; None for noise-free.

    Returns:
        The plan, samples at times -lead_s + k / rate_hz up to end + tail_s.

    Raises:
        PlannerError: non-positive speed or radius, unknown direction, or a straight too short
            for the acceleration limit.
    """
    if spec.speed_mps <= 0 or not math.isfinite(spec.speed_mps):
        raise PlannerError(f"speed must be positive, got {spec.speed_mps!r}", trial=spec.trial)
    if spec.radius_m <= 0:
        raise PlannerError(f"radius must be positive, got {spec.radius_m!r}", trial=spec.trial)
    if spec.direction not in ("right", "left"):
        raise PlannerError(f"unknown direction {spec.direction!r}", trial=spec.trial)
    walker = protocol.walker
    v_walk = spec.speed_mps
    v_turn, rate_turn = turn_velocities(protocol, spec.radius_m, v_walk)
    sign = -1.0 if spec.direction == "right" else 1.0
    w_turn = sign * rate_turn
    turn_duration = math.radians(protocol.phases.turn_angle_deg) / rate_turn
    knot_t, knot_v, phases = _reference_knots(protocol, v_walk, v_turn, turn_duration)

    turn = next(phase for phase in phases if phase.name == "turn")
    t_move = phases[0].end_s
    t_stop = phases[-1].start_s
    end = phases[-1].end_s

    count = math.floor((lead_s + end + tail_s) * rate_hz + 1e-9) + 1
    times = -lead_s + np.arange(count, dtype=np.float64) / rate_hz
    v_ref = np.interp(times, np.asarray(knot_t), np.asarray(knot_v))
    in_turn = (times >= turn.start_s) & (times < turn.end_s)
    w_ref = np.where(in_turn, w_turn, 0.0)
    wheel_left, wheel_right = wheel_velocities(v_ref, w_ref, walker.wheel_separation_m)

    # Low-level response: the reference through a rate limiter, then the first-order PID lag.
    ramp = rate_turn / walker.max_angular_acceleration_rad_s2
    if 2 * ramp > turn_duration:
        raise PlannerError(
            f"the turn ({turn_duration:.2f} s) is shorter than the angular ramps it needs",
            trial=spec.trial,
        )
    w_cmd = np.interp(
        times,
        np.array([turn.start_s, turn.start_s + ramp, turn.end_s, turn.end_s + ramp]),
        np.array([0.0, w_turn, w_turn, 0.0]),
    )
    v_act = _first_order_lag(v_ref, walker.velocity_time_constant_s, rate_hz)
    w_act = _first_order_lag(w_cmd, walker.velocity_time_constant_s, rate_hz)
    v_meas, w_meas = _encoders(v_act, w_act, rng)

    turn_label = Action.TR if spec.direction == "right" else Action.TL
    return TrajectoryPlan(
        circuit=spec.circuit,
        direction=spec.direction,
        radius_m=spec.radius_m,
        speed_mps=v_walk,
        wheel_separation_m=walker.wheel_separation_m,
        turn_speed_mps=v_turn,
        turn_rate_rad_s=w_turn,
        rate_hz=rate_hz,
        times=times,
        v_ref=v_ref,
        w_ref=w_ref,
        wheel_left=wheel_left,
        wheel_right=wheel_right,
        v_act=v_act,
        w_act=w_act,
        v_meas=v_meas,
        w_meas=w_meas,
        pose_ref=integrate_pose(v_ref, w_ref, rate_hz),
        pose=integrate_pose(v_act, w_act, rate_hz),
        # The first straight runs along +x from the origin, so the turn starts at
        # (walk_before, 0) facing +x and its ICC lies R to the turn's side (exact, not sampled).
        icc_xy=(protocol.phases.walk_before_m, sign * spec.radius_m),
        phases=tuple(phases),
        vel_changes=(
            (t_move, int(Action.WALK)),
            (turn.start_s, int(turn_label)),
            (turn.end_s, int(Action.WALK)),
            (t_stop, int(Action.STOP)),
        ),
    )


def _reference_knots(
    protocol: Protocol, v_walk: float, v_turn: float, turn_duration: float
) -> tuple[list[float], list[float], list[PlanPhase]]:
    """Reference speed knots (continuous, piecewise linear) and the phases between them."""
    phases_spec = protocol.phases
    accel = protocol.walker.max_linear_acceleration_mps2
    knot_t: list[float] = [0.0]
    knot_v: list[float] = [0.0]
    phases: list[PlanPhase] = []

    def add_phase(name: str, duration: float, v_end: float) -> None:
        start = knot_t[-1]
        knot_t.append(start + duration)
        knot_v.append(v_end)
        phases.append(PlanPhase(name, start, start + duration))

    add_phase("stand_before", phases_spec.standing_before_s, 0.0)
    before = _straight(phases_spec.walk_before_m, 0.0, v_turn, v_walk, accel, "before")
    for index, name in enumerate(before.names):
        add_phase(
            _rename(name), before.times[index + 1] - before.times[index], before.speeds[index + 1]
        )
    add_phase("turn", turn_duration, v_turn)
    after = _straight(phases_spec.walk_after_m, v_turn, 0.0, v_walk, accel, "after")
    for index, name in enumerate(after.names):
        add_phase(
            _rename(name), after.times[index + 1] - after.times[index], after.speeds[index + 1]
        )
    add_phase("stand_after", phases_spec.standing_after_s, 0.0)
    return knot_t, knot_v, phases


def _encoders(
    v_act: FloatArray, w_act: FloatArray, rng: np.random.Generator | None
) -> tuple[FloatArray, FloatArray]:
    """The encoders' view of the actual velocities (noise only while the walker moves)."""
    if rng is None:
        return v_act.copy(), w_act.copy()
    count = len(v_act)
    # A wheel at rest gives no encoder ticks: the noise only shows while the walker moves.
    rolling = (np.abs(v_act) > 1e-3) | (np.abs(w_act) > 1e-3)
    v_meas = v_act + rolling * rng.normal(0.0, ENCODER_NOISE_V_MPS, count)
    w_meas = w_act + rolling * rng.normal(0.0, ENCODER_NOISE_W_RAD_S, count)
    return v_meas, w_meas


HOLD_RAMP_S = 0.4  # the user brakes the walker to a stand, and lets it go, in this long


def hold_motion(plan: TrajectoryPlan, start_s: float, duration_s: float) -> TrajectoryPlan:
    """The plan with the walker held still by its user for `duration_s` from `start_s`.

    The user hesitates and holds the frame: the motors' speed loop cannot keep the reference, so
    the actual motion pauses (ramping down and up in HOLD_RAMP_S) and then resumes where it
    stopped, late by the hold; the reference (VEL) keeps its own schedule.

    Args:
        plan: a plan from `plan_trajectory`.
        start_s: when the braking starts (plan seconds).
        duration_s: how long the walker stands still.

    Returns:
        A plan with the actual and measured motion and the pose retimed.
    """
    times = plan.times
    ramp = HOLD_RAMP_S
    x = np.clip((times - start_s) / ramp, 0.0, 1.0) - np.clip(
        (times - start_s - ramp - duration_s) / ramp, 0.0, 1.0
    )
    progress_rate = 1.0 - 0.5 * (1.0 - np.cos(np.pi * x))  # 1 walking, 0 held
    tau = times[0] + np.concatenate(
        [[0.0], np.cumsum(0.5 * (progress_rate[1:] + progress_rate[:-1]) / plan.rate_hz)]
    )

    def retime(values: FloatArray) -> FloatArray:
        return np.asarray(np.interp(tau, times, values), dtype=np.float64)

    pose = np.column_stack([retime(plan.pose[:, j]) for j in range(3)])
    return dataclasses.replace(
        plan,
        v_act=retime(plan.v_act) * progress_rate,
        w_act=retime(plan.w_act) * progress_rate,
        v_meas=retime(plan.v_meas) * progress_rate,
        w_meas=retime(plan.w_meas) * progress_rate,
        pose=pose,
    )


def _first_order_lag(signal: FloatArray, time_constant_s: float, rate_hz: float) -> FloatArray:
    """First-order lag y' = (u - y) / tau, exact for a piecewise-constant input, y(0) = u(0)."""
    if time_constant_s <= 0:
        return signal.copy()
    alpha = 1.0 - math.exp(-1.0 / (rate_hz * time_constant_s))
    filtered, _ = lfilter([alpha], [1.0, alpha - 1.0], signal, zi=[(1.0 - alpha) * signal[0]])
    return np.asarray(filtered, dtype=np.float64)


def integrate_pose(v: FloatArray, w: FloatArray, rate_hz: float) -> FloatArray:
    """Integrate unicycle velocities into (x, y, heading), starting at the origin facing +x.

    Args:
        v: linear velocity per sample (m/s).
        w: angular velocity per sample (rad/s).
        rate_hz: sample rate.

    Returns:
        (N, 3) array of x, y, heading (trapezoidal in heading, midpoint heading per step).
    """
    dt = 1.0 / rate_hz
    w_mid = 0.5 * (w[1:] + w[:-1])
    heading = np.concatenate([[0.0], np.cumsum(w_mid * dt)])
    v_mid = 0.5 * (v[1:] + v[:-1])
    h_mid = 0.5 * (heading[1:] + heading[:-1])
    x = np.concatenate([[0.0], np.cumsum(v_mid * np.cos(h_mid) * dt)])
    y = np.concatenate([[0.0], np.cumsum(v_mid * np.sin(h_mid) * dt)])
    return np.column_stack([x, y, heading])


def plan_to_frame(plan: TrajectoryPlan) -> pd.DataFrame:
    """The plan as a table (one row per sample) for plan.csv.

    Args:
        plan: a trajectory plan.

    Returns:
        Columns t_s, phase, v_ref, w_ref, wheel_left, wheel_right, v_meas, w_meas, x_ref, y_ref,
        heading_ref, x, y, heading.
    """
    names = np.array([phase.name for phase in plan.phases] + ["stand_after"], dtype=object)
    starts = np.array([phase.start_s for phase in plan.phases])
    index = np.clip(np.searchsorted(starts, plan.times, side="right") - 1, 0, len(starts) - 1)
    phase = names[index]
    phase[plan.times < 0] = "stand_before"
    phase[plan.times >= plan.end_s] = "stand_after"
    return pd.DataFrame(
        {
            "t_s": plan.times,
            "phase": phase,
            "v_ref": plan.v_ref,
            "w_ref": plan.w_ref,
            "wheel_left": plan.wheel_left,
            "wheel_right": plan.wheel_right,
            "v_meas": plan.v_meas,
            "w_meas": plan.w_meas,
            "x_ref": plan.pose_ref[:, 0],
            "y_ref": plan.pose_ref[:, 1],
            "heading_ref": plan.pose_ref[:, 2],
            "x": plan.pose[:, 0],
            "y": plan.pose[:, 1],
            "heading": plan.pose[:, 2],
        }
    )
