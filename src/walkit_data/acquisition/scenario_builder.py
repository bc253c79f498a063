"""Build one trial's `TrialScenario`: planner + gait model + recorders + per-trial sensor draws.

Timeline of a trial (walker clock, ns): the scenario (and the bag) starts at `start_ns`; the
hardware trigger's start edge follows a pre-roll of 0.1-0.3 s (a whole number of scenario
samples) and starts the walker's trajectory (plan time 0) and the Xsens recording (after the
setup's latency plus jitter); the stop edge comes at the end of the final standing phase; the
scenario ends a post-roll of 0.3-0.8 s later.

Seeds. Everything is drawn from numpy `SeedSequence(entropy=seed, spawn_key=(2, subject,
trial))`, where subject and trial are the numbers in "S03" / "T07" (a CRC-32 of the name when it
has no number), spawned into independent streams: 0 walker (encoder noise), 1 gait, 2 JOY
operator, 3 timing and sensors (rolls, Xsens jitter and drift, depth corruption). The setup draws
from `SeedSequence(entropy=seed, spawn_key=(3,))` and the subjects (acquisition.gait) from
`spawn_key=(1, subject)`. The same (seed, subject, trial) gives the same scenario; changing one
stream's use leaves the others alone.
"""

from __future__ import annotations

import re
import zlib
from collections.abc import Callable
from dataclasses import dataclass, field, replace

import numpy as np
import numpy.typing as npt

from walkit_data.acquisition.gait import (
    GaitTrajectory,
    draw_trial_gait,
    simulate_gait,
    true_intervals_s,
)
from walkit_data.acquisition.planner import (
    HOLD_RAMP_S,
    TrajectoryPlan,
    hold_motion,
    plan_trajectory,
)
from walkit_data.acquisition.profiles import DEFAULT, SimulationProfile, profile_streams
from walkit_data.acquisition.recorders import JoyModel, record_joy, record_vel, trigger_edges
from walkit_data.acquisition.scenario import (
    SCENARIO_RATE_HZ,
    FloatArray,
    GaitEvent,
    Interval,
    JoyPress,
    SubjectProfile,
    TrialScenario,
    VelEvent,
)
from walkit_data.contracts import NS_PER_MS, NS_PER_S, Action
from walkit_data.errors import WalkitError
from walkit_data.protocols import Protocol, TrialSpec

PRE_ROLL_S = (0.1, 0.3)
POST_ROLL_S = (0.3, 0.8)


@dataclass(frozen=True)
class AcquisitionSetup:
    """What is constant over one acquisition (one session of the lab's equipment)."""

    seed: int
    xsens_latency_ns: int  # Xsens start after the trigger edge (uniform 5-40 ms, docs/design.md)
    xsens_jitter_sd_ns: int = 1 * NS_PER_MS
    xsens_ppm_max: float = 50.0
    # The PC running MVN stamps recDateMSecsSinceEpoch on its own clock: offset from the walker
    # clock (no shared time base by default) plus the software's start-up jitter per trial.
    mvn_pc_offset_ns: int = 0
    mvn_pc_jitter_max_ns: int = 16 * NS_PER_MS
    depth_corruption_rate: float = 0.10
    joy: JoyModel = field(default_factory=JoyModel)


def draw_setup(seed: int) -> AcquisitionSetup:
    """Draw the acquisition's constants from its seed.

    Args:
        seed: the acquisition seed.

    Returns:
        The setup (Xsens start latency uniform 5-40 ms; docs/design.md defaults for the rest).
    """
    rng = np.random.default_rng(np.random.SeedSequence(entropy=seed, spawn_key=(3,)))
    latency_ns = round(rng.uniform(5.0, 40.0) * 1e6)
    return AcquisitionSetup(
        seed=seed,
        xsens_latency_ns=latency_ns,
        mvn_pc_offset_ns=round(rng.uniform(-2.0, 2.0) * NS_PER_S),
    )


