"""Turn and gait-event detection from Xsens kinematics, on hand-made signals."""

from __future__ import annotations

import math

import numpy as np

from walkit_data.labelling.gait import motion_events
from walkit_data.labelling.kinematics import quaternion_yaw, rate_turn, step_turn

S = 1_000_000_000


def test_quaternion_yaw_of_a_yaw_pitch_rotation() -> None:
    yaw, pitch = 0.7, 0.3
    qz = np.array([math.cos(yaw / 2), 0, 0, math.sin(yaw / 2)])
    qy = np.array([math.cos(pitch / 2), 0, math.sin(pitch / 2), 0])
    w1, x1, y1, z1 = qz
    w2, x2, y2, z2 = qy
    q = np.array(
        [
            [
                w1 * w2 - x1 * x2 - y1 * y2 - z1 * z2,
                w1 * x2 + x1 * w2 + y1 * z2 - z1 * y2,
                w1 * y2 - x1 * z2 + y1 * w2 + z1 * x2,
                w1 * z2 + x1 * y2 - y1 * x2 + z1 * w2,
            ]
        ]
    )
    assert abs(quaternion_yaw(q)[0] - yaw) < 1e-12


def test_step_turn_finds_first_and_last_turning_steps_despite_swing() -> None:
    hs = (np.arange(24) * 0.5 * S).astype(np.int64)
    feet = ["L" if i % 2 == 0 else "R" for i in range(24)]
    heading = np.zeros(24)
    heading[6:12] = np.radians(15.0) * np.arange(1, 7)  # steps 5..10 turn 15 degrees each
    heading[12:] = np.radians(90.0)
    swing = np.radians(2.0) * np.array([1 if f == "L" else -1 for f in feet])
    turn = step_turn(
        hs, feet, -(heading + swing), -1.0, 4 * S, 7 * S, (2 * S, 4 * S), (4 * S, 7 * S)
    )
    assert turn is not None
    assert turn.start_ns == hs[5] and turn.end_ns == hs[11]
    assert abs(turn.angle_rad + math.radians(90.0)) < 1e-9
    # the other way round it is no right turn
    assert step_turn(hs, feet, heading, -1.0, 4 * S, 7 * S, (2 * S, 4 * S), (4 * S, 7 * S)) is None


def test_rate_turn_half_height_points() -> None:
    t = (np.arange(0, 20, 1 / 60) * S).astype(np.int64)
    ts = t / S
    rate = np.interp(ts, [0, 8, 9, 13, 14, 20], [0, 0, 0.3, 0.3, 0, 0])
    heading = np.cumsum(rate) / 60
    rise, fall = rate_turn(t, heading, (2 * S, 19 * S), +1.0, stride_s=1.0)
    assert abs(rise / S - 8.5) < 0.03 and abs(fall / S - 13.5) < 0.03


def test_motion_events_from_minimum_jerk_swings() -> None:
    rate = 60.0
    t = (np.arange(0, 6, 1 / rate) * S).astype(np.int64)
    ts = t / S
    x = np.zeros(len(t))
    swings = [(1.0, 1.5), (3.0, 3.4)]  # (toe off, heel strike) in s
    pos = 0.0
    for to, hs in swings:
        u = np.clip((ts - to) / (hs - to), 0, 1)
        step = u**3 * (10 - 15 * u + 6 * u**2) * 0.8
        x = np.where(ts >= to, pos + step, x)
        pos += 0.8
    xyz = np.column_stack([x, np.zeros(len(t)), np.zeros(len(t))])
    ev = motion_events(t, {"L": xyz}, [(0, len(t))])
    to_s = ev.loc[ev["event"] == "TO", "t_ns"].to_numpy() / S
    hs_s = ev.loc[ev["event"] == "HS", "t_ns"].to_numpy() / S
    # one event per swing edge, within 1.5 Xsens samples (25 ms) of the true one
    assert len(to_s) == 2 and len(hs_s) == 2, ev
    assert np.abs(to_s - [to for to, _ in swings]).max() <= 1.5 / rate
    assert np.abs(hs_s - [hs for _, hs in swings]).max() <= 1.5 / rate
