"""When and where each foot steps: the pelvis's path behind the walker, the heel strikes, the
turn's strikes, each step's toe off, heel-off and foot flat, the placements, a step back."""

from __future__ import annotations

import math
from dataclasses import dataclass

import numpy as np

from walkit_data.acquisition.gait.params import (
    FIRST_TOE_OFF,
    FOLLOW_LAG_S,
    FOOT_FLAT,
    HEEL_OFF_BEFORE_HS,
    SPEED_FLOOR_MPS,
    BoolArray,
    FloatArray,
    GaitError,
    TrialGait,
    step_time_s,
)
from walkit_data.acquisition.planner import TrajectoryPlan
from walkit_data.acquisition.profiles import SimulationProfile
from walkit_data.acquisition.scenario import SubjectProfile


def _first_time(times: FloatArray, mask: BoolArray, what: str) -> float:
    index = np.flatnonzero(mask)
    if index.size == 0:
        raise GaitError(f"the walker's motion has no {what}")
    return float(times[index[0]])


@dataclass(frozen=True)
class _PelvisPath:
    xy: FloatArray  # (N, 2)
    speed: FloatArray
    t_heel_off: float
    t_rest: float


def _pelvis_path(plan: TrajectoryPlan, trial: TrialGait) -> _PelvisPath:
    """The walker's actual pose behind the axle, through the time warp of the person's lag."""
    times = plan.times
    t_move = plan.vel_changes[0][0]
    onset_move = _first_time(times, plan.v_act >= 0.02, "start")
    t_heel_off = onset_move + trial.response_start_s
    lag_at_start = t_heel_off - t_move
    delay = np.where(
        times <= t_heel_off,
        lag_at_start,
        FOLLOW_LAG_S
        + (lag_at_start - FOLLOW_LAG_S)
        * np.exp(-np.maximum(times - t_heel_off, 0.0) / trial.catch_up_s),
    )
    warped = times - delay
    walker_x = np.interp(warped, times, plan.pose[:, 0])
    walker_y = np.interp(warped, times, plan.pose[:, 1])
    walker_h = np.interp(warped, times, plan.pose[:, 2])
    pelvis_xy = np.column_stack(
        [
            walker_x - trial.handle_distance_m * np.cos(walker_h),
            walker_y - trial.handle_distance_m * np.sin(walker_h),
        ]
    )
    speed = np.hypot(*np.gradient(pelvis_xy, 1.0 / plan.rate_hz, axis=0).T)
    moving = np.flatnonzero(speed >= 0.02)
    if moving.size == 0:
        raise GaitError("the pelvis never moves")
    t_rest = float(times[min(moving[-1] + 1, len(times) - 1)])
    return _PelvisPath(pelvis_xy, speed, t_heel_off, t_rest)


def _strike_times(
    plan: TrajectoryPlan,
    subject: SubjectProfile,
    trial: TrialGait,
    profile: SimulationProfile,
    path: _PelvisPath,
    rng: np.random.Generator,
) -> tuple[FloatArray, FloatArray]:
    """Heel strike times HS_1..HS_K, and the pause in double support before each step."""
    times = plan.times
    height = subject.height_cm
    scale = trial.step_length_scale
    other = "R" if trial.first_foot == "L" else "L"
    hold = _hold_span(times, path.speed, trial)
    strikes: list[float] = []
    pauses: list[float] = []
    t_prev = path.t_heel_off
    last_step = float(step_time_s(plan.speed_mps, height, scale, profile))
    while True:
        pause = 0.0
        if hold is not None and t_prev < hold[1] and t_prev + 0.5 * last_step >= hold[0]:
            pause = hold[1] - t_prev  # stands in double support until the walker moves on
            hold = None
        u = max(
            float(np.interp(t_prev + pause + 0.5 * last_step, times, path.speed)),
            SPEED_FLOOR_MPS,
        )
        step = float(step_time_s(u, height, scale, profile)) * (
            1.0 + trial.step_time_cv * rng.normal()
        )
        if trial.asymmetry != 1.0:
            foot = trial.first_foot if len(strikes) % 2 == 0 else other
            root = math.sqrt(trial.asymmetry)
            step *= root if foot == trial.slow_foot else 1.0 / root
        step = float(np.clip(step, *profile.step_time_range_s))
        t_prev += pause + step
        strikes.append(t_prev)
        pauses.append(pause)
        last_step = step
        if t_prev >= path.t_rest:
            break
        if len(strikes) > 400:
            raise GaitError("the walk does not come to rest")
    heel_strikes = np.asarray(strikes)
    if len(strikes) < 6 or heel_strikes[-1] >= times[-1]:
        raise GaitError("the trial is too short for the walk")
    return heel_strikes, np.asarray(pauses)