def _number(name: str) -> int:
    match = re.fullmatch(r"[A-Za-z]*0*(\d+)", name)
    return int(match.group(1)) if match else zlib.crc32(name.encode("utf-8"))


def trial_streams(seed: int, subject: str, trial: str) -> list[np.random.Generator]:
    """The trial's independent random streams (walker, gait, JOY, timing/sensors).

    Args:
        seed: the acquisition seed.
        subject: subject id ("S03").
        trial: trial id ("T07").

    Returns:
        Four generators.
    """
    sequence = np.random.SeedSequence(entropy=seed, spawn_key=(2, _number(subject), _number(trial)))
    return [np.random.default_rng(child) for child in sequence.spawn(4)]


def build_scenario(
    protocol: Protocol,
    subject: SubjectProfile,
    spec: TrialSpec,
    *,
    setup: AcquisitionSetup,
    seed: int,
    start_ns: int,
    profile: SimulationProfile = DEFAULT,
) -> TrialScenario:
    """Simulate what happened in one trial, sampled at SCENARIO_RATE_HZ on the walker clock.

    Args:
        protocol: the acquisition protocol.
        subject: the participant.
        spec: the trial's schedule row.
        setup: the acquisition's constants (draw_setup).
        seed: the acquisition seed (see the module docstring for how streams derive).
        start_ns: walker-clock time of the scenario's first sample (the bag's start).
        profile: the simulation profile (acquisition.profiles).

    Returns:
        The trial's scenario.

    Raises:
        WalkitError: the trial cannot be planned or walked (named by subject and trial).
    """
    walker_rng, gait_rng, joy_rng, timing_rng = trial_streams(seed, subject.subject, spec.trial)
    extra = profile_streams(seed, subject.subject, spec.trial)
    rate = SCENARIO_RATE_HZ
    lead_samples = int(
        timing_rng.integers(round(PRE_ROLL_S[0] * rate), round(PRE_ROLL_S[1] * rate) + 1)
    )
    lead_s = lead_samples / rate
    tail_s = float(timing_rng.uniform(*POST_ROLL_S))
    try:
        plan, gait = _walk(
            protocol, subject, spec, profile, lead_s, tail_s, walker_rng, gait_rng, extra
        )
    except WalkitError as exc:
        raise WalkitError(exc.reason, trial=f"{subject.subject}/{spec.trial}") from exc

    def to_ns(t_s: float) -> int:
        return start_ns + round((t_s + lead_s) * NS_PER_S)

    t_ns = start_ns + np.round((plan.times + lead_s) * NS_PER_S).astype(np.int64)
    vel_events, marks_s = _vel_events(plan, t_ns, f"{subject.subject}/{spec.trial}")
    joy_presses = _joy_presses(gait, marks_s, joy_rng, setup.joy, profile, to_ns)
    trigger_start_s, trigger_stop_s = trigger_edges(0.0, plan.end_s)
    trigger_start_ns = to_ns(trigger_start_s)
    jitter = round(float(timing_rng.normal(0.0, setup.xsens_jitter_sd_ns)))
    xsens_start_ns = trigger_start_ns + setup.xsens_latency_ns + jitter
    xsens_ppm = float(timing_rng.uniform(-setup.xsens_ppm_max, setup.xsens_ppm_max))
    depth_corrupted = bool(timing_rng.random() < setup.depth_corruption_rate)
    distance = np.concatenate(
        [[0.0], np.cumsum(0.5 * np.abs(plan.v_act[1:] + plan.v_act[:-1]) / rate)]
    )
    return TrialScenario(
        spec=spec,
        subject=subject,
        t_ns=t_ns,
        walker_xy=plan.pose[:, :2].copy(),
        walker_heading=plan.pose[:, 2].copy(),
        walker_distance=distance,
        v_ref=plan.v_ref,
        w_ref=plan.w_ref,
        v_meas=plan.v_meas,
        w_meas=plan.w_meas,
        wheel_left=plan.wheel_left,
        wheel_right=plan.wheel_right,
        pelvis_xyz=gait.pelvis_xyz,
        pelvis_yaw=gait.pelvis_yaw,
        left_foot=gait.left_foot,
        right_foot=gait.right_foot,
        contacts=gait.contacts,
        intervals=[
            Interval(label=label, start_ns=to_ns(start), end_ns=to_ns(end))
            for label, start, end in true_intervals_s(gait, spec.direction)
        ],
        gait_events=[
            GaitEvent(foot=foot, event=kind, t_ns=to_ns(t)) for foot, kind, t in gait.events
        ],
        joy_presses=joy_presses,
        vel_events=vel_events,
        trigger_start_ns=trigger_start_ns,
        trigger_stop_ns=to_ns(trigger_stop_s),
        xsens_start_ns=xsens_start_ns,
        xsens_clock_ppm=xsens_ppm,
        lighting=spec.lighting,
        depth_corrupted=depth_corrupted,
        mvn_rec_date_ns=_mvn_rec_date_ns(seed, subject.subject, spec.trial, setup, xsens_start_ns),
        profile=profile.name,
        heading_disturbance=None
        if profile.is_default
        else heading_disturbance(plan, profile, extra[2]),
    )


