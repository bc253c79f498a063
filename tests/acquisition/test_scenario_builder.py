"""build_scenario: reproducibility, timing draws, intervals, and the turn windows of 15 subjects."""

from __future__ import annotations

import dataclasses
import itertools

import numpy as np
import pytest

from walkit_data.acquisition.gait import draw_subjects
from walkit_data.acquisition.scenario import SCENARIO_RATE_HZ, TrialScenario
from walkit_data.acquisition.scenario_builder import (
    build_scenario,
    draw_setup,
    turn_window_ns,
)
from walkit_data.contracts import (
    DATASET_RATE_HZ,
    NS_PER_MS,
    NS_PER_S,
    SEQUENCE_LENGTH,
    Action,
    expected_actions,
)
from walkit_data.protocols import Protocol, load_protocol, schedule_for_subject

SEED = 0
START_NS = 1_700_000_000 * NS_PER_S
MARGIN_FRAMES = 3
NEEDED_S = (SEQUENCE_LENGTH + 2 * MARGIN_FRAMES) / DATASET_RATE_HZ  # 40 frames + 3 each side


@pytest.fixture(scope="module")
def protocol() -> Protocol:
    return load_protocol()


ARRAYS = tuple(
    f.name
    for f in dataclasses.fields(TrialScenario)
    if f.name not in ("spec", "subject", "intervals", "gait_events", "joy_presses", "vel_events")
    and f.type in ("IntArray", "FloatArray", "BoolArray")
)


@dataclasses.dataclass(frozen=True)
class VelSample:
    """The reference around one VEL event: the event's sample and the one before."""

    on_grid: bool
    v: tuple[float, float]
    w: tuple[float, float]


def light(scenario: TrialScenario) -> tuple[TrialScenario, list[VelSample]]:
    """The scenario without its big arrays (360 full ones would take ~600 MB)."""
    samples = []
    for event in scenario.vel_events:
        index = int(scenario.sample_index(event.t_ns))
        samples.append(
            VelSample(
                on_grid=bool(scenario.t_ns[index] == event.t_ns),
                v=(float(scenario.v_ref[index - 1]), float(scenario.v_ref[index])),
                w=(float(scenario.w_ref[index - 1]), float(scenario.w_ref[index])),
            )
        )
    small = {name: getattr(scenario, name)[[0, -1]] for name in ARRAYS}
    return dataclasses.replace(scenario, **small), samples


@pytest.fixture(scope="module")
def acquisition_with_vel(protocol: Protocol) -> list[tuple[TrialScenario, list[VelSample]]]:
    """A 15-subject acquisition's 360 scenarios (no rendering), arrays dropped."""
    setup = draw_setup(SEED)
    scenarios = []
    for number, subject in enumerate(draw_subjects(15, SEED), start=1):
        for spec in schedule_for_subject(protocol, number, SEED):
            scenario = build_scenario(
                protocol, subject, spec, setup=setup, seed=SEED, start_ns=START_NS
            )
            scenarios.append(light(scenario))
    return scenarios


@pytest.fixture(scope="module")
def acquisition(acquisition_with_vel) -> list[TrialScenario]:
    return [scenario for scenario, _ in acquisition_with_vel]


@pytest.fixture(scope="module")
def one_subject(protocol: Protocol) -> list[TrialScenario]:
    """The 24 full scenarios of one subject."""
    setup = draw_setup(SEED)
    subject = draw_subjects(1, SEED)[0]
    return [
        build_scenario(protocol, subject, spec, setup=setup, seed=SEED, start_ns=START_NS)
        for spec in schedule_for_subject(protocol, 1, SEED)
    ]


def equal_scenarios(a: TrialScenario, b: TrialScenario) -> bool:
    for field in dataclasses.fields(TrialScenario):
        left, right = getattr(a, field.name), getattr(b, field.name)
        if isinstance(left, np.ndarray):
            if left.shape != right.shape or not np.array_equal(left, right):
                return False
        elif left != right:
            return False
    return True


