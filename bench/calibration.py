"""Benchmark: are the final transitions' 95 % intervals and confidences calibrated?

Run: .venv/bin/python bench/calibration.py [--subjects 6] [--seed 2028] [--jobs 2]
[--out bench/out/calibration] [--png docs/calibration.png] [--dump records.csv]

Simulates `--subjects` subjects (24 trials each) of both profiles, default and clinical, at a
48x48 camera, syncs them and labels every trial; then, against truth.json, prints per profile
and per origin: the final transitions within ±1 and ±3 camera frames, the coverage of the 95 %
intervals, their median width, the expected calibration error (ECE, 10 equal-width bins) of
`confidence` (= the probability that the transition lies within one camera frame of `t_ns`),
the goals of issue 28, and writes the reliability diagram (PNG).

The default seed 2028 is NOT the one the intervals' constants were fitted on: those were
fitted with `--seed 1028 --subjects 4 --dump fit.csv` (labelling/intervals.py says which
constants). The camera's frames are rendered blank in this process (the labeller reads no
pixels; rendering is the simulator's cost): the bench's data are otherwise the simulator's.
Freezes (contracts.FREEZE_MIN_S) count as final transitions too: a true freeze transition the
labels miss counts as off by more than 3 frames, uncovered, with no confidence; a freeze the
labels invent counts the same way with its own confidence.
"""

from __future__ import annotations

import argparse
import sys
import time
from pathlib import Path
from typing import Any

FRAME_MS = 1000.0 / 30.0
PROFILES = ("default", "clinical")


def _blank_camera() -> None:
    """Frames of the right size, all zero: the labeller never looks at pixels."""
    import numpy as np

    from walkit_data.acquisition import camera

    def render(self: Any, index: int) -> Any:
        width, height = self._model.width, self._model.height
        return camera.CameraFrame(
            rgb=np.zeros((height, width, 3), np.uint8),
            depth=np.zeros((height, width), np.uint16),
            mask=np.zeros((height, width), bool),
        )

    camera.FrameBatch.render = render  # type: ignore[method-assign]


def prepare(out: Path, profile: str, seed: int, subjects: int, jobs: int) -> Path:
    """Simulate and sync one profile's acquisition into `out` (kept: a rerun reuses it)."""
    from labelling.truth_eval import small_protocol
    from walkit_data.acquisition.simulate import SimulateOptions, simulate
    from walkit_data.sync import sync_acquisition

    root = out / f"{profile}-seed{seed}-n{subjects}"
    if (root / "synced" / "index.parquet").is_file():
        return root
    root.mkdir(parents=True, exist_ok=True)
    _blank_camera()
    simulate(
        root / "raw",
        subjects=subjects,
        seed=seed,
        jobs=jobs,
        protocol_path=small_protocol(root),
        options=SimulateOptions(profile=profile),
        show_progress=False,
    )
    sync_acquisition(root / "raw", root / "synced", jobs=jobs, show_progress=False)
    return root


def main() -> None:
    parser = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    parser.add_argument("--subjects", type=int, default=6)
    parser.add_argument("--seed", type=int, default=2028)
    parser.add_argument("--jobs", type=int, default=2)
    parser.add_argument("--out", type=Path, default=Path(__file__).parent / "out" / "calibration")
    parser.add_argument("--png", type=Path, default=None, help="the reliability diagram")
    parser.add_argument("--dump", type=Path, default=None, help="per-transition records (CSV)")
    args = parser.parse_args()
    sys.path.insert(0, str(Path(__file__).resolve().parents[1] / "tests"))
    from labelling.calibration_eval import (
        collect,
        goals,
        reliability_png,
        table,
    )

    records = []
    for profile in PROFILES:
        started = time.perf_counter()
        root = prepare(args.out, profile, args.seed, args.subjects, args.jobs)
        prepared = time.perf_counter() - started
        started = time.perf_counter()
        records.extend(collect(root, profile))
        print(
            f"{profile}: data {prepared:.0f} s (simulate + sync, cached), "
            f"labelling {time.perf_counter() - started:.0f} s"
        )
    import pandas as pd

    frame = pd.DataFrame(records)
    if args.dump is not None:
        frame.to_csv(args.dump, index=False)
    print(f"seed {args.seed}, {args.subjects} subjects x 24 trials per profile")
    print(table(frame))
    print(goals(frame))
    if args.png is not None:
        reliability_png(frame, args.png)
        print(f"reliability diagram: {args.png}")


if __name__ == "__main__":
    main()
