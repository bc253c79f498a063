"""Test-side builder of synced trials (docs/contracts.md, docs/internals.md) with a known truth.

It writes frames.parquet, events.parquet, xsens.parquet and sync.json of one trial, from a small
gait model: walker reference (v, w) with ramps, a person who starts, turns and stops some
hundreds of ms after the walker, turns initiated and ended at a heel strike, Xsens contacts at
60 Hz with ±1 sample detection jitter, optional contact dropouts / frozen contacts, JOY presses
with late / early / double / missed faults, and a pelvis yaw that turns 90° between the true
turn start and end. The truth is returned (never written where labelling could read it).
"""

from __future__ import annotations

import json
import math
from dataclasses import dataclass, field
from pathlib import Path

import numpy as np
import pandas as pd

NS = 1_000_000_000
T0_NS = 1_700_000_000 * NS


@dataclass
class FactorySpec:
    direction: str = "right"
    radius_m: float = 1.5
    speed_mps: float = 0.7
    seed: int = 0
    step_s: float = 0.55
    reaction_s: tuple[float, float, float] = (0.45, 0.5, 0.35)  # walk start, turn, stop
    joy_delay_s: tuple[float, float, float, float] = (0.3, 0.3, 0.3, 0.3)
    joy_faults: dict[int, str] = field(default_factory=dict)  # k -> early|double|missed|extra
    dropout: tuple[float, float] | None = None  # (start offset from turn start s, duration s)
    frozen: tuple[float, float] | None = None  # same, contacts frozen at 1 1 1 1
    angular_velocity: bool = True  # write Pelvis_angularVelocity_z (else only quaternions)
    xsens: bool = True
    contact_jitter: bool = True
    dropped_frames: tuple[int, ...] = ()
    sway_deg: float = 1.5  # pelvis yaw oscillation with the stride


@dataclass
class FactoryTruth:
    intervals: list[tuple[int, int, int]]  # label, start_ns, end_ns
    gait_events: pd.DataFrame  # foot, event, t_ns
    transitions_ns: list[int]
    presses_ns: list[int]
    vel_ns: list[int]

    @property
    def transitions(self) -> list[int]:
        return self.transitions_ns


def _trapezoid(t: np.ndarray, t0: float, t1: float, ramp: float, height: float) -> np.ndarray:
    up = np.clip((t - t0) / ramp, 0, 1)
    down = np.clip((t1 - t) / ramp, 0, 1)
    return height * np.minimum(up, down)