def test_every_turn_window_holds_a_sequence_plus_margins(
    acquisition: list[TrialScenario],
) -> None:
    assert len(acquisition) == 360
    windows = []
    for scenario in acquisition:
        start, end = turn_window_ns(scenario)
        windows.append(((end - start) / NS_PER_S, scenario.subject.subject, scenario.spec.trial))
    shortest = min(windows)
    print(f"shortest usable turn window: {shortest[0]:.3f} s ({shortest[1]} {shortest[2]})")
    assert shortest[0] >= NEEDED_S, shortest


def test_window_uses_vel_alone_when_the_joy_mark_is_missing(
    acquisition: list[TrialScenario],
) -> None:
    scenario = acquisition[0]
    vel = [event.t_ns for event in scenario.vel_events]
    kept = [press for press in scenario.joy_presses if press.transition not in (1, 2)]
    no_turn_marks = dataclasses.replace(scenario, joy_presses=kept)
    assert turn_window_ns(no_turn_marks) == (vel[1], vel[2])
    start, end = turn_window_ns(scenario)
    assert vel[1] <= start < end <= vel[2]


def test_intervals_are_the_five_actions_contiguous(acquisition: list[TrialScenario]) -> None:
    for scenario in acquisition:
        labels = tuple(interval.label for interval in scenario.intervals)
        assert labels == tuple(int(a) for a in expected_actions(scenario.spec.direction))
        assert scenario.intervals[0].start_ns == scenario.start_ns
        assert scenario.intervals[-1].end_ns == scenario.end_ns
        for a, b in itertools.pairwise(scenario.intervals):
            assert a.end_ns == b.start_ns
        assert all(i.start_ns < i.end_ns for i in scenario.intervals)
        strikes = {e.t_ns for e in scenario.gait_events if e.event == "HS"}
        # the turn starts and ends, and the walk ends, at heel strikes
        assert {i.start_ns for i in scenario.intervals[2:]} <= strikes


def test_vel_events_lead_the_person_and_agree_with_the_reference(
    acquisition_with_vel,
) -> None:
    for scenario, samples in acquisition_with_vel:
        vel = scenario.vel_events
        turn = Action.TR if scenario.spec.direction == "right" else Action.TL
        assert [e.label for e in vel] == [Action.WALK, turn, Action.WALK, Action.STOP]
        for event, interval, sample in zip(vel, scenario.intervals[1:], samples, strict=True):
            # the reference changes before the person's movement does
            assert event.t_ns < interval.start_ns
            # the event is the first reference sample with the new label
            assert sample.on_grid
            if event.label == Action.WALK and sample.w == (0.0, 0.0):
                assert sample.v[0] == 0 and sample.v[1] > 0
            elif event.label == turn:
                assert sample.w[0] == 0 and abs(sample.w[1]) > 0
            elif event.label == Action.WALK:
                assert abs(sample.w[0]) > 0 and sample.w[1] == 0
            else:
                assert sample.v[0] > 0 and sample.v[1] == 0


def test_scenario_sampling_grid(one_subject: list[TrialScenario]) -> None:
    for scenario in one_subject:
        assert np.all(np.diff(scenario.t_ns) > 0)
        assert np.allclose(np.diff(scenario.t_ns), NS_PER_S / SCENARIO_RATE_HZ, atol=1)


def test_joy_presses_follow_the_transitions(acquisition: list[TrialScenario]) -> None:
    delays = []
    for scenario in acquisition:
        bounds = [i.start_ns for i in scenario.intervals[1:]]
        vel = [e.t_ns for e in scenario.vel_events]
        for press in scenario.joy_presses:
            assert press.kind in ("normal", "early", "double") and press.button == 0
            if press.kind == "normal":
                delays.append((press.t_ns - bounds[press.transition]) / NS_PER_S)
            elif press.kind == "early":
                assert press.t_ns == vel[press.transition]
    delays_array = np.array(delays)
    assert delays_array.min() >= 0.12
    assert delays_array.mean() == pytest.approx(0.31, abs=0.02)


