"""Human gait model: subjects, steps, heel strikes, toe offs, feet and pelvis behind the walker.

Geometry. The person holds the walker's handles: the pelvis is `handle_distance_m` behind the
walker's wheel axle, on its centre line, and moves with the walker's actual pose at a small lag
(the arms stretch when the walker starts and the person catches up within about a second). The
person's own heading (pelvis yaw, the feet's yaw) turns between two heel strikes: the turn starts
at the first heel strike after the walker's actual turning onset plus the person's response time
(0.2-0.8 s, docs/design.md) and ends at the first heel strike after the walker straightens plus a
response. Walking starts with the first heel-off, the response time after the walker's actual
motion onset; it stops with the last heel strike, the first one after the pelvis has come to rest.

Steps. Step length is 0.41 x height x (speed / 1.3 m/s)^0.7 x the subject's and the trial's scale
(0.41 x height is the usual step length at a self-selected 1.3 m/s; the exponent makes slow steps
shorter and a little slower, giving 0.5-0.65 s steps at 1 m/s and ~0.75 s at 0.5 m/s); step time
is step length over the pelvis speed, with step-to-step noise. Within a stride (two steps, from
a foot's heel strike, HS): the toe lands (foot flat) at ~7 %, the heel rises at ~39 %, the foot
toes off (TO) at 60 %; each double support is 10 % of the stride (20 % in all). A foot lands under
the pelvis's position at its mid-stance, half the step width to its side, yawed with the person's
heading plus a toe-out; the swing foot's centre lifts `swing_height_m` (5-10 cm).

Times are plan seconds (acquisition.planner), sampled on the plan's grid.
"""

from __future__ import annotations

import math
import zlib
from dataclasses import dataclass, replace

import numpy as np
import numpy.typing as npt

from walkit_data.acquisition.planner import TrajectoryPlan
from walkit_data.acquisition.profiles import DEFAULT, SimulationProfile
from walkit_data.acquisition.scenario import SubjectProfile
from walkit_data.contracts import FREEZE_MIN_S, Action, subject_id
from walkit_data.errors import WalkitError

FloatArray = npt.NDArray[np.float64]
BoolArray = npt.NDArray[np.bool_]

SELF_SELECTED_SPEED_MPS = 1.3
SPEED_FLOOR_MPS = 0.15  # steps at start and stop are timed as if at least this fast

# Event timing as fractions of the step (HS to the other foot's HS), see the module docstring.
DOUBLE_SUPPORT = 0.20  # of a step = 10 % of the stride
FOOT_FLAT = 0.14
HEEL_OFF_BEFORE_HS = 0.22  # heel rises this much of a step before the other foot's HS
FIRST_TOE_OFF = 0.25  # gait initiation: heel-off to toe-off of the first swing foot

HEEL_LIFT_AT_TOE_OFF_M = 0.03  # height of the foot's centre as it rolls over the toe
HEEL_STRIKE_HEIGHT_M = 0.015  # height of the foot's centre at heel strike (toe still up)
PELVIS_HEIGHT_PER_HEIGHT = 0.53
PELVIS_BOB_M = 0.012
PELVIS_SWAY_M = 0.02
PELVIS_YAW_SWING_RAD = math.radians(3.0)

TURN_RAMP_FRACTION = 0.5  # the person's yaw rate builds up in half a step

FOLLOW_LAG_S = 0.10  # steady lag of the pelvis behind the walker's motion (arm compliance)


class GaitError(WalkitError):
    """The gait model cannot walk the planned trajectory."""


@dataclass(frozen=True)
class TrialGait:
    """Per-trial draws of the gait model (trial-to-trial variability)."""

    first_foot: str  # "L" | "R": the foot that steps first
    response_start_s: float  # walker motion onset -> first heel-off
    response_turn_s: float  # walker turning onset -> earliest turn heel strike
    response_turn_end_s: float  # walker straightening onset -> earliest end heel strike
    step_length_scale: float  # subject scale x trial scale
    step_time_cv: float
    swing_height_m: float
    step_width_m: float
    toe_out_rad: float
    handle_distance_m: float
    catch_up_s: float  # time constant in which the pelvis closes the gap after starting
    # Profile effects (the default profile has none):
    asymmetry: float = 1.0  # slower leg's step time / the other's
    slow_foot: str = "L"
    # ("before" | "inside" the turn, position 0-1 within its span, duration s), or None
    hesitation: tuple[str, float, float] | None = None
    hold_start_s: float = 0.0  # set by the scenario builder: when the walker is held (plan s)
    hold_delay_s: float = 0.0  # how much a hold before the turn's end delays the walker's turn
    step_back_m: float = 0.0
    step_back_lead_s: float = 0.0  # the step back starts this long before the walker moves
    double_support: float = DOUBLE_SUPPORT  # of a step; the subject's own in a clinical trial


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


def step_length_m(
    speed_mps: FloatArray | float,
    height_cm: float,
    scale: float = 1.0,
    profile: SimulationProfile = DEFAULT,
) -> FloatArray:
    """Step length for a walking speed and body height.

    Args:
        speed_mps: walking speed(s), m/s.
        height_cm: body height.
        scale: the subject's (and trial's) step-length scale.
        profile: the simulation profile (step length per height, speed exponent).

    Returns:
        Step length(s) in m.
    """
    speed = np.maximum(np.asarray(speed_mps, dtype=np.float64), 1e-6)
    return (
        profile.step_length_per_height
        * height_cm
        / 100.0
        * scale
        * (speed / SELF_SELECTED_SPEED_MPS) ** profile.step_length_speed_exponent
    )


