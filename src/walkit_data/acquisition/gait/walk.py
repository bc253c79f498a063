"""One trial walked behind the walker (`simulate_gait`): pelvis, feet and contacts on the plan's
grid, and the true freezes and action intervals the walk defines."""

from __future__ import annotations

import math
from dataclasses import dataclass

import numpy as np

from walkit_data.acquisition.gait.params import (
    HEEL_LIFT_AT_TOE_OFF_M,
    HEEL_STRIKE_HEIGHT_M,
    PELVIS_BOB_M,
    PELVIS_HEIGHT_PER_HEIGHT,
    PELVIS_SWAY_M,
    PELVIS_YAW_SWING_RAD,
    TURN_RAMP_FRACTION,
    BoolArray,
    FloatArray,
    TrialGait,
)
from walkit_data.acquisition.gait.steps import (
    _foot_events,
    _foot_steps,
    _pelvis_path,
    _PelvisPath,
    _placements,
    _strike_times,
    _turn_strikes,
)
from walkit_data.acquisition.planner import TrajectoryPlan
from walkit_data.acquisition.profiles import DEFAULT, SimulationProfile
from walkit_data.acquisition.scenario import SubjectProfile
from walkit_data.contracts import FREEZE_MIN_S, Action


@dataclass(frozen=True)
class GaitTrajectory:
    """The person's motion over one trial on the plan's grid (plan seconds).

    `left_foot`/`right_foot` are (N, 4): x, y, z, yaw of the foot's centre on the sole;
    `contacts` is (N, 4): lh, lt, rh, rt. `events` are (foot, "HS"|"TO", t_s) in time order.
    """

    times: FloatArray
    pelvis_xyz: FloatArray
    pelvis_yaw: FloatArray
    left_foot: FloatArray
    right_foot: FloatArray
    contacts: BoolArray
    events: tuple[tuple[str, str, float], ...]
    heel_strikes: FloatArray  # HS_1..HS_K of the walk
    strike_feet: tuple[str, ...]  # foot of each heel strike
    first_heel_off_s: float
    turn_start_s: float  # the heel strike that starts the turn
    turn_end_s: float  # the heel strike that ends it
    last_heel_strike_s: float
    # STOPs inside the walk (contracts.FREEZE_MIN_S): (last heel strike before, heel-off after)
    freezes: tuple[tuple[float, float], ...] = ()

    def transitions_s(self) -> tuple[float, float, float, float]:
        """The four true transition times: walk, turn, walk, stop."""
        return (
            self.first_heel_off_s,
            self.turn_start_s,
            self.turn_end_s,
            self.last_heel_strike_s,
        )


def simulate_gait(
    plan: TrajectoryPlan,
    subject: SubjectProfile,
    trial: TrialGait,
    rng: np.random.Generator,
    profile: SimulationProfile = DEFAULT,
) -> GaitTrajectory:
    """Walk one trial behind the walker.

    Args:
        plan: the walker's trajectory (its actual pose drives the pelvis).
        subject: the participant.
        trial: this trial's gait draws.
        rng: the trial's gait stream (step-to-step noise).
        profile: the simulation profile (step length and time).

    Returns:
        Pelvis, feet, contacts and gait events on the plan's grid.

    Raises:
        GaitError: the plan has no motion, turn or stop to follow.
    """
    times = plan.times
    path = _pelvis_path(plan, trial)
    heel_strikes, pauses = _strike_times(plan, subject, trial, profile, path, rng)
    t_turn_start, t_turn_end = _turn_strikes(plan, trial, heel_strikes)

    # The person's heading: turns between the two heel strikes.
    total_turn = float(plan.pose[-1, 2])
    person_heading = total_turn * _turn_progress(
        times,
        t_turn_start,
        t_turn_end,
        TURN_RAMP_FRACTION * float(np.median(np.diff(heel_strikes))),
    )
    events = _foot_events(trial, path.t_heel_off, heel_strikes, pauses)
    place = _placements(trial, times, path.xy, person_heading, heel_strikes, events.feet, rng)
    steps = _foot_steps(trial, path.xy[0], place, heel_strikes, events, plan.vel_changes[0][0])
    tracks = {
        foot: _foot_track(
            times,
            s.positions,
            s.yaws,
            s.toe_offs,
            s.heel_strikes,
            s.heel_offs,
            s.foot_flats,
            trial.swing_height_m,
        )
        for foot, s in steps.items()
    }
    contact_columns = {
        foot: _contacts(times, s.heel_strikes, s.heel_offs, s.foot_flats, s.toe_offs)
        for foot, s in steps.items()
    }
    pelvis_xyz, pelvis_yaw = _pelvis_pose(times, path, trial, subject, heel_strikes, person_heading)
    contacts = np.column_stack(
        [
            contact_columns["L"][0],
            contact_columns["L"][1],
            contact_columns["R"][0],
            contact_columns["R"][1],
        ]
    )
    all_events = sorted(
        [(foot, "HS", float(t)) for foot, s in steps.items() for t in s.heel_strikes]
        + [(foot, "TO", float(t)) for foot, s in steps.items() for t in s.toe_offs],
        key=lambda event: event[2],
    )
    freezes = freeze_spans(times, contacts, path.t_heel_off, float(heel_strikes[-1]), heel_strikes)
    return GaitTrajectory(
        times=times,
        pelvis_xyz=pelvis_xyz,
        pelvis_yaw=pelvis_yaw,
        left_foot=tracks["L"],
        right_foot=tracks["R"],
        contacts=contacts,
        events=tuple(all_events),
        heel_strikes=heel_strikes,
        strike_feet=events.feet,
        first_heel_off_s=path.t_heel_off,
        turn_start_s=t_turn_start,
        turn_end_s=t_turn_end,
        last_heel_strike_s=float(heel_strikes[-1]),
        freezes=freezes,
    )