def test_trigger_xsens_and_sensor_draws(protocol: Protocol, acquisition) -> None:
    setup = draw_setup(SEED)
    assert 5 * NS_PER_MS <= setup.xsens_latency_ns <= 40 * NS_PER_MS
    latencies = np.array([s.xsens_start_ns - s.trigger_start_ns for s in acquisition])
    jitter = (latencies - setup.xsens_latency_ns) / NS_PER_MS
    assert abs(jitter.mean()) < 0.3 and 0.8 < jitter.std() < 1.2
    ppm = np.array([s.xsens_clock_ppm for s in acquisition])
    assert np.abs(ppm).max() <= 50 and ppm.std() > 20
    corrupted = sum(s.depth_corrupted for s in acquisition)
    assert 18 <= corrupted <= 54  # 10 % of 360, binomial +- 4.5 sigma
    for s in acquisition:
        assert s.start_ns == START_NS
        assert START_NS + 0.1 * NS_PER_S <= s.trigger_start_ns <= START_NS + 0.3 * NS_PER_S
        assert s.trigger_stop_ns is not None
        assert s.trigger_start_ns < s.intervals[1].start_ns
        assert s.intervals[-1].start_ns < s.trigger_stop_ns < s.end_ns
        assert s.lighting == s.spec.lighting
        # 10 s standing after the stop reference, then the stop edge
        stop_ref = s.vel_events[-1].t_ns
        assert s.trigger_stop_ns - stop_ref == pytest.approx(
            protocol.phases.standing_after_s * NS_PER_S, abs=NS_PER_S / SCENARIO_RATE_HZ
        )
    setups = [draw_setup(seed).xsens_latency_ns for seed in range(200)]
    assert min(setups) >= 5 * NS_PER_MS and max(setups) <= 40 * NS_PER_MS
    assert np.std(setups) > 5 * NS_PER_MS


def test_array_shapes_and_contacts_match_events(one_subject: list[TrialScenario]) -> None:
    for scenario in one_subject:
        n = len(scenario.t_ns)
        assert scenario.walker_xy.shape == (n, 2) and scenario.pelvis_xyz.shape == (n, 3)
        assert scenario.left_foot.shape == (n, 4) and scenario.contacts.shape == (n, 4)
        for column, foot in ((0, "L"), (2, "R")):
            onsets = scenario.t_ns[
                np.flatnonzero(np.diff(scenario.contacts[:, column].astype(int)) == 1) + 1
            ]
            strikes = np.array(
                [e.t_ns for e in scenario.gait_events if e.foot == foot and e.event == "HS"]
            )
            assert len(onsets) == len(strikes)
            assert np.abs(onsets - strikes).max() <= NS_PER_S / SCENARIO_RATE_HZ
        assert np.all(np.diff(scenario.walker_distance) >= 0)
        assert scenario.walker_distance[-1] > 6.0


def test_same_seed_same_scenario_and_different_seeds_differ(protocol: Protocol) -> None:
    subjects = draw_subjects(2, seed=5)
    spec = schedule_for_subject(protocol, 1, 5)[0]
    setup = draw_setup(5)

    def build(seed: int, subject=subjects[0], trial_spec=spec):
        return build_scenario(
            protocol, subject, trial_spec, setup=setup, seed=seed, start_ns=START_NS
        )

    first = build(5)
    assert equal_scenarios(first, build(5))
    other_seed = build(6)
    assert not equal_scenarios(first, other_seed)
    assert first.xsens_clock_ppm != other_seed.xsens_clock_ppm
    assert first.intervals != other_seed.intervals
    other_trial = build(5, trial_spec=dataclasses.replace(spec, trial="T02"))
    assert first.intervals != other_trial.intervals
    other_subject = build(5, subject=subjects[1])
    assert not np.array_equal(first.left_foot, other_subject.left_foot)
