"""The human gait model: subjects, step timing, events, contacts, feet, pelvis, true intervals."""

from __future__ import annotations

import itertools
import math

import numpy as np
import pytest

from walkit_data.acquisition.gait import (
    GaitTrajectory,
    TrialGait,
    draw_subjects,
    draw_trial_gait,
    simulate_gait,
    step_time_s,
    true_intervals_s,
)
from walkit_data.acquisition.planner import TrajectoryPlan, plan_trajectory
from walkit_data.contracts import Action
from walkit_data.protocols import Protocol, TrialSpec, load_protocol

RATE = 240.0


@pytest.fixture(scope="module")
def protocol() -> Protocol:
    return load_protocol()


Walk = tuple[TrajectoryPlan, TrialGait, GaitTrajectory]


@pytest.fixture(scope="module")
def walks(protocol: Protocol) -> list[Walk]:
    """Every circuit x speed, walked by three subjects."""
    subjects = draw_subjects(3, seed=7)
    result = []
    for number, subject in enumerate(subjects):
        for circuit in protocol.circuits:
            for speed in protocol.speeds_mps:
                spec = TrialSpec(
                    "T01", circuit.name, circuit.direction, circuit.radius_m, speed, 1, "dim"
                )
                plan = plan_trajectory(protocol, spec, rate_hz=RATE, lead_s=0.2, tail_s=0.5)
                rng = np.random.default_rng([number, int(speed * 10), len(circuit.name)])
                trial = draw_trial_gait(subject, rng)
                result.append((plan, trial, simulate_gait(plan, subject, trial, rng)))
    return result


def test_subjects_are_plausible_reproducible_and_stable_in_n() -> None:
    subjects = draw_subjects(15, seed=3)
    assert [s.subject for s in subjects] == [f"S{i:02d}" for i in range(1, 16)]
    assert draw_subjects(15, seed=3) == subjects
    assert draw_subjects(4, seed=3) == subjects[:4]
    assert draw_subjects(15, seed=4) != subjects
    for s in subjects:
        assert s.gender in ("F", "M")
        assert 18 <= s.age <= 65
        assert 150 <= s.height_cm <= 200
        bmi = s.mass_kg / (s.height_cm / 100) ** 2
        assert 18 <= bmi <= 31
        assert 0.2 <= s.reaction_s <= 0.8
        assert 0.05 <= s.swing_height_m <= 0.10
        assert s.cadence_scale == pytest.approx(1 / s.step_length_scale)
    # between-subject variability exists
    assert np.std([s.height_cm for s in subjects]) > 3
    assert np.std([s.step_length_scale for s in subjects]) > 0.01


def test_step_time_plausible_per_speed() -> None:
    heights = np.linspace(155, 195, 9)
    at_1 = np.array([step_time_s(1.0, h) for h in heights])
    at_05 = np.array([step_time_s(0.5, h) for h in heights])
    assert np.all((at_1 >= 0.5) & (at_1 <= 0.68))  # healthy adults at 1 m/s: ~0.5-0.65 s
    assert np.all((at_05 >= 0.62) & (at_05 <= 0.95))
    assert np.all(at_05 > at_1)  # slower walking: slower steps
    assert np.all(np.diff(at_1) > 0)  # taller: longer, slower steps at the same speed


