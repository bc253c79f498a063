"""Benchmark: simulating one subject (24 trials) at the default resolution, --jobs 1 vs --jobs 2.

Goal (issue 2): <= 60 s per subject on the 2-core development machine. Also reports the disk
size per trial for the depth encodings (compressedDepth, the default, vs raw 16UC1) and the RGB
encodings (JPEG, the default, vs raw rgb8) on the same trials, side by side.

Run: .venv/bin/python bench/simulate.py [--trials K] [--size-trials K]
"""

from __future__ import annotations

import argparse
import shutil
import tempfile
import time
from pathlib import Path


def _run(
    out: Path, *, jobs: int, trials: int | None, **options: object
) -> tuple[float, float, int]:
    from walkit_data.acquisition.simulate import SimulateOptions, simulate

    shutil.rmtree(out, ignore_errors=True)
    started = time.perf_counter()
    summary = simulate(
        out,
        subjects=1,
        seed=0,
        jobs=jobs,
        trials=trials,
        options=SimulateOptions(**options),  # type: ignore[arg-type]
        show_progress=False,
    )
    seconds = time.perf_counter() - started
    if summary.failed:
        raise SystemExit(f"failed trials: {summary.failed}")
    count = len(summary.written)
    return seconds, summary.bytes_written / 1e6 / max(count, 1), count


def main() -> None:
    parser = argparse.ArgumentParser(description=__doc__)
    parser.add_argument("--trials", type=int, default=None, help="trials per run (default 24)")
    parser.add_argument("--size-trials", type=int, default=2, help="trials for the size table")
    args = parser.parse_args()
    root = Path(tempfile.mkdtemp(prefix="walkit-bench-simulate-"))
    try:
        rows = []
        for jobs in (1, 2):
            seconds, mb, count = _run(root / f"jobs{jobs}", jobs=jobs, trials=args.trials)
            rows.append((jobs, seconds, mb, count))
        print(f"simulate one subject, default protocol and resolution ({rows[0][3]} trials)")
        print(f"{'jobs':>4} {'seconds':>8} {'s/trial':>8} {'MB/trial':>9}")
        for jobs, seconds, mb, count in rows:
            print(f"{jobs:>4} {seconds:>8.1f} {seconds / count:>8.2f} {mb:>9.1f}")
        speedup = rows[0][1] / rows[1][1]
        per_subject = rows[1][1] * 24 / rows[1][3]
        verdict = "meets" if per_subject <= 60 else "misses"
        print(f"jobs 2 vs jobs 1: {speedup:.2f}x faster")
        print(f"jobs 2, per 24-trial subject: {per_subject:.1f} s ({verdict} the 60 s goal)")
        print(f"\ndisk per trial by encoding ({args.size_trials} trials each)")
        sizes = {}
        for name, options in (
            ("jpeg + compressedDepth (default)", {}),
            ("jpeg + 16UC1", {"depth": "16UC1"}),
            ("rgb8 + compressedDepth", {"rgb": "rgb8"}),
            ("jpeg + compressedDepth, mcap", {"format": "mcap"}),
        ):
            _, mb, _ = _run(root / "size", jobs=1, trials=args.size_trials, **options)
            sizes[name] = mb
            print(f"  {name:<34} {mb:>7.1f} MB")
        default = sizes["jpeg + compressedDepth (default)"]
        print(f"16UC1 / compressedDepth: {sizes['jpeg + 16UC1'] / default:.2f}x the disk")
    finally:
        shutil.rmtree(root, ignore_errors=True)


if __name__ == "__main__":
    main()