def step_time_s(
    speed_mps: FloatArray | float,
    height_cm: float,
    scale: float = 1.0,
    profile: SimulationProfile = DEFAULT,
) -> FloatArray:
    """Step time (HS to the other foot's HS) = step length / speed, within a human range.

    Args:
        speed_mps: walking speed(s), m/s.
        height_cm: body height.
        scale: the step-length scale.
        profile: the simulation profile.

    Returns:
        Step time(s) in s.
    """
    speed = np.maximum(np.asarray(speed_mps, dtype=np.float64), 1e-6)
    return np.clip(
        step_length_m(speed, height_cm, scale, profile) / speed, *profile.step_time_range_s
    )


def draw_subjects(n: int, seed: int, profile: SimulationProfile = DEFAULT) -> list[SubjectProfile]:
    """Draw `n` participants of a profile; subject i is the same whatever `n` is.

    Args:
        n: number of subjects (S01..Snn).
        seed: the acquisition seed.
        profile: healthy adults (default) or patients (clinical: older, more variable steps,
            lower swing).

    Returns:
        The profiles, in subject order.

    Raises:
        GaitError: n is not positive.
    """
    if n <= 0:
        raise GaitError(f"number of subjects must be positive, got {n}")
    subjects = []
    for number in range(1, n + 1):
        rng = np.random.default_rng(np.random.SeedSequence(entropy=seed, spawn_key=(1, number)))
        gender = "F" if rng.random() < 0.5 else "M"
        mean_height, sd_height = (164.0, 6.5) if gender == "F" else (177.0, 7.0)
        height = float(np.clip(rng.normal(mean_height, sd_height), 150.0, 200.0))
        bmi = float(np.clip(rng.normal(23.0, 2.5), 18.5, 30.0))
        step_scale = float(np.clip(rng.normal(1.0, 0.05), 0.88, 1.12))
        subjects.append(
            SubjectProfile(
                subject=subject_id(number),
                gender=gender,
                age=int(rng.integers(*profile.age_years)),
                height_cm=round(height, 1),
                mass_kg=round(bmi * (height / 100.0) ** 2, 1),
                step_length_scale=step_scale,
                # The walker imposes the speed, so cadence follows step length.
                cadence_scale=1.0 / step_scale,
                reaction_s=float(rng.uniform(0.3, 0.7)),
                step_width_m=float(rng.uniform(0.08, 0.14)),
                swing_height_m=float(rng.uniform(*profile.swing_height_m)),
                step_time_cv=float(rng.uniform(*profile.step_time_cv)),
                toe_out_deg=float(rng.uniform(3.0, 10.0)),
                handle_distance_m=float(np.clip(0.29 * height / 100.0, 0.44, 0.58)),
            )
        )
    return subjects


def draw_trial_gait(
    subject: SubjectProfile,
    rng: np.random.Generator,
    profile: SimulationProfile = DEFAULT,
    profile_rng: np.random.Generator | None = None,
) -> TrialGait:
    """Draw one trial's gait parameters around the subject's.

    Args:
        subject: the participant.
        rng: the trial's gait stream.
        profile: the simulation profile.
        profile_rng: the profile's own gait stream (clinical draws; unused by the default).

    Returns:
        The trial's parameters (responses within 0.2-0.8 s).
    """

    def response() -> float:
        return float(np.clip(subject.reaction_s + rng.normal(0.0, 0.1), 0.2, 0.8))

    gait = TrialGait(
        first_foot="L" if rng.random() < 0.5 else "R",
        response_start_s=response(),
        response_turn_s=response(),
        response_turn_end_s=response(),
        step_length_scale=subject.step_length_scale
        * float(np.clip(rng.normal(1.0, 0.03), 0.92, 1.08)),
        step_time_cv=subject.step_time_cv,
        swing_height_m=float(
            np.clip(subject.swing_height_m * rng.normal(1.0, 0.08), *profile.swing_height_clip_m)
        ),
        step_width_m=float(np.clip(subject.step_width_m * rng.normal(1.0, 0.08), 0.06, 0.18)),
        toe_out_rad=math.radians(subject.toe_out_deg + rng.normal(0.0, 1.0)),
        handle_distance_m=subject.handle_distance_m + float(rng.normal(0.0, 0.01)),
        catch_up_s=float(rng.uniform(0.5, 0.9)),
    )
    if profile.is_default or profile_rng is None:
        return gait
    return _clinical_draws(gait, subject, profile, profile_rng)


def _clinical_draws(
    gait: TrialGait, subject: SubjectProfile, profile: SimulationProfile, rng: np.random.Generator
) -> TrialGait:
    """The profile's per-trial effects: asymmetry, hesitation, a step back."""
    # The asymmetry and the slower leg belong to the subject: the same in all their trials.
    subject_rng = np.random.default_rng(
        np.random.SeedSequence(entropy=zlib.crc32(repr(subject).encode()), spawn_key=(7,))
    )
    asymmetry = float(subject_rng.uniform(*profile.step_asymmetry))
    slow_foot = "L" if subject_rng.random() < 0.5 else "R"
    double_support = float(subject_rng.uniform(*profile.double_support))
    hesitation = None
    if rng.random() < profile.hesitation_probability:
        where = "before" if rng.random() < 0.5 else "inside"
        hesitation = (
            where,
            float(rng.uniform(0.0, 1.0)),
            float(rng.uniform(*profile.hesitation_s)),
        )
    step_back = (
        float(rng.uniform(*profile.step_back_m))
        if rng.random() < profile.step_back_probability
        else 0.0
    )
    return replace(
        gait,
        asymmetry=asymmetry,
        slow_foot=slow_foot,
        hesitation=hesitation,
        step_back_m=step_back,
        step_back_lead_s=float(rng.uniform(2.5, 5.0)),
        double_support=double_support,
    )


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
