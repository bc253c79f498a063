"""A tiny dataset/ in the docs/contracts.md format, with class-dependent synthetic frames.

Two "legs" (bars) sit in the middle of the frame. STOP: they stand still; WALK: they move
vertically in antiphase; TR: they lean one way and drift right; TL: they lean the other way and
drift left. Both ADD and DIF inputs carry the class, so a tiny model can learn it in seconds.
Masks are the bars' true pixels; a few are flagged invalid.
"""

from __future__ import annotations

import json
from dataclasses import dataclass
from pathlib import Path

import cv2
import numpy as np
import pandas as pd

from walkit_data.dataset.hub import data_file_name
from walkit_data.dataset.manifest import write_manifest

SIDE = 48
FPS_DATASET = 15.0
FPS_CAMERA = 30.0


def render(label: int, t_s: float, rng: np.random.Generator, phase: float) -> tuple:
    """One RGB frame and its human mask for class `label` at time t_s."""
    image = np.full((SIDE, SIDE, 3), 40, dtype=np.uint8)
    # floor stripes moving with time, present in every class (background clutter)
    stripe = int(t_s * 20 + phase * 10) % 12
    image[:, :, 1] = 40 + 15 * (((np.arange(SIDE) + stripe) // 6) % 2)[:, None]
    mask = np.zeros((SIDE, SIDE), dtype=np.uint8)
    lean = {0: 0.0, 1: 0.0, 2: 0.45, 3: -0.45}[label]
    drift = {0: 0.0, 1: 0.0, 2: 1.0, 3: -1.0}[label]
    for leg, x0 in enumerate((19, 28)):
        if label == 1:
            dy = 5.0 * np.sin(2 * np.pi * 1.2 * t_s + phase + np.pi * leg)
        elif label == 0:
            dy = 0.0
        else:
            dy = 2.0 * np.sin(2 * np.pi * 1.0 * t_s + phase + np.pi * leg)
        dx = drift * 3.0 * np.sin(2 * np.pi * 0.8 * t_s + phase) + drift * 1.5
        for row in range(14, 40):
            y = round(row + dy)
            if not 0 <= y < SIDE:
                continue
            x = round(x0 + dx + lean * (row - 27))
            cols = slice(max(x - 2, 0), min(x + 2, SIDE))
            image[y, cols] = (200, 170, 150)
            mask[y, cols] = 255
    noise = rng.integers(-8, 9, size=image.shape)
    image = np.clip(image.astype(np.int16) + noise, 0, 255).astype(np.uint8)
    return image, mask


@dataclass(frozen=True)
class TinyDataset:
    """Where the factory wrote things."""

    root: Path
    n_sequences: int
    sequence_length: int


def _write_png(path: Path, image: np.ndarray) -> None:
    path.parent.mkdir(parents=True, exist_ok=True)
    if image.ndim == 3:
        image = cv2.cvtColor(image, cv2.COLOR_RGB2BGR)
    assert cv2.imwrite(str(path), image)


def make_dataset(
    root: Path,
    *,
    subjects: dict[str, tuple[str, ...]] | None = None,
    sequences_per_class: int = 2,
    sequence_length: int = 10,
    untrimmed: bool = True,
    transitions: bool = True,
    manifest: bool = True,
    seed: int = 0,
) -> TinyDataset:
    """Write a tiny dataset/ (meta, data/<split>-00000-of-00001.parquet, PNGs, masks, untrimmed).

    Args:
        root: the dataset/ folder to create.
        subjects: split name -> subject ids.
        sequences_per_class: sequences per class and subject.
        sequence_length: 15 Hz frames per sequence.
        untrimmed: also write one untrimmed 30 Hz test trial per test subject.
        transitions: also write transitions/ spans (STOP to WALK, WALK to TR) for the train and
            validation subjects.
        manifest: write manifest.json last, as build-balanced does (with the dataset stage's
            own writer), so the decoder's checks see a finished build.
        seed: seeds the noise and phases.

    Returns:
        Counts of what was written.
    """
    subjects = subjects or {"train": ("S01", "S02"), "val": ("S05",), "test": ("S08",)}
    rng = np.random.default_rng(seed)
    rows: list[dict] = []
    seqs: list[dict] = []
    seq_id = 0
    for split, ids in subjects.items():
        for subject in ids:
            for label in range(4):
                for rep in range(sequences_per_class):
                    trial = f"T{label * sequences_per_class + rep + 1:02d}"
                    phase = float(rng.uniform(0, 2 * np.pi))
                    start = int(rng.integers(0, 200))
                    for k in range(sequence_length):
                        frame_index = start + 2 * k
                        t_s = frame_index / FPS_CAMERA
                        image, mask = render(label, t_s, rng, phase)
                        stem = f"{subject}/{trial}/{frame_index:06d}"
                        _write_png(root / "images" / f"{stem}_rgb.png", image)
                        _write_png(root / "images" / f"{stem}_mask.png", mask)
                        rows.append(
                            {
                                "split": split,
                                "subject": subject,
                                "trial": trial,
                                "sequence_id": seq_id,
                                "frame_index": frame_index,
                                "t_ns": int(t_s * 1e9),
                                "label": label,
                                "rgb_path": f"images/{stem}_rgb.png",
                                "depth_path": None,
                                "mask_path": f"images/{stem}_mask.png",
                                "mask_valid": bool(k != 3),
                            }
                        )
                    seqs.append(
                        {
                            "sequence_id": seq_id,
                            "split": split,
                            "subject": subject,
                            "trial": trial,
                            "label": label,
                            "first_frame_index": start,
                            "last_frame_index": start + 2 * (sequence_length - 1),
                        }
                    )
                    seq_id += 1
    (root / "meta").mkdir(parents=True, exist_ok=True)
    (root / "data").mkdir(parents=True, exist_ok=True)
    table = pd.DataFrame(rows)
    for split in ("train", "val", "test"):  # one file per split, named as build-balanced names it
        part = table[table["split"] == split]
        if len(part):
            part.to_parquet(root / data_file_name(split, 0, 1), index=False)
    pd.DataFrame(seqs).to_parquet(root / "meta" / "sequences.parquet", index=False)
    window = 4
    info = {
        "schema_version": 1,
        "fps": FPS_DATASET,
        "classes": ["STOP", "WALK", "TR", "TL"],
        "sequence_length": sequence_length,
        "window": window,
        "splits": {
            split: {
                "subjects": list(ids),
                "sequences": sum(1 for seq in seqs if seq["split"] == split),
                "frames": sum(1 for row in rows if row["split"] == split),
                "windows": sum(1 for seq in seqs if seq["split"] == split)
                * (sequence_length - window + 1),
            }
            for split, ids in subjects.items()
        },
        "total_frames": len(rows),
        "untrimmed": {"speed_mps": {}},  # write_untrimmed records each trial's walking speed
    }
    (root / "meta" / "info.json").write_text(json.dumps(info))
    if untrimmed:
        for subject in subjects.get("test", ()):
            write_untrimmed(root, subject, "T01", rng)
    if transitions:
        for split in ("train", "val"):
            for subject in subjects.get(split, ()):
                write_transitions(root, split, subject, "T20", rng)
    if manifest:
        write_manifest(root)
    return TinyDataset(root, seq_id, sequence_length)


TRANSITION_SPANS = ((0, 1), (1, 2))  # (before, after) of each span
TRANSITION_SIDE = 6  # 15 Hz frames each side of the change


def write_transitions(
    root: Path, split: str, subject: str, trial: str, rng: np.random.Generator
) -> Path:
    """transitions/<subject>/<trial>/frames.parquet: 15 Hz spans across label changes."""
    rows = []
    phase = float(rng.uniform(0, 2 * np.pi))
    for span, (before, after) in enumerate(TRANSITION_SPANS):
        first = 300 * (span + 1)
        for position in range(2 * TRANSITION_SIDE):
            frame_index = first + 2 * position
            label = before if position < TRANSITION_SIDE else after
            t_s = frame_index / FPS_CAMERA
            image, _ = render(label, t_s, rng, phase)
            rel = f"transitions/{subject}/{trial}/rgb/{frame_index:06d}.png"
            _write_png(root / rel, image)
            rows.append(
                {
                    "split": split,
                    "subject": subject,
                    "trial": trial,
                    "sequence_id": span,
                    "position": position,
                    "frame_index": frame_index,
                    "t_ns": round(t_s * 1e9),
                    "label": label,
                    "rgb_path": rel,
                    "depth_path": None,
                    "mask_path": None,
                }
            )
    target = root / "transitions" / subject / trial / "frames.parquet"
    pd.DataFrame(rows).to_parquet(target, index=False)
    return target


UNTRIMMED_PLAN = ((0, 3.0), (1, 3.0), (2, 3.0), (1, 3.0), (0, 3.0))


def write_untrimmed(
    root: Path,
    subject: str,
    trial: str,
    rng: np.random.Generator,
    speed: float | None = 1.0,
    split: str = "test",
) -> Path:
    """One whole 30 Hz trial (STOP, WALK, TR, WALK, STOP; 3 s each) under untrimmed/."""
    rows = []
    frame_index = 0
    phase = float(rng.uniform(0, 2 * np.pi))
    for label, seconds in UNTRIMMED_PLAN:
        for _ in range(int(seconds * FPS_CAMERA)):
            t_s = frame_index / FPS_CAMERA
            image, _ = render(label, t_s, rng, phase)
            rel = f"untrimmed/{subject}/{trial}/images/{frame_index:06d}_rgb.png"
            _write_png(root / rel, image)
            rows.append(
                {
                    "split": split,
                    "subject": subject,
                    "trial": trial,
                    "sequence_id": -1,
                    "frame_index": frame_index,
                    "t_ns": round(t_s * 1e9) + 1_000_000_000,
                    "label": label,
                    "rgb_path": rel,
                    "depth_path": None,
                    "mask_path": None,
                }
            )
            frame_index += 1
    target = root / "untrimmed" / subject / trial / "frames.parquet"
    pd.DataFrame(rows).to_parquet(target, index=False)
    # build-balanced records the walking speed in info.json, null when the schedule has none
    info_path = root / "meta" / "info.json"
    info = json.loads(info_path.read_text())
    info.setdefault("untrimmed", {}).setdefault("speed_mps", {})[f"{subject}/{trial}"] = speed
    info_path.write_text(json.dumps(info))
    return target