def build_synced_trial(root: Path, subject: str, trial: str, spec: FactorySpec) -> FactoryTruth:
    """Write one synced trial under root/subject/trial and return its truth."""
    rng = np.random.default_rng(spec.seed)
    out = root / subject / trial
    out.mkdir(parents=True, exist_ok=True)
    sign = -1.0 if spec.direction == "right" else 1.0
    speed = spec.speed_mps
    acc = 0.5
    w_turn = 0.3
    ramp_v = speed / acc
    ramp_w = w_turn / 0.5

    # --- walker reference (times in s from the trial start)
    t_walk_v = 10.0
    t_turn_v = t_walk_v + ramp_v + 3.0 / speed
    turn_hold = (math.pi / 2) / w_turn - ramp_w
    t_turn_end_v = t_turn_v + 2 * ramp_w + turn_hold
    t_decel = t_turn_end_v + 3.0 / speed
    t_stop_v = t_decel + ramp_v
    t_end = t_stop_v + 10.0
    v_turn = w_turn * spec.radius_m

    def v_of(t: np.ndarray) -> np.ndarray:
        v = np.clip((t - t_walk_v) / ramp_v, 0, 1) * speed
        turning = _trapezoid(t, t_turn_v, t_turn_end_v, ramp_w, 1.0)
        v = v + (v_turn - speed) * turning
        down = np.clip((t_stop_v - t) / ramp_v, 0, 1)
        return np.where(t >= t_decel, speed * down, v)

    def w_of(t: np.ndarray) -> np.ndarray:
        return sign * _trapezoid(t, t_turn_v, t_turn_end_v, ramp_w, w_turn)

    # --- person: heel strikes every step, alternating feet
    t_start = t_walk_v + spec.reaction_s[0]
    step = spec.step_s
    stride = 2 * step
    h1 = t_start + 0.6
    n_steps = int((t_stop_v + 3 - h1) / step) + 2
    hs_all = h1 + step * np.arange(n_steps)
    turn_start = float(hs_all[np.searchsorted(hs_all, t_turn_v + spec.reaction_s[1])])
    turn_end = float(hs_all[np.searchsorted(hs_all, turn_start + (t_turn_end_v - t_turn_v))])
    last_i = int(np.searchsorted(hs_all, t_stop_v + spec.reaction_s[2]))
    hs = hs_all[: last_i + 1]
    last_hs = float(hs[-1])
    feet = ["L" if i % 2 == 0 else "R" for i in range(len(hs))]

    # stance intervals per foot: heel [HS, heel-off), toe [HS + 0.06, TO)
    heel: dict[str, list[tuple[float, float]]] = {"L": [], "R": []}
    toe: dict[str, list[tuple[float, float]]] = {"L": [], "R": []}
    events: list[tuple[str, str, float]] = []
    # standing before: L lifts first at t_start; R's virtual stance began at h1 - step
    heel["L"].append((-1.0, t_start))
    toe["L"].append((-1.0, t_start + 0.2))
    events.append(("L", "TO", t_start + 0.2))
    heel["R"].append((-1.0, h1 - step + 0.45 * stride))
    toe["R"].append((-1.0, h1 - step + 0.62 * stride))
    events.append(("R", "TO", h1 - step + 0.62 * stride))
    for i, (h, f) in enumerate(zip(hs, feet, strict=True)):
        events.append((f, "HS", float(h)))
        if i >= len(hs) - 2:  # the last two stances never end: the person stands
            heel[f].append((h, 1e9))
            toe[f].append((h + 0.06, 1e9))
        else:
            heel[f].append((h, h + 0.45 * stride))
            toe[f].append((h + 0.06, h + 0.62 * stride))
            events.append((f, "TO", float(h + 0.62 * stride)))

    # --- Xsens samples
    x_rate = 60.0
    x_start = 0.021
    tx = x_start + np.arange(int((t_end - x_start) * x_rate)) / x_rate
    contacts = np.zeros((len(tx), 4), dtype=np.int8)
    for col, (foot, table) in enumerate([("L", heel), ("L", toe), ("R", heel), ("R", toe)]):
        state = np.zeros(len(tx), dtype=bool)
        for a, b in table[foot]:
            if spec.contact_jitter:
                a += rng.integers(-1, 2) / x_rate
                b += rng.integers(-1, 2) / x_rate
            state |= (tx >= a) & (tx < b)
        contacts[:, col] = state
    if spec.dropout is not None:
        a = turn_start + spec.dropout[0]
        contacts[(tx >= a) & (tx < a + spec.dropout[1])] = 0
    if spec.frozen is not None:
        a = turn_start + spec.frozen[0]
        contacts[(tx >= a) & (tx < a + spec.frozen[1])] = 1

    # heading: 90 degrees between the turn's two heel strikes, the yaw rate rising and falling
    # in a third of a step (raised cosine), plus the pelvis's yaw swing with the stride
    ramp = step / 3
    rise = np.clip((tx - turn_start) / ramp, 0, 1)
    fall = np.clip((turn_end - tx) / ramp, 0, 1)
    rate_shape = 0.25 * (1 - np.cos(np.pi * rise)) * (1 - np.cos(np.pi * fall))
    progress = np.cumsum(rate_shape)
    heading = sign * (math.pi / 2) * progress / progress[-1]
    sway_amp = math.radians(spec.sway_deg)
    walking = (tx > t_start) & (tx < last_hs)
    yaw = heading + walking * sway_amp * np.sin(2 * math.pi * (tx - h1) / stride)
    yaw_rate = np.gradient(yaw, tx)
    quat = np.stack([np.cos(yaw / 2), np.zeros_like(yaw), np.zeros_like(yaw), np.sin(yaw / 2)], 1)
    noisy_rate = yaw_rate + rng.normal(0, 0.02, len(tx))
    x_ns = T0_NS + np.round(tx * NS).astype(np.int64)
    xs = pd.DataFrame(
        {
            "frame": np.arange(len(tx), dtype=np.int64),
            "t_ns": x_ns,
            "time_s": np.arange(len(tx)) / x_rate,
            "lh": contacts[:, 0],
            "lt": contacts[:, 1],
            "rh": contacts[:, 2],
            "rt": contacts[:, 3],
        }
    )
    for i in range(4):
        xs[f"Pelvis_orientation_q{i}"] = quat[:, i]
    vw = v_of(tx)
    xs["Pelvis_velocity_x"] = vw * np.cos(yaw)
    xs["Pelvis_velocity_y"] = vw * np.sin(yaw)
    xs["Pelvis_velocity_z"] = 0.0
    if spec.angular_velocity:
        xs["Pelvis_angularVelocity_z"] = noisy_rate
    if spec.xsens:
        xs.to_parquet(out / "xsens.parquet", index=False)

    # --- camera frames
    tf = np.arange(int(t_end * 30)) / 30.0
    keep = np.ones(len(tf), dtype=bool)
    keep[list(spec.dropped_frames)] = False
    gap = np.zeros(len(tf), dtype=np.int32)
    kept_idx = np.flatnonzero(keep)
    gap_kept = np.diff(np.concatenate(([-1], kept_idx))) - 1
    tf = tf[kept_idx]
    gap = gap_kept.astype(np.int32)
    f_ns = T0_NS + np.round(tf * NS).astype(np.int64) + rng.normal(0, 2e6, len(tf)).astype(np.int64)
    f_ns = np.sort(f_ns)
    t_msg = np.arange(0, t_end, 0.02)
    v_msg, w_msg = v_of(t_msg), w_of(t_msg)
    zi = np.clip(np.searchsorted(t_msg, tf, side="right") - 1, 0, None)
    lag = 0.3
    v_lag = np.interp(tf - lag, t_msg, v_msg)
    w_lag = np.interp(tf - lag, t_msg, w_msg)
    xi = np.searchsorted(x_ns, f_ns, side="right") - 1
    cover = (xi >= 0) & (f_ns <= x_ns[-1] + NS // 60)
    frame_contacts = np.where(cover[:, None], contacts[np.clip(xi, 0, None)], -1).astype(np.int8)
    if not spec.xsens:
        frame_contacts[:] = -1
    frames = pd.DataFrame(
        {
            "frame_index": np.arange(len(tf), dtype=np.int64),
            "t_ns": f_ns,
            "rx_ns": f_ns + 25_000_000,
            "rgb_ref": pd.Series([None] * len(tf), dtype="string"),
            "depth_ref": pd.Series([None] * len(tf), dtype="string"),
            "gap_before": gap,
            "duplicate": np.zeros(len(tf), dtype=bool),
            "v_ref": v_msg[zi],
            "w_ref": w_msg[zi],
            "v_odom": v_lag,
            "w_odom": w_lag,
            "lh": frame_contacts[:, 0],
            "lt": frame_contacts[:, 1],
            "rh": frame_contacts[:, 2],
            "rt": frame_contacts[:, 3],
        }
    )
    frames.to_parquet(out / "frames.parquet", index=False)

    # --- events
    truth_tr = [t_start, turn_start, turn_end, last_hs]
    presses: list[float] = []
    vel_tr = [t_walk_v, t_turn_v, t_turn_end_v, t_stop_v]
    for k, tt in enumerate(truth_tr):
        fault = spec.joy_faults.get(k)
        if fault == "missed":
            continue
        press = vel_tr[k] + 0.01 if fault == "early" else tt + spec.joy_delay_s[k]
        presses.append(press)
        if fault == "double":
            presses.append(press + 0.15)
        if fault == "extra":
            presses.append(press + 1.5)
    rows: list[tuple[str, str, int, float]] = []
    for press in presses:
        rows.append(("joy", "press", T0_NS + round(press * NS), 0.0))
    for tt, v, w in zip(t_msg, v_msg, w_msg, strict=True):
        rows.append(("vel", "v", T0_NS + round(tt * NS), float(v)))
        rows.append(("vel", "w", T0_NS + round(tt * NS), float(w)))
    rows.append(("trigger", "start", T0_NS, 1.0))
    rows.append(("trigger", "stop", T0_NS + round((t_end - 0.05) * NS), 1.0))
    for col, name in enumerate(("lh", "lt", "rh", "rt")):
        change = np.flatnonzero(np.diff(contacts[:, col].astype(np.int16)) != 0) + 1
        for i in change:
            rows.append(("gait", name, int(x_ns[i]), float(contacts[i, col])))
    ev = pd.DataFrame(rows, columns=["source", "kind", "t_ns", "value"])
    ev = ev.sort_values("t_ns", kind="stable").reset_index(drop=True)
    ev["source"] = ev["source"].astype("string")
    ev["kind"] = ev["kind"].astype("string")
    ev.to_parquet(out / "events.parquet", index=False)

    dropped = [{"frame_index": int(i), "missing": int(g)} for i, g in enumerate(gap) if g > 0]
    sync = {
        "schema_version": 1,
        "subject": subject,
        "trial": trial,
        "raw_trial": f"../../raw/{subject}/{trial}",
        "inputs": {},
        "xsens_start_ns": int(x_ns[0]) if spec.xsens else None,
        "xsens_clock_ppm": 0.0,
        "method": "factory",
        "evidence": {"residual_ms": 0.4, "fallbacks": []},
        "camera": {
            "nominal_rate_hz": 30.0,
            "effective_rate_hz": 30.0 * len(tf) / (len(tf) + int(gap.sum())),
            "dropped_frames": dropped,
            "duplicated_frames": {"exact_removed": [], "kept_flagged": []},
            "non_monotonic": [],
        },
        "warnings": [],
        "schedule": {
            "circuit": f"{spec.direction}-wide",
            "direction": spec.direction,
            "radius_m": spec.radius_m,
            "speed_mps": spec.speed_mps,
            "repetition": 1,
            "lighting": "daylight",
        },
    }
    (out / "sync.json").write_text(json.dumps(sync, indent=2))

    ev_truth = pd.DataFrame(events, columns=["foot", "event", "t_s"])
    ev_truth["t_ns"] = T0_NS + np.round(ev_truth["t_s"] * NS).astype(np.int64)
    turn_label = 2 if spec.direction == "right" else 3
    bounds = [0.0, *truth_tr, t_end]
    labels = [0, 1, turn_label, 1, 0]
    intervals = [
        (labels[i], T0_NS + round(bounds[i] * NS), T0_NS + round(bounds[i + 1] * NS))
        for i in range(5)
    ]
    return FactoryTruth(
        intervals=intervals,
        gait_events=ev_truth[["foot", "event", "t_ns"]],
        transitions_ns=[T0_NS + round(t * NS) for t in truth_tr],
        presses_ns=[T0_NS + round(p * NS) for p in presses],
        vel_ns=[T0_NS + round(t * NS) for t in vel_tr],
    )