def test_heel_strikes_and_toe_offs_alternate(walks: list[Walk]) -> None:
    for _, _, gait in walks:
        for kind in ("HS", "TO"):
            feet = [foot for foot, event, _ in gait.events if event == kind]
            assert len(feet) >= 6
            assert all(a != b for a, b in itertools.pairwise(feet))
        for foot in ("L", "R"):
            sequence = [event for f, event, _ in gait.events if f == foot]
            # each swing: toe off, then heel strike, and the next toe off after that heel strike
            assert sequence[0] == "TO"
            assert sequence == ["TO", "HS"] * (len(sequence) // 2)
        times = [t for _, _, t in gait.events]
        assert times == sorted(times)


def test_steady_step_times_fit_the_speed(walks: list[Walk]) -> None:
    for plan, _, gait in walks:
        cruise = plan.phase("walk_before")
        if cruise.end_s - cruise.start_s < 2.0:
            continue
        strikes = gait.heel_strikes
        inside = strikes[(strikes > cruise.start_s + 1.0) & (strikes < cruise.end_s)]
        steps = np.diff(inside)
        assert len(steps) >= 2
        if plan.speed_mps == 1.0:
            assert np.all((steps > 0.45) & (steps < 0.75))
        if plan.speed_mps == 0.5:
            assert np.all((steps > 0.6) & (steps < 1.05))


def test_contacts_match_the_events(walks: list[Walk]) -> None:
    for _, _, gait in walks:
        contacts = gait.contacts
        times = gait.times
        assert contacts[0].all() and contacts[-1].all()  # standing at both ends
        for column, foot in ((0, "L"), (2, "R")):
            heel = contacts[:, column].astype(int)
            toe = contacts[:, column + 1].astype(int)
            heel_on = times[np.flatnonzero(np.diff(heel) == 1) + 1]
            toe_off = times[np.flatnonzero(np.diff(toe) == -1) + 1]
            strikes = np.array([t for f, e, t in gait.events if f == foot and e == "HS"])
            toe_offs = np.array([t for f, e, t in gait.events if f == foot and e == "TO"])
            # every contact onset of the heel is a heel strike of that foot (within a sample)
            assert len(heel_on) == len(strikes)
            assert np.all(np.abs(heel_on - strikes) <= 1 / RATE + 1e-9)
            assert len(toe_off) == len(toe_offs)
            assert np.all(np.abs(toe_off - toe_offs) <= 1 / RATE + 1e-9)
            # heel contact then toe contact; heel off before toe off
            heel_off = times[np.flatnonzero(np.diff(heel) == -1) + 1]
            toe_on = times[np.flatnonzero(np.diff(toe) == 1) + 1]
            assert np.all(toe_on > heel_on)
            assert np.all(heel_off < toe_off)
        # never both feet fully off the ground (walking, not running)
        left = contacts[:, 0] | contacts[:, 1]
        right = contacts[:, 2] | contacts[:, 3]
        assert np.all(left | right)


def test_double_support_is_a_fifth_of_the_stride(walks: list[Walk]) -> None:
    for plan, _, gait in walks:
        cruise = plan.phase("walk_before")
        if cruise.end_s - cruise.start_s < 2.0:
            continue
        window = (gait.times > cruise.start_s + 1.0) & (gait.times < cruise.end_s)
        left = gait.contacts[window, 0] | gait.contacts[window, 1]
        right = gait.contacts[window, 2] | gait.contacts[window, 3]
        double = np.mean(left & right)
        assert 0.14 < double < 0.26


def test_swing_foot_lifts_and_planted_foot_stays(walks: list[Walk]) -> None:
    for _, trial, gait in walks:
        for foot, column in ((gait.left_foot, 0), (gait.right_foot, 2)):
            airborne = ~(gait.contacts[:, column] | gait.contacts[:, column + 1])
            # lift per swing: 5-10 cm at the peak
            edges = np.flatnonzero(np.diff(airborne.astype(int)))
            for start, end in zip(edges[::2], edges[1::2], strict=False):
                peak = foot[start + 1 : end + 1, 2].max()
                assert 0.045 <= peak <= 0.105
                assert peak == pytest.approx(trial.swing_height_m, abs=0.01)
            flat = gait.contacts[:, column] & gait.contacts[:, column + 1]
            assert np.all(foot[flat, 2] == 0.0)
            # a flat foot does not slide
            both = flat[1:] & flat[:-1]
            assert np.abs(np.diff(foot[:, :2], axis=0)[both]).max() < 1e-12


def test_feet_and_pelvis_turn_with_the_walker(walks: list[Walk]) -> None:
    for plan, trial, gait in walks:
        turned = math.copysign(math.pi / 2, plan.turn_rate_rad_s)
        assert gait.pelvis_yaw[-1] == pytest.approx(turned, abs=math.radians(1))
        assert gait.left_foot[-1, 3] == pytest.approx(
            turned + trial.toe_out_rad, abs=math.radians(6)
        )
        assert gait.right_foot[-1, 3] == pytest.approx(
            turned - trial.toe_out_rad, abs=math.radians(6)
        )
        # before the person's turn the pelvis faces ahead (up to the stride's yaw swing)
        before = gait.times < gait.turn_start_s
        assert np.abs(gait.pelvis_yaw[before]).max() < math.radians(4)
        assert gait.turn_start_s in set(gait.heel_strikes.tolist())
        assert gait.turn_end_s in set(gait.heel_strikes.tolist())
        # turning steps: several heel strikes inside the turn
        assert (
            np.sum((gait.heel_strikes > gait.turn_start_s) & (gait.heel_strikes < gait.turn_end_s))
            >= 3
        )


def test_pelvis_holds_the_handles(walks: list[Walk]) -> None:
    for plan, trial, gait in walks:
        axle = plan.pose[:, :2]
        gap = np.hypot(*(axle - gait.pelvis_xyz[:, :2]).T)
        assert gap[0] == pytest.approx(trial.handle_distance_m, abs=1e-9)
        assert gap[-1] == pytest.approx(trial.handle_distance_m, abs=0.02)
        # the arms stretch a little when the walker leaves first, then the person catches up
        assert gap.max() < trial.handle_distance_m + 0.35
        # standing: the pelvis does not move before the first heel-off
        still = gait.times < gait.first_heel_off_s
        assert np.ptp(gait.pelvis_xyz[still, 0]) < 1e-9


def test_responses_to_the_walker(walks: list[Walk]) -> None:
    for plan, trial, gait in walks:
        onset = plan.times[np.argmax(plan.v_act >= 0.02)]
        assert gait.first_heel_off_s - onset == pytest.approx(trial.response_start_s, abs=1e-9)
        assert 0.2 <= trial.response_start_s <= 0.8
        turn = plan.phase("turn")
        # the person turns after the walker, at the first heel strike after the response
        assert gait.turn_start_s >= turn.start_s + 0.2
        previous = gait.heel_strikes[gait.heel_strikes < gait.turn_start_s][-1]
        turn_onset = plan.times[
            np.argmax(
                (plan.times >= turn.start_s)
                & (np.abs(plan.w_act) >= 0.1 * abs(plan.turn_rate_rad_s))
            )
        ]
        assert previous < turn_onset + trial.response_turn_s <= gait.turn_start_s
        # the walk ends at a heel strike after the walker has stopped
        assert gait.last_heel_strike_s == gait.heel_strikes[-1]
        assert gait.last_heel_strike_s > plan.phase("stand_after").start_s


def test_true_intervals_are_ordered_and_contiguous(walks: list[Walk]) -> None:
    for plan, _, gait in walks:
        intervals = true_intervals_s(gait, plan.direction)
        turn = Action.TR if plan.direction == "right" else Action.TL
        assert [label for label, _, _ in intervals] == [
            Action.STOP,
            Action.WALK,
            turn,
            Action.WALK,
            Action.STOP,
        ]
        for (_, _, end), (_, start, _) in itertools.pairwise(intervals):
            assert end == start
        assert all(start < end for _, start, end in intervals)
        assert intervals[0][1] == gait.times[0] and intervals[-1][2] == gait.times[-1]
        # the first WALK starts at the first heel-off: a heel leaves the ground right then
        index = int(np.searchsorted(gait.times, gait.first_heel_off_s))
        heels = gait.contacts[:, [0, 2]]
        assert heels[index - 1].all() and not heels[index].all()
