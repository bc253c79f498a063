"""A small synthetic TrialScenario for the sensor-model tests (independent of the physics model)."""

from __future__ import annotations

from pathlib import Path

import numpy as np

from walkit_data.acquisition.scenario import (
    SCENARIO_RATE_HZ,
    GaitEvent,
    Interval,
    JoyPress,
    SubjectProfile,
    TrialScenario,
    VelEvent,
)
from walkit_data.contracts import NS_PER_S, Action
from walkit_data.protocols import TrialSpec

WHEEL_SEPARATION_M = 0.54


def synthetic_subject(number: int = 1) -> SubjectProfile:
    """A fixed participant."""
    return SubjectProfile(
        subject=f"S{number:02d}",
        gender="F",
        age=30,
        height_cm=170.0,
        mass_kg=65.0,
        step_length_scale=1.0,
        cadence_scale=1.0,
        reaction_s=0.4,
    )


def synthetic_scenario(
    *,
    direction: str = "right",
    radius_m: float = 0.7,
    speed_mps: float = 0.7,
    stand_s: float = 1.5,
    straight_m: float = 1.0,
    start_ns: int = 1_700_000_000 * NS_PER_S,
    depth_corrupted: bool = False,
    lighting: str = "daylight",
) -> TrialScenario:
    """A short trial: stand, walk, quarter turn, walk, stand (about 12 s at 240 Hz).

    The walker's reference is piecewise constant (no ramps), the person follows 0.5 m behind
    with a simple alternating gait; enough structure for the sensor models and writers.
    """
    rate = SCENARIO_RATE_HZ
    turn_s = (np.pi / 2) * radius_m / speed_mps
    walk_s = straight_m / speed_mps
    bounds = np.cumsum([0.0, stand_s, walk_s, turn_s, walk_s, stand_s])
    n = round(bounds[-1] * rate) + 1
    t = np.arange(n) / rate
    sign = -1.0 if direction == "right" else 1.0
    moving = (t >= bounds[1]) & (t < bounds[4])
    turning = (t >= bounds[2]) & (t < bounds[3])
    v = np.where(moving, speed_mps, 0.0)
    w = np.where(turning, sign * speed_mps / radius_m, 0.0)
    dt = 1.0 / rate
    heading = np.concatenate([[0.0], np.cumsum(w[:-1]) * dt])
    xy = np.zeros((n, 2))
    xy[1:, 0] = np.cumsum(v[:-1] * np.cos(heading[:-1])) * dt
    xy[1:, 1] = np.cumsum(v[:-1] * np.sin(heading[:-1])) * dt
    distance = np.concatenate([[0.0], np.cumsum(v[:-1]) * dt])
    half = WHEEL_SEPARATION_M / 2
    back = np.stack([np.cos(heading), np.sin(heading)], axis=1)
    left = np.stack([-np.sin(heading), np.cos(heading)], axis=1)
    pelvis_xy = xy - 0.55 * back
    pelvis = np.column_stack([pelvis_xy, np.full(n, 0.9)])

    # Alternating gait: each foot swings half of a 1.1 s stride while walking.
    stride_s = 1.1
    phase = np.where(moving, ((t - bounds[1]) % stride_s) / stride_s, 0.0)
    feet = []
    contacts = np.ones((n, 4), dtype=bool)
    events: list[GaitEvent] = []
    for side, offset, (heel, toe) in (("L", 0.0, (0, 1)), ("R", 0.5, (2, 3))):
        local = (phase + offset) % 1.0
        swing = moving & (local < 0.4)
        lift = np.where(swing, 0.08 * np.sin(np.pi * local / 0.4), 0.0)
        stride_pos = np.where(swing, 0.25 * np.cos(np.pi * local / 0.4), 0.0)
        lateral = 0.1 if side == "L" else -0.1
        foot_xy = pelvis_xy + lateral * left + stride_pos[:, None] * back
        feet.append(np.column_stack([foot_xy, 0.07 + lift, heading]))
        contacts[swing, heel] = False
        contacts[swing, toe] = False
        edges = np.flatnonzero(np.diff(swing.astype(np.int8)))
        for edge in edges:
            kind = "TO" if swing[edge + 1] else "HS"
            events.append(GaitEvent(side, kind, start_ns + round(t[edge + 1] * NS_PER_S)))
    events.sort(key=lambda event: event.t_ns)

    turn_label = Action.TR if direction == "right" else Action.TL
    labels = (Action.STOP, Action.WALK, turn_label, Action.WALK, Action.STOP)
    t_ns = start_ns + np.round(t * NS_PER_S).astype(np.int64)
    edges_ns = [start_ns + round(b * NS_PER_S) for b in bounds]
    edges_ns[-1] = int(t_ns[-1])
    person_ns = [edges_ns[0], *(e + 300_000_000 for e in edges_ns[1:5]), edges_ns[5]]
    intervals = [
        Interval(int(label), person_ns[i], person_ns[i + 1]) for i, label in enumerate(labels)
    ]
    joy = [JoyPress(e + 600_000_000, 0, "normal") for e in edges_ns[1:5]]
    vel = [VelEvent(e, int(labels[i + 1])) for i, e in enumerate(edges_ns[1:5])]
    spec = TrialSpec(
        trial="T01",
        circuit=f"{direction}-tight",
        direction=direction,
        radius_m=radius_m,
        speed_mps=speed_mps,
        repetition=1,
        lighting=lighting,
    )
    return TrialScenario(
        spec=spec,
        subject=synthetic_subject(),
        t_ns=t_ns,
        walker_xy=xy,
        walker_heading=heading,
        walker_distance=distance,
        v_ref=v,
        w_ref=w,
        v_meas=v,
        w_meas=w,
        wheel_left=v - half * w,
        wheel_right=v + half * w,
        pelvis_xyz=pelvis,
        pelvis_yaw=heading.copy(),
        left_foot=feet[0],
        right_foot=feet[1],
        contacts=contacts,
        intervals=intervals,
        gait_events=events,
        joy_presses=joy,
        vel_events=vel,
        trigger_start_ns=start_ns + 200_000_000,
        trigger_stop_ns=int(t_ns[-1]) - 300_000_000,
        xsens_start_ns=start_ns + 200_000_000 + 21_000_000,
        xsens_clock_ppm=30.0,
        lighting=lighting,
        depth_corrupted=depth_corrupted,
    )


SHORT_PROTOCOL = """\
# A quick protocol for tests: the WALKit circuits with short standing and walking phases.
extends = "walkit"
name = "walkit-test-short"
repetitions = 1
speeds_mps = [1.0]

[phases]
standing_before_s = 2.0
walk_before_m = 1.5
walk_after_m = 1.5
standing_after_s = 2.0
"""


def write_short_protocol(folder: Path) -> Path:
    """A protocol file whose trials last about 15 s (4 trials per subject)."""
    path = folder / "short.toml"
    path.write_text(SHORT_PROTOCOL, encoding="utf-8")
    return path
