"""Synthetic synced trials for the dataset tests: label tables at any scale, files when needed.

Times follow the WALKit protocol (10 s standing, 3 m walking, a quarter turn, 3 m, 10 s); the
labels carry the real streams' biases: JOY presses late (≈ 300 ms), VEL early (the walker's
reference leads the person), the final label within a frame of the truth. The truth intervals are
returned so tests can count mislabelled frames.
"""

from __future__ import annotations

import json
from dataclasses import dataclass
from pathlib import Path

import cv2
import numpy as np
import pandas as pd

from walkit_data.contracts import NS_PER_S, Action, expected_actions
from walkit_data.dataset.selection import TrialMeta
from walkit_data.labelling.stamp import write_stamp

CIRCUITS = (
    ("right-wide", "right", 1.5),
    ("right-tight", "right", 0.7),
    ("left-wide", "left", 1.5),
    ("left-tight", "left", 0.7),
)
SPEEDS = (0.5, 0.7, 1.0)
FRAME_NS = NS_PER_S // 30


@dataclass
class SyntheticTrial:
    meta: TrialMeta
    frames: pd.DataFrame
    labels: pd.DataFrame
    truth: list[tuple[int, int, int]]  # (label, start_ns, end_ns)


def protocol_metas(subjects: int) -> list[TrialMeta]:
    """Every trial of the full protocol: 24 per subject (4 circuits × 3 speeds × 2 repetitions)."""
    metas = []
    for subject in range(1, subjects + 1):
        number = 0
        for circuit, direction, _ in CIRCUITS:
            for speed in SPEEDS:
                for _ in range(2):
                    number += 1
                    metas.append(TrialMeta(subject, number, circuit, direction, speed))
    return metas


def _durations(meta: TrialMeta) -> list[float]:
    radius = dict((c, r) for c, _, r in CIRCUITS)[meta.circuit]
    turn_speed = min(meta.speed_mps, 0.35 * radius)
    turn_s = (np.pi / 2) * radius / turn_speed
    walk_s = 3.0 / meta.speed_mps + meta.speed_mps  # 3 m plus accelerating at 0.5 m/s²
    return [10.0, walk_s, turn_s, walk_s, 10.0]


