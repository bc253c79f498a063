"""The automatic trajectory mode: eq. 3.1, ICC turns, limits, distances, the plan command."""

from __future__ import annotations

import dataclasses
import math
import subprocess
import sys

import numpy as np
import pandas as pd
import pytest
from typer.testing import CliRunner

from walkit_data.acquisition.planner import (
    PlannerError,
    TrajectoryPlan,
    plan_to_frame,
    plan_trajectory,
)
from walkit_data.acquisition.recorders import record_vel
from walkit_data.cli import app
from walkit_data.contracts import Action
from walkit_data.protocols import Protocol, TrialSpec, default_protocol_path, load_protocol

RATE = 240.0


@pytest.fixture(scope="module")
def protocol() -> Protocol:
    return load_protocol()


def spec_for(protocol: Protocol, circuit: str, speed: float) -> TrialSpec:
    chosen = protocol.circuit(circuit)
    return TrialSpec("T01", chosen.name, chosen.direction, chosen.radius_m, speed, 1, "dim")


def all_plans(protocol: Protocol) -> list[TrajectoryPlan]:
    return [
        plan_trajectory(
            protocol,
            spec_for(protocol, circuit.name, speed),
            rate_hz=RATE,
            lead_s=0.2,
            tail_s=0.5,
            rng=np.random.default_rng(1),
        )
        for circuit in protocol.circuits
        for speed in protocol.speeds_mps
    ]


@pytest.fixture(scope="module")
def plans(protocol: Protocol) -> list[TrajectoryPlan]:
    return all_plans(protocol)


def test_wheel_velocities_follow_eq_3_1(plans: list[TrajectoryPlan]) -> None:
    for plan in plans:
        half = plan.wheel_separation_m / 2
        matrix = np.array([[1.0, -half], [1.0, half]])
        expected = matrix @ np.vstack([plan.v_ref, plan.w_ref])
        assert np.max(np.abs(plan.wheel_left - expected[0])) < 1e-9
        assert np.max(np.abs(plan.wheel_right - expected[1])) < 1e-9


def test_every_turn_sample_rotates_about_the_icc_at_the_radius(plans: list[TrajectoryPlan]) -> None:
    for plan in plans:
        turning = plan.w_ref != 0
        assert turning.sum() > 4 * RATE  # a turn of several seconds
        ratio = np.abs(plan.v_ref[turning] / plan.w_ref[turning])
        assert np.max(np.abs(ratio - plan.radius_m)) < 1e-9
        expected_sign = -1.0 if plan.direction == "right" else 1.0
        assert np.all(np.sign(plan.w_ref[turning]) == expected_sign)
        # eq. 3.2 in the turn: wheels at w (R -/+ l/2)
        w = plan.w_ref[turning]
        half = plan.wheel_separation_m / 2
        radius = expected_sign * plan.radius_m  # signed radius: ICC to the left is positive
        assert np.allclose(plan.wheel_left[turning], w * (radius - half), atol=1e-9)
        assert np.allclose(plan.wheel_right[turning], w * (radius + half), atol=1e-9)
        # every reference pose of the turn is R from the ICC
        pose = plan.pose_ref[turning]
        distance = np.hypot(pose[:, 0] - plan.icc_xy[0], pose[:, 1] - plan.icc_xy[1])
        assert np.max(np.abs(distance - plan.radius_m)) < 2e-3


def test_turn_rate_is_capped_and_speed_follows_radius(protocol: Protocol) -> None:
    cap = protocol.walker.max_angular_velocity_rad_s
    for plan in all_plans(protocol):
        w = np.abs(plan.w_ref).max()
        assert w <= cap + 1e-12
        assert w == pytest.approx(min(plan.speed_mps / plan.radius_m, cap))
        assert plan.v_ref.max() == pytest.approx(plan.speed_mps)