def freeze_spans(
    times: FloatArray,
    contacts: BoolArray,
    first_heel_off_s: float,
    last_heel_strike_s: float,
    heel_strikes: FloatArray,
    min_s: float = FREEZE_MIN_S,
) -> tuple[tuple[float, float], ...]:
    """The freezes of a walk by the label rule (contracts.FREEZE_MIN_S): standstills on both
    feet (all four true contacts on) of at least `min_s` between the first heel-off and the last
    heel strike, each as (the heel strike before it, the heel-off that ends it)."""
    on = contacts.all(axis=1) & (times > first_heel_off_s) & (times < last_heel_strike_s)
    padded = np.concatenate([[0], on.astype(np.int8), [0]])
    starts = np.flatnonzero(np.diff(padded) == 1)
    ends = np.flatnonzero(np.diff(padded) == -1)
    out = []
    for a, b in zip(starts, ends, strict=True):
        if b >= len(times) or times[b] - times[a] < min_s:
            continue
        before = heel_strikes[heel_strikes <= times[a]]
        if len(before):
            out.append((float(before[-1]), float(times[b])))
    return tuple(out)


def _pelvis_pose(
    times: FloatArray,
    path: _PelvisPath,
    trial: TrialGait,
    subject: SubjectProfile,
    heel_strikes: FloatArray,
    person_heading: FloatArray,
) -> tuple[FloatArray, FloatArray]:
    """Pelvis height, bob, sway and yaw swing during the walk."""
    count = len(heel_strikes)
    step_phase = np.interp(
        times,
        np.concatenate([[path.t_heel_off], heel_strikes]),
        np.arange(count + 1, dtype=np.float64),
        left=0.0,
        right=float(count),
    )
    amplitude = np.clip(path.speed / 0.5, 0.0, 1.0)
    heading_normal = np.column_stack([-np.sin(person_heading), np.cos(person_heading)])
    # The pelvis sways over the stance foot: toward the foot that struck last.
    first_side = 1.0 if trial.first_foot == "L" else -1.0
    sway = PELVIS_SWAY_M * amplitude * first_side * -np.cos(math.pi * (step_phase - 0.5))
    pelvis_xyz = np.column_stack(
        [
            path.xy + sway[:, None] * heading_normal,
            PELVIS_HEIGHT_PER_HEIGHT * subject.height_cm / 100.0
            - PELVIS_BOB_M * amplitude * np.cos(2 * math.pi * step_phase),
        ]
    )
    pelvis_yaw = person_heading + PELVIS_YAW_SWING_RAD * amplitude * np.sin(math.pi * step_phase)
    return pelvis_xyz, pelvis_yaw


def _turn_progress(times: FloatArray, start: float, end: float, ramp: float) -> FloatArray:
    """0 -> 1 between `start` and `end`: a yaw rate that rises in `ramp` s (raised cosine),
    holds, and falls in `ramp` s, so the turn shows from its first heel strike on."""
    ramp = min(ramp, 0.5 * (end - start))
    rise = np.clip((times - start) / ramp, 0.0, 1.0)
    fall = np.clip((end - times) / ramp, 0.0, 1.0)
    rate = 0.5 * (1 - np.cos(np.pi * rise)) * 0.5 * (1 - np.cos(np.pi * fall))
    progress = np.cumsum(rate)
    return np.asarray(progress / progress[-1], dtype=np.float64)


def _smootherstep(x: FloatArray) -> FloatArray:
    return np.asarray(x**3 * (x * (6 * x - 15) + 10), dtype=np.float64)