def synthetic_trial(
    meta: TrialMeta,
    seed: int,
    *,
    start_ns: int = 1_700_000_000 * NS_PER_S,
    dropped: tuple[int, ...] = (),
    turn_s: float | None = None,
    standing_s: float | None = None,
) -> SyntheticTrial:
    """Frames and labels of one trial, with the truth they were drawn from."""
    rng = np.random.default_rng(seed)
    durations = _durations(meta)
    if standing_s is not None:
        durations[0] = durations[-1] = standing_s
    if turn_s is not None:
        durations[2] = turn_s
    actions = [int(a) for a in expected_actions(meta.direction)]
    bounds = start_ns + np.round(np.cumsum([0.0, *durations]) * NS_PER_S).astype(np.int64)
    truth = [(actions[i], int(bounds[i]), int(bounds[i + 1])) for i in range(5)]
    n = int((bounds[-1] - bounds[0]) // FRAME_NS)
    t_ns = (
        start_ns + np.arange(n, dtype=np.int64) * FRAME_NS + rng.normal(0, 2e6, n).astype(np.int64)
    )
    keep = np.ones(n, dtype=bool)
    keep[list(dropped)] = False
    t_ns = np.sort(t_ns[keep])
    n_kept = len(t_ns)
    frame_index = np.arange(n_kept, dtype=np.int64)
    transitions = bounds[1:5]

    def stream(shift_ns: np.ndarray) -> np.ndarray:
        edges = transitions + shift_ns
        return np.asarray(actions, dtype=np.int64)[np.searchsorted(edges, t_ns, side="right")]

    joy = stream(np.maximum(rng.normal(0.3, 0.1, 4), 0.12) * NS_PER_S)
    vel = stream(-rng.uniform(0.2, 0.8, 4) * NS_PER_S)
    final = stream(rng.integers(-1, 2, 4) * FRAME_NS)
    labels = pd.DataFrame(
        {
            "frame_index": frame_index,
            "t_ns": t_ns,
            "label_joy": joy,
            "label_vel": vel,
            "label_xsens": final,
            "label": final,
        }
    )
    frames = pd.DataFrame(
        {
            "frame_index": frame_index,
            "t_ns": t_ns,
            "rgb_ref": [f"avi:rgb.avi#{i}" for i in frame_index],
            "depth_ref": [f"png:depth/{i:06d}.png" for i in frame_index],
            "duplicate": np.zeros(n_kept, dtype=bool),
        }
    )
    return SyntheticTrial(meta, frames, labels, truth)


def truth_labels(truth: list[tuple[int, int, int]], t_ns: np.ndarray) -> np.ndarray:
    """The true class at each time (-1 outside the trial)."""
    out = np.full(len(t_ns), -1, dtype=np.int64)
    for label, start, end in truth:
        out[(t_ns >= start) & (t_ns < end)] = label
    return out


# --- images -------------------------------------------------------------------------------------


def floor_depth(shape: tuple[int, int]) -> np.ndarray:
    """Depth (mm) of a flat floor seen by a pitched-down camera: 1/depth is linear in the row."""
    rows = np.arange(shape[0], dtype=np.float64)[:, None]
    cols = np.arange(shape[1], dtype=np.float64)[None, :]
    inverse = 1.0 / 2600.0 + (rows / shape[0]) * (1.0 / 700.0 - 1.0 / 2600.0) + 0.0 * cols
    return 1.0 / inverse


def render_frame(
    shape: tuple[int, int], phase: float, *, sun: bool = False, seed: int = 0
) -> tuple[np.ndarray, np.ndarray, np.ndarray]:
    """(rgb uint8, depth uint16 mm, true mask bool) of two legs whose feet move with `phase`."""
    h, w = shape
    rng = np.random.default_rng(seed)
    floor = floor_depth(shape)
    depth = floor.copy()
    mask = np.zeros(shape, dtype=bool)
    for side, offset in ((-1, 0.0), (1, np.pi)):
        cx = w / 2 + side * w * 0.14
        foot_row = h * (0.72 + 0.08 * np.sin(phase + offset))
        leg = np.zeros(shape, dtype=np.uint8)
        cv2.rectangle(
            leg, (int(cx - w * 0.04), int(h * 0.15)), (int(cx + w * 0.04), int(foot_row)), 1, -1
        )
        cv2.ellipse(leg, (int(cx), int(foot_row)), (int(w * 0.06), int(h * 0.05)), 0, 0, 360, 1, -1)
        region = leg.astype(bool)
        mask |= region
        depth[region] = np.minimum(depth[region], 0.55 * floor[region])
    depth += rng.normal(0, 4, shape)
    if sun:
        blob = np.zeros(shape, dtype=np.uint8)
        cv2.circle(blob, (int(w * 0.55), int(h * 0.5)), int(w * 0.3), 1, -1)
        depth[blob.astype(bool)] = 0
    depth16 = np.clip(depth, 0, 65535).astype(np.uint16)
    rgb = np.zeros((h, w, 3), dtype=np.uint8)
    stripes = ((np.arange(h)[:, None] + int(phase * 10)) // 8 % 2).astype(np.uint8)
    rgb[...] = (90 + 60 * stripes)[..., None]
    rgb[mask] = (40, 60, 160)
    rgb = np.clip(rgb.astype(np.int16) + rng.integers(-5, 6, rgb.shape), 0, 255).astype(np.uint8)
    return rgb, depth16, mask


def write_synced_trial(
    synced: Path,
    trial: SyntheticTrial,
    *,
    shape: tuple[int, int] = (48, 48),
    sun: bool = False,
    with_labels: bool = True,
) -> Path:
    """Write one synced trial, as a WALKit folder export beside it; return its folder.

    The raw trial holds the RGB video (rgb.avi, MJPG) and one 16-bit depth PNG per frame; the
    synced frames.parquet refers to them with avi:/png: references (docs/internals.md).
    """
    meta = trial.meta
    sid, tid = f"S{meta.subject:02d}", f"T{meta.trial:02d}"
    raw_trial = synced.parent / "raw" / sid / tid
    out = synced / sid / tid
    (raw_trial / "depth").mkdir(parents=True, exist_ok=True)
    out.mkdir(parents=True, exist_ok=True)
    masks = {}
    video = cv2.VideoWriter(
        str(raw_trial / "rgb.avi"), cv2.VideoWriter_fourcc(*"MJPG"), 30.0, (shape[1], shape[0])
    )
    for row in trial.frames.itertuples():
        rgb, depth, mask = render_frame(
            shape, row.t_ns / NS_PER_S * 4.0, sun=sun, seed=int(row.frame_index)
        )
        video.write(np.ascontiguousarray(rgb[..., ::-1]))
        cv2.imwrite(str(raw_trial / "depth" / f"{row.frame_index:06d}.png"), depth)
        masks[int(row.frame_index)] = mask
    video.release()
    frames = trial.frames.assign(
        rx_ns=trial.frames["t_ns"] + 20_000_000,
        gap_before=np.int32(0),
        v_ref=0.0,
        w_ref=0.0,
        v_odom=0.0,
        w_odom=0.0,
        lh=np.int8(1),
        lt=np.int8(1),
        rh=np.int8(1),
        rt=np.int8(1),
    )
    frames.to_parquet(out / "frames.parquet", index=False)
    if with_labels:
        trial.labels.to_parquet(out / "labels.parquet", index=False)
        final_transitions(trial.labels).to_parquet(out / "transitions.parquet", index=False)
        write_stamp(out, None, "PASS")  # as label-qc leaves a trial it labelled and checked
    rel_raw = Path("..") / ".." / ".." / "raw" / sid / tid
    sync = {
        "schema_version": 1,
        "subject": sid,
        "trial": tid,
        "raw_trial": str(rel_raw),
        "schedule": {
            "circuit": meta.circuit,
            "direction": meta.direction,
            "radius_m": 1.5,
            "speed_mps": meta.speed_mps,
            "repetition": 1,
            "lighting": "daylight",
        },
        "warnings": [],
    }
    (out / "sync.json").write_text(json.dumps(sync))
    truth = {
        "schema_version": 1,
        "intervals": [
            {"label": label, "start_ns": start, "end_ns": end} for label, start, end in trial.truth
        ],
        "depth_corrupted": sun,
    }
    (raw_trial / "truth.json").write_text(json.dumps(truth))
    np.savez_compressed(raw_trial / "true_masks.npz", **{str(k): v for k, v in masks.items()})
    return out


def final_transitions(labels: pd.DataFrame) -> pd.DataFrame:
    """transitions.parquet's final stream for a label table (no uncertainty band)."""
    ordered = labels.sort_values("t_ns", kind="stable")
    values = ordered["label"].to_numpy(np.int64)
    at = np.flatnonzero(values[1:] != values[:-1]) + 1
    return pd.DataFrame(
        {
            "stream": "final",
            "index": np.arange(at.size, dtype=np.int64),
            "from_label": values[at - 1],
            "to_label": values[at],
            "t_ns": ordered["t_ns"].to_numpy(np.int64)[at],
            "origin": "xsens",
        }
    )


def restamp(trial_dir: Path) -> None:
    """Stamp a trial's labels again after a test changed them, as a label-qc rerun would."""
    from walkit_data.formats.review import read_review

    write_stamp(trial_dir, read_review(trial_dir), "PASS")


def write_index(
    synced: Path, trials: list[SyntheticTrial], failed: dict[str, str] | None = None
) -> None:
    """synced/index.parquet for the given trials; `failed` maps "S01/T02" to a reason."""
    failed = failed or {}
    rows = []
    for trial in trials:
        m = trial.meta
        key = f"S{m.subject:02d}/T{m.trial:02d}"
        rows.append(
            {
                "subject": f"S{m.subject:02d}",
                "trial": f"T{m.trial:02d}",
                "circuit": m.circuit,
                "direction": m.direction,
                "speed_mps": m.speed_mps,
                "status": "failed" if key in failed else "ok",
                "reasons": failed.get(key, ""),
            }
        )
    pd.DataFrame(rows).to_parquet(synced / "index.parquet", index=False)


def action_name(label: int) -> str:
    return Action(label).name