def test_acceleration_limits(protocol: Protocol, plans: list[TrajectoryPlan]) -> None:
    walker = protocol.walker
    for plan in plans:
        dv_ref = np.abs(np.diff(plan.v_ref)) * RATE
        assert dv_ref.max() <= walker.max_linear_acceleration_mps2 * (1 + 1e-9)
        # the walker's actual motion respects both limits (the reference w steps at the ICC turn)
        assert np.abs(np.diff(plan.v_act)).max() * RATE <= walker.max_linear_acceleration_mps2 * (
            1 + 1e-6
        )
        assert np.abs(
            np.diff(plan.w_act)
        ).max() * RATE <= walker.max_angular_acceleration_rad_s2 * (1 + 1e-6)


def test_distances_and_turn_angle_from_the_reference_pose(
    protocol: Protocol, plans: list[TrajectoryPlan]
) -> None:
    for plan in plans:
        turn = plan.phase("turn")
        times = plan.times
        start = int(np.searchsorted(times, plan.phases[0].end_s))
        turn_start = int(np.searchsorted(times, turn.start_s))
        turn_end = int(np.searchsorted(times, turn.end_s))
        stop = int(np.searchsorted(times, plan.phase("stand_after").start_s))
        pose = plan.pose_ref
        first = np.hypot(*(pose[turn_start, :2] - pose[start, :2]))
        second = np.hypot(*(pose[stop, :2] - pose[turn_end, :2]))
        assert first == pytest.approx(protocol.phases.walk_before_m, abs=0.01)
        assert second == pytest.approx(protocol.phases.walk_after_m, abs=0.01)
        turned = math.degrees(pose[turn_end, 2] - pose[turn_start, 2])
        expected = -90.0 if plan.direction == "right" else 90.0
        assert turned == pytest.approx(expected, abs=0.5)
        # the second straight is straight: heading constant after the turn
        assert np.ptp(pose[turn_end:, 2]) < 1e-9
        # standing phases really stand
        assert np.all(plan.v_ref[times < plan.phases[0].end_s] == 0)
        assert plan.phases[0].end_s == pytest.approx(protocol.phases.standing_before_s)
        after = plan.phase("stand_after")
        assert after.end_s - after.start_s == pytest.approx(protocol.phases.standing_after_s)


def test_measured_motion_lags_the_reference(plans: list[TrajectoryPlan]) -> None:
    for plan in plans:
        start = plan.phases[0].end_s
        onset_ref = plan.times[np.argmax(plan.v_ref > 0.05)]
        onset_act = plan.times[np.argmax(plan.v_act > 0.05)]
        assert onset_ref >= start
        assert onset_act - onset_ref > 0.1  # a 0.3 s lag shows up as a delayed response
        # the encoders add noise, but around the actual motion
        residual = plan.v_meas - plan.v_act
        assert 0 < residual.std() < 0.02


def test_vel_changes_match_the_sampled_reference(plans: list[TrajectoryPlan]) -> None:
    for plan in plans:
        recorded = record_vel(plan.times, plan.v_ref, plan.w_ref)
        assert [label for _, label in recorded] == [label for _, label in plan.vel_changes]
        for (index, _), (t_change, _) in zip(recorded, plan.vel_changes, strict=True):
            assert 0 <= plan.times[index] - t_change <= 1 / RATE + 1e-9
        turn_label = Action.TR if plan.direction == "right" else Action.TL
        assert [label for _, label in plan.vel_changes] == [
            Action.WALK,
            turn_label,
            Action.WALK,
            Action.STOP,
        ]


def test_a_lower_angular_limit_lengthens_the_turn(protocol: Protocol) -> None:
    slow = dataclasses.replace(
        protocol, walker=dataclasses.replace(protocol.walker, max_angular_velocity_rad_s=0.2)
    )
    spec = spec_for(protocol, "right-tight", 0.7)
    fast_plan = plan_trajectory(protocol, spec)
    slow_plan = plan_trajectory(slow, spec)
    assert slow_plan.turn_duration_s == pytest.approx((math.pi / 2) / 0.2)
    assert slow_plan.turn_duration_s > fast_plan.turn_duration_s
    assert slow_plan.turn_speed_mps == pytest.approx(0.2 * 0.7)