def _foot_track(
    times: FloatArray,
    positions: FloatArray,
    yaws: FloatArray,
    toe_offs: FloatArray,
    heel_strikes: FloatArray,
    heel_offs: FloatArray,
    foot_flats: FloatArray,
    swing_height: float,
) -> FloatArray:
    """x, y, z, yaw of one foot: planted between swings, minimum-jerk swings from TO to HS."""
    # swings[j] goes from positions[j] (left at toe_offs[j]) to positions[j + 1] (heel_strikes[j])
    swing = np.searchsorted(toe_offs, times, side="right") - 1  # last swing started, -1 none
    started = swing >= 0
    j = np.clip(swing, 0, len(toe_offs) - 1)
    in_swing = started & (times < heel_strikes[j])
    # The planted placement: before the first swing 0, during/after swing j it is j + 1.
    planted = np.where(started & ~in_swing, j + 1, np.where(started, j, 0))
    xy = positions[planted].copy()
    yaw = yaws[planted].copy()
    z = np.zeros(len(times))

    s = np.clip((times - toe_offs[j]) / (heel_strikes[j] - toe_offs[j]), 0.0, 1.0)
    blend = _smootherstep(s)
    sw = in_swing
    xy[sw] = positions[j[sw]] + (positions[j[sw] + 1] - positions[j[sw]]) * blend[sw, None]
    yaw[sw] = yaws[j[sw]] + (yaws[j[sw] + 1] - yaws[j[sw]]) * blend[sw]
    z[sw] = (
        HEEL_LIFT_AT_TOE_OFF_M * (1.0 - s[sw])
        + HEEL_STRIKE_HEIGHT_M * s[sw]
        + (swing_height - 0.5 * (HEEL_LIFT_AT_TOE_OFF_M + HEEL_STRIKE_HEIGHT_M))
        * np.sin(math.pi * s[sw])
    )

    # Heel rise before each toe off: the foot's centre rolls up over the toe.
    upcoming = np.clip(swing + 1, 0, len(toe_offs) - 1)
    rising = (
        (swing + 1 < len(toe_offs)) & (times >= heel_offs[upcoming]) & (times < toe_offs[upcoming])
    )
    span = toe_offs[upcoming] - heel_offs[upcoming]
    z[rising] = HEEL_LIFT_AT_TOE_OFF_M * (
        (times[rising] - heel_offs[upcoming][rising]) / span[rising]
    )
    # After a heel strike the forefoot comes down to flat.
    landing = started & ~in_swing & (times < foot_flats[j])
    span = foot_flats[j] - heel_strikes[j]
    z[landing] = HEEL_STRIKE_HEIGHT_M * (
        1.0 - (times[landing] - heel_strikes[j][landing]) / span[landing]
    )
    return np.column_stack([xy, z, yaw])


def _contacts(
    times: FloatArray,
    heel_strikes: FloatArray,
    heel_offs: FloatArray,
    foot_flats: FloatArray,
    toe_offs: FloatArray,
) -> tuple[BoolArray, BoolArray]:
    """Heel and toe contact of one foot: standing at the start, then its own events."""
    heel = (
        1
        + np.searchsorted(heel_strikes, times, side="right")
        - np.searchsorted(heel_offs, times, side="right")
    )
    toe = (
        1
        + np.searchsorted(foot_flats, times, side="right")
        - np.searchsorted(toe_offs, times, side="right")
    )
    return heel > 0, toe > 0


def true_intervals_s(gait: GaitTrajectory, direction: str) -> list[tuple[int, float, float]]:
    """The true action intervals, defined by the person's motion (what Xsens labels aim at).

    STOP until the first heel-off; WALK until the heel strike that starts the turn; TR or TL
    until the heel strike that ends it; WALK until the last heel strike; STOP to the end. A
    freeze (`freeze_spans`) is a STOP inside the action it interrupts.

    Args:
        gait: the person's motion.
        direction: "right" or "left".

    Returns:
        Contiguous (label, start_s, end_s), covering the gait's sampled time span: five, and two
        more per freeze.
    """
    turn = Action.TR if direction == "right" else Action.TL
    bounds = [float(gait.times[0]), *gait.transitions_s(), float(gait.times[-1])]
    labels = (Action.STOP, Action.WALK, turn, Action.WALK, Action.STOP)
    out = [(int(label), bounds[i], bounds[i + 1]) for i, label in enumerate(labels)]
    for start, end in gait.freezes:  # a freeze cuts the action it falls in with a STOP
        for i, (label, a, b) in enumerate(out):
            if a < start and end < b:
                out[i : i + 1] = [
                    (label, a, start),
                    (int(Action.STOP), start, end),
                    (label, end, b),
                ]
                break
    return out