def _hold_span(
    times: FloatArray, speed: FloatArray, trial: TrialGait
) -> tuple[float, float] | None:
    """Where the pelvis stands still during a hesitation (plan seconds), None without one."""
    if trial.hesitation is None:
        return None
    still = (speed < 0.02) & (times > trial.hold_start_s) & (times < trial.hold_start_s + 5.0)
    index = np.flatnonzero(still)
    if index.size == 0:
        return None
    return float(times[index[0]]), float(times[index[-1]])


def _turn_strikes(
    plan: TrajectoryPlan, trial: TrialGait, heel_strikes: FloatArray
) -> tuple[float, float]:
    """The heel strikes that start and end the person's turn."""
    times = plan.times
    turn = plan.phase("turn")
    onset_turn = _first_time(
        times,
        (times >= turn.start_s) & (np.abs(plan.w_act) >= 0.1 * abs(plan.turn_rate_rad_s)),
        "turn",
    )
    onset_straight = _first_time(
        times,
        (times >= turn.end_s + trial.hold_delay_s)
        & (np.abs(plan.w_act) <= 0.9 * abs(plan.turn_rate_rad_s)),
        "turn end",
    )
    count = len(heel_strikes)
    turn_index = int(np.searchsorted(heel_strikes, onset_turn + trial.response_turn_s))
    end_index = int(np.searchsorted(heel_strikes, onset_straight + trial.response_turn_end_s))
    end_index = max(end_index, turn_index + 2)
    if turn_index < 1 or end_index > count - 2:
        raise GaitError("the turn does not fit between the walk's heel strikes")
    return float(heel_strikes[turn_index]), float(heel_strikes[end_index])


@dataclass(frozen=True)
class _FootEvents:
    feet: tuple[str, ...]
    toe_offs: FloatArray
    heel_offs: FloatArray
    foot_flats: FloatArray


def _foot_events(
    trial: TrialGait, t_heel_off: float, heel_strikes: FloatArray, pauses: FloatArray
) -> _FootEvents:
    """Which foot strikes each time, and every step's toe off, heel-off and foot flat."""
    count = len(heel_strikes)
    other = "R" if trial.first_foot == "L" else "L"
    feet = tuple(trial.first_foot if k % 2 == 0 else other for k in range(count))
    step_times = np.diff(np.concatenate([[t_heel_off], heel_strikes]))  # T_1..T_K
    moving = step_times - pauses  # a hesitation is a pause in double support before the step
    toe_offs = np.empty(count)
    heel_offs = np.empty(count)
    toe_offs[0] = t_heel_off + FIRST_TOE_OFF * moving[0]
    heel_offs[0] = t_heel_off
    toe_offs[1:] = heel_strikes[:-1] + pauses[1:] + trial.double_support * moving[1:]
    heel_offs[1:] = heel_strikes[:-1] + pauses[1:] - HEEL_OFF_BEFORE_HS * moving[:-1]
    foot_flats = heel_strikes + FOOT_FLAT * np.concatenate([moving[1:], moving[-1:]])
    return _FootEvents(feet, toe_offs, heel_offs, foot_flats)