def _joy_presses(
    gait: GaitTrajectory,
    marks_s: list[float],
    rng: np.random.Generator,
    joy: JoyModel,
    profile: SimulationProfile,
    to_ns: Callable[[float], int],
) -> list[JoyPress]:
    """The operator's presses (the profile's delay model), on the walker clock."""
    if not profile.is_default:
        joy = replace(joy, delay_mean_s=profile.joy_delay_mean_s, delay_sd_s=profile.joy_delay_sd_s)
    return [
        JoyPress(
            t_ns=to_ns(press.t_s),
            button=joy.button,
            kind=press.kind,
            transition=press.transition,
        )
        for press in record_joy(gait.transitions_s(), marks_s, rng, joy)
    ]


def _walk(
    protocol: Protocol,
    subject: SubjectProfile,
    spec: TrialSpec,
    profile: SimulationProfile,
    lead_s: float,
    tail_s: float,
    walker_rng: np.random.Generator,
    gait_rng: np.random.Generator,
    extra: list[np.random.Generator],
) -> tuple[TrajectoryPlan, GaitTrajectory]:
    """The walker's plan and the person's walk behind it (with the profile's effects)."""
    trial_gait = draw_trial_gait(subject, gait_rng, profile, extra[0])
    if not profile.is_default:
        load = float(extra[3].uniform(*profile.load_time_constant_factor))
        walker = protocol.walker
        protocol = replace(
            protocol,
            walker=replace(walker, velocity_time_constant_s=walker.velocity_time_constant_s * load),
        )
        spec = replace(spec, speed_mps=spec.speed_mps * profile.speed_factor)
    plan = plan_trajectory(
        protocol, spec, rate_hz=SCENARIO_RATE_HZ, lead_s=lead_s, tail_s=tail_s, rng=walker_rng
    )
    if trial_gait.hesitation is not None:
        where, position, duration = trial_gait.hesitation
        turn = plan.phase("turn")
        if where == "before":
            start = turn.start_s - 0.3 - 1.2 * position
        else:
            start = turn.start_s + (0.2 + 0.6 * position) * (turn.end_s - turn.start_s)
        plan = hold_motion(plan, start, duration)
        trial_gait = replace(trial_gait, hold_start_s=start, hold_delay_s=duration + HOLD_RAMP_S)
    return plan, simulate_gait(plan, subject, trial_gait, gait_rng, profile)


