"""Balanced frames against the simulator's truth: how many carry a class the person was not in.

    python bench/balanced_truth.py DATASET RAW [--out bench/out/balanced_truth.json]

Each frame of the balanced set (data/*.parquet: subject, trial, t_ns, label) is looked up in its
trial's truth.json (`intervals`: the true class spans on the walker clock). Prints the frames
per split and class, the mismatches, and the nearest distance of a frame to a true transition;
exit 1 when any frame's label differs from its true class.
"""

from __future__ import annotations

import argparse
import json
import sys
from pathlib import Path

import numpy as np
import pandas as pd


def true_classes(truth: dict[str, object], t_ns: np.ndarray) -> tuple[np.ndarray, np.ndarray]:
    """The true class at each time, and the distance (ms) to the nearest true transition."""
    spans = truth["intervals"]
    assert isinstance(spans, list)
    starts = np.array([int(s["start_ns"]) for s in spans], dtype=np.int64)
    ends = np.array([int(s["end_ns"]) for s in spans], dtype=np.int64)
    labels = np.array([int(s["label"]) for s in spans], dtype=np.int64)
    k = np.searchsorted(starts, t_ns, side="right") - 1
    inside = (k >= 0) & (t_ns < ends[np.clip(k, 0, len(ends) - 1)])
    cls = np.where(inside, labels[np.clip(k, 0, len(labels) - 1)], -1)
    changes = starts[1:]
    gap = np.min(np.abs(t_ns[:, None] - changes[None, :]), axis=1) / 1e6
    return cls, gap


def main(argv: list[str] | None = None) -> int:
    parser = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    parser.add_argument("dataset", type=Path)
    parser.add_argument("raw", type=Path)
    parser.add_argument("--out", type=Path, default=Path("bench/out/balanced_truth.json"))
    args = parser.parse_args(argv)
    frames = pd.concat(
        [pd.read_parquet(p) for p in sorted((args.dataset / "data").glob("*.parquet"))]
    )
    wrong, nearest, rows = 0, [], []
    for (subject, trial), part in frames.groupby(["subject", "trial"]):
        truth = json.loads((args.raw / subject / trial / "truth.json").read_text("utf-8"))
        cls, gap = true_classes(truth, part["t_ns"].to_numpy(np.int64))
        bad = cls != part["label"].to_numpy(np.int64)
        wrong += int(bad.sum())
        nearest.append(gap)
        rows.extend(
            {
                "trial": f"{subject}/{trial}",
                "frame_index": int(f),
                "label": int(lab),
                "truth": int(c),
            }
            for f, lab, c in zip(
                part["frame_index"][bad], part["label"][bad], cls[bad], strict=True
            )
        )
    gaps = np.concatenate(nearest) if nearest else np.zeros(0)
    result = {
        "frames": len(frames),
        "per_split_class": {
            f"{s}/{c}": int(n) for (s, c), n in frames.groupby(["split", "label"]).size().items()
        },
        "mislabelled_frames": wrong,
        "mislabelled": rows[:50],
        "nearest_true_transition_ms": {
            "min": float(gaps.min()) if len(gaps) else None,
            "p1": float(np.percentile(gaps, 1)) if len(gaps) else None,
        },
    }
    args.out.parent.mkdir(parents=True, exist_ok=True)
    args.out.write_text(json.dumps(result, indent=2) + "\n", encoding="utf-8")
    print(f"{len(frames)} balanced frames, {wrong} whose truth class differs from their label")
    print(f"nearest true transition: min {result['nearest_true_transition_ms']['min']} ms")
    return 1 if wrong else 0


if __name__ == "__main__":
    sys.exit(main())