def test_bad_speed_is_refused(protocol: Protocol) -> None:
    spec = dataclasses.replace(spec_for(protocol, "left-wide", 0.5), speed_mps=0.0)
    with pytest.raises(PlannerError, match="speed must be positive"):
        plan_trajectory(protocol, spec)


def test_plan_to_frame_has_one_row_per_sample(plans: list[TrajectoryPlan]) -> None:
    plan = plans[0]
    frame = plan_to_frame(plan)
    assert len(frame) == len(plan.times)
    assert frame["phase"].iloc[0] == "stand_before"
    assert frame["phase"].iloc[-1] == "stand_after"
    turning = frame["phase"] == "turn"
    assert np.all(frame.loc[turning, "w_ref"] != 0)
    assert set(frame["phase"]) >= {"stand_before", "accelerate", "turn", "decelerate"}


def test_plan_command_writes_csv_and_png(tmp_path) -> None:
    out = tmp_path / "plan"
    result = CliRunner().invoke(
        app, ["plan", "--circuit", "right-tight", "--speed", "0.7", "--out", str(out)]
    )
    assert result.exit_code == 0, result.output
    frame = pd.read_csv(out / "plan.csv")
    turning = frame["w_ref"] != 0
    assert np.allclose(np.abs(frame.loc[turning, "v_ref"] / frame.loc[turning, "w_ref"]), 0.7)
    assert (frame.loc[turning, "w_ref"] < 0).all()
    png = (out / "plan.png").read_bytes()
    assert png.startswith(b"\x89PNG\r\n\x1a\n") and len(png) > 20_000
    assert not list(out.glob("*.tmp"))


@pytest.mark.parametrize(
    ("arguments", "option"),
    [
        (["--circuit", "right-narrow", "--speed", "0.7"], "--circuit"),
        (["--circuit", "right-tight", "--speed", "0"], "--speed"),
        (["--circuit", "right-tight", "--speed", "-0.5"], "--speed"),
    ],
)
def test_plan_command_names_the_bad_option(tmp_path, arguments: list[str], option: str) -> None:
    result = CliRunner().invoke(app, ["plan", *arguments, "--out", str(tmp_path / "p")])
    assert result.exit_code == 2  # a usage error
    assert f"Invalid value for {option}" in result.output
    assert not (tmp_path / "p").exists()


def test_plan_command_error_is_one_line_without_traceback(tmp_path) -> None:
    completed = subprocess.run(
        [
            sys.executable,
            "-c",
            "from walkit_data.cli import main; main()",
            "plan",
            "--circuit",
            "nowhere",
            "--speed",
            "0.7",
            "--out",
            str(tmp_path / "p"),
        ],
        capture_output=True,
        text=True,
        check=False,
    )
    assert completed.returncode == 2  # a usage error, in click's panel
    assert "Invalid value for --circuit: unknown circuit 'nowhere'" in completed.stderr
    assert "Traceback" not in completed.stderr


def test_plan_command_uses_the_given_protocol(tmp_path) -> None:
    text = default_protocol_path().read_text(encoding="utf-8")
    limit = "max_angular_velocity_rad_s = "
    start = text.index(limit)
    end = text.index("\n", start)
    custom = tmp_path / "slow.toml"
    custom.write_text(text[:start] + limit + "0.2" + text[end:], encoding="utf-8")
    out = tmp_path / "plan"
    result = CliRunner().invoke(
        app,
        ["plan", "-c", "left-wide", "--speed", "1.0", "--protocol", str(custom), "-o", str(out)],
    )
    assert result.exit_code == 0, result.output
    frame = pd.read_csv(out / "plan.csv")
    assert frame["w_ref"].max() == pytest.approx(0.2)
    assert frame["w_ref"].min() == 0.0  # a left turn: w > 0 only
    turning = frame["w_ref"] > 0
    assert np.allclose(frame.loc[turning, "v_ref"], 0.3)