def _vel_events(
    plan: TrajectoryPlan, t_ns: npt.NDArray[np.int64], trial: str
) -> tuple[list[VelEvent], list[float]]:
    """VEL events as a recorder of the sampled reference sees them, and their plan times.

    The first sample carrying the new label, so that the reference arrays and the events agree
    at every event time.
    """
    vel_changes = record_vel(plan.times, plan.v_ref, plan.w_ref)
    if [label for _, label in vel_changes] != [label for _, label in plan.vel_changes]:
        raise WalkitError(
            f"VEL labels of the reference are {vel_changes}, expected {plan.vel_changes}",
            trial=trial,
        )
    events = [VelEvent(t_ns=int(t_ns[index]), label=label) for index, label in vel_changes]
    return events, [float(plan.times[index]) for index, _ in vel_changes]


def _mvn_rec_date_ns(
    seed: int, subject: str, trial: str, setup: AcquisitionSetup, xsens_start_ns: int
) -> int:
    # A stream of its own, so that adding the MVN PC clock changed no other draw.
    pc_rng = np.random.default_rng(
        np.random.SeedSequence(entropy=seed, spawn_key=(5, _number(subject), _number(trial)))
    )
    return (
        xsens_start_ns
        + setup.mvn_pc_offset_ns
        + int(pc_rng.integers(0, setup.mvn_pc_jitter_max_ns + 1))
    )


def heading_disturbance(
    plan: TrajectoryPlan, profile: SimulationProfile, rng: np.random.Generator
) -> FloatArray:
    """The magnetic disturbance of the suit's heading near the walker's motors (rad, per sample).

    A slow drift of random sign, and steps of a few degrees (raised-cosine, 0.1-0.25 s) at
    random times while the walker moves: what the heading filter does when the motors' field
    changes. They are no turn of the person.
    """
    times = plan.times
    minutes = (times - times[0]) / 60.0
    rate = float(rng.uniform(*profile.yaw_drift_deg_per_min)) * (1 if rng.random() < 0.5 else -1)
    out = np.radians(rate) * minutes
    moving = times[np.abs(plan.v_act) > 0.02]
    if len(moving) == 0:
        return np.asarray(out, dtype=np.float64)
    span_min = (moving[-1] - moving[0]) / 60.0
    for _ in range(int(rng.poisson(profile.yaw_steps_per_min * span_min))):
        at = float(rng.uniform(moving[0], moving[-1]))
        size = np.radians(float(rng.uniform(*profile.yaw_step_deg))) * (
            1 if rng.random() < 0.5 else -1
        )
        length = float(rng.uniform(*profile.yaw_step_s))
        x = np.clip((times - at) / length, 0.0, 1.0)
        out = out + size * 0.5 * (1.0 - np.cos(np.pi * x))
    return np.asarray(out, dtype=np.float64)


def turn_window_ns(scenario: TrialScenario) -> tuple[int, int]:
    """The turn's usable window for the balanced dataset: where both JOY and VEL say "turn".

    From the later of the JOY and VEL turn starts to the earlier of their ends. The JOY start
    (end) is the first press the operator meant for the turn's start (end) transition; when it
    is missing (a missed press) that side uses VEL alone.

    Args:
        scenario: a built scenario.

    Returns:
        (start_ns, end_ns) of the window.

    Raises:
        WalkitError: the scenario has no VEL turn.
    """
    turn_labels = (int(Action.TR), int(Action.TL))
    vel = scenario.vel_events
    starts = [i for i, event in enumerate(vel) if event.label in turn_labels]
    if not starts or starts[0] + 1 >= len(vel):
        raise WalkitError("no VEL turn in the scenario", trial=scenario.spec.trial)
    vel_start = vel[starts[0]].t_ns
    vel_end = vel[starts[0] + 1].t_ns

    def first_press(transition: int) -> int | None:
        times = [p.t_ns for p in scenario.joy_presses if p.transition == transition]
        return min(times) if times else None

    joy_start = first_press(1)
    joy_end = first_press(2)
    start = vel_start if joy_start is None else max(vel_start, joy_start)
    end = vel_end if joy_end is None else min(vel_end, joy_end)
    return start, end