def _placements(
    trial: TrialGait,
    times: FloatArray,
    pelvis_xy: FloatArray,
    person_heading: FloatArray,
    heel_strikes: FloatArray,
    feet: tuple[str, ...],
    rng: np.random.Generator,
) -> tuple[FloatArray, FloatArray]:
    """Where each step lands: under the pelvis at mid-stance, half the step width aside."""
    count = len(heel_strikes)
    side = np.array([1.0 if foot == "L" else -1.0 for foot in feet])
    mid = np.empty(count)
    mid[:-1] = 0.5 * (heel_strikes[:-1] + heel_strikes[1:])
    mid[-1] = heel_strikes[-1]
    mid_xy = np.column_stack(
        [np.interp(mid, times, pelvis_xy[:, 0]), np.interp(mid, times, pelvis_xy[:, 1])]
    )
    mid_heading = np.interp(mid, times, person_heading)
    normal = np.column_stack([-np.sin(mid_heading), np.cos(mid_heading)])
    place_xy = mid_xy + (side * trial.step_width_m / 2.0)[:, None] * normal
    place_yaw = mid_heading + side * trial.toe_out_rad + rng.normal(0.0, math.radians(1.5), count)
    # The last step closes the feet: beside the previous foot, parallel to it.
    place_xy[-1] = place_xy[-2] + side[-1] * trial.step_width_m * normal[-2]
    place_yaw[-1] = mid_heading[-2] + side[-1] * trial.toe_out_rad
    return place_xy, place_yaw


@dataclass(frozen=True)
class _FootSteps:
    """One foot's swings: positions[j] -> positions[j + 1] from toe_offs[j] to heel_strikes[j]."""

    positions: FloatArray
    yaws: FloatArray
    toe_offs: FloatArray
    heel_strikes: FloatArray
    heel_offs: FloatArray
    foot_flats: FloatArray


def _foot_steps(
    trial: TrialGait,
    pelvis0: FloatArray,
    place: tuple[FloatArray, FloatArray],
    strikes: FloatArray,
    events: _FootEvents,
    t_move: float,
) -> dict[str, _FootSteps]:
    """Each foot's placements and event times, a step back first when the trial has one."""
    steps: dict[str, _FootSteps] = {}
    for foot, sign in (("L", 1.0), ("R", -1.0)):
        mine = np.flatnonzero(np.array(events.feet) == foot)
        start_xy = pelvis0 + sign * trial.step_width_m / 2.0 * np.array([0.0, 1.0])
        steps[foot] = _FootSteps(
            np.vstack([start_xy, place[0][mine]]),
            np.concatenate([[sign * trial.toe_out_rad], place[1][mine]]),
            events.toe_offs[mine],
            strikes[mine],
            events.heel_offs[mine],
            events.foot_flats[mine],
        )
    if trial.step_back_m > 0.0:
        steps = _with_step_back(steps, trial, t_move - trial.step_back_lead_s)
    return steps


STEP_BACK_SWING_S = 0.45  # a slow backward step: heel-off, toe off, swing, heel strike
STEP_BACK_GAP_S = 0.35  # the second foot follows once the first has landed


def _with_step_back(
    steps: dict[str, _FootSteps], trial: TrialGait, t0: float
) -> dict[str, _FootSteps]:
    """Both feet step back `step_back_m` while standing (the user repositions behind the frame)."""
    out: dict[str, _FootSteps] = {}
    order = (trial.first_foot, "R" if trial.first_foot == "L" else "L")
    for n, foot in enumerate(order):
        s = steps[foot]
        heel_off = t0 + n * (STEP_BACK_SWING_S + STEP_BACK_GAP_S)
        toe_off = heel_off + 0.15
        strike = toe_off + STEP_BACK_SWING_S
        back = s.positions[0] - np.array([trial.step_back_m, 0.0])
        out[foot] = _FootSteps(
            np.vstack([s.positions[:1], back[None, :], s.positions[1:]]),
            np.concatenate([s.yaws[:1], s.yaws[:1], s.yaws[1:]]),
            np.concatenate([[toe_off], s.toe_offs]),
            np.concatenate([[strike], s.heel_strikes]),
            np.concatenate([[heel_off], s.heel_offs]),
            np.concatenate([[strike + 0.08], s.foot_flats]),
        )
    return out
