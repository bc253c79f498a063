"""Benchmark: simulating one subject (24 trials) at the default resolution, --jobs 1 vs --jobs 2.

Goal (issue 2): <= 60 s per subject on the 2-core development machine. Also reports the disk
size per trial for the depth encodings (compressedDepth, the default, vs raw 16UC1) and the RGB
encodings (JPEG, the default, vs raw rgb8) on the same trials, side by side.

Run: .venv/bin/python bench/simulate.py [--trials K] [--size-trials K]
"""

from __future__ import annotations

import argparse
import resource
import shutil
import tempfile
import time
from pathlib import Path


def _cpu_seconds() -> float:
    # This process and its finished workers: the work done, whatever else loads the machine.
    own = resource.getrusage(resource.RUSAGE_SELF)
    workers = resource.getrusage(resource.RUSAGE_CHILDREN)
    return own.ru_utime + own.ru_stime + workers.ru_utime + workers.ru_stime


def _run(
    out: Path, *, jobs: int, trials: int | None, **options: object
) -> tuple[float, float, int, float]:
    from walkit_data.acquisition.simulate import SimulateOptions, simulate

    shutil.rmtree(out, ignore_errors=True)
    cpu = _cpu_seconds()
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
    cpu = _cpu_seconds() - cpu
    if summary.failed:
        raise SystemExit(f"failed trials: {summary.failed}")
    count = len(summary.written)
    return seconds, summary.bytes_written / 1e6 / max(count, 1), count, cpu


def main() -> None:
    parser = argparse.ArgumentParser(description=__doc__)
    parser.add_argument("--trials", type=int, default=None, help="trials per run (default 24)")
    parser.add_argument("--size-trials", type=int, default=2, help="trials for the size table")
    args = parser.parse_args()
    root = Path(tempfile.mkdtemp(prefix="walkit-bench-simulate-"))
    try:
        load = (
            Path("/proc/loadavg").read_text().split()[0] if Path("/proc/loadavg").exists() else "?"
        )
        rows = []
        for jobs in (1, 2):
            seconds, mb, count, cpu = _run(root / f"jobs{jobs}", jobs=jobs, trials=args.trials)
            rows.append((jobs, seconds, mb, count, cpu))
        print(f"simulate one subject, default protocol and resolution ({rows[0][3]} trials)")
        print(f"machine load average at the start: {load}")
        print(f"{'jobs':>4} {'seconds':>8} {'s/trial':>8} {'cpu s':>8} {'MB/trial':>9}")
        for jobs, seconds, mb, count, cpu in rows:
            print(f"{jobs:>4} {seconds:>8.1f} {seconds / count:>8.2f} {cpu:>8.1f} {mb:>9.1f}")
        speedup = rows[0][1] / rows[1][1]
        per_subject = rows[1][1] * 24 / rows[1][3]
        verdict = "meets" if per_subject <= 60 else "misses"
        print(f"jobs 2 vs jobs 1: {speedup:.2f}x faster")
        print(f"jobs 2, per 24-trial subject: {per_subject:.1f} s ({verdict} the 60 s goal)")
        idle = rows[1][4] * 24 / rows[1][3] / 2
        print(f"CPU work per subject {2 * idle:.1f} s: {idle:.1f} s on two otherwise idle cores")
        print(f"\ndisk per trial by encoding ({args.size_trials} trials each)")
        sizes = {}
        for name, options in (
            ("jpeg + compressedDepth (default)", {}),
            ("jpeg + 16UC1", {"depth": "16UC1"}),
            ("rgb8 + compressedDepth", {"rgb": "rgb8"}),
            ("jpeg + compressedDepth, mcap", {"format": "mcap"}),
        ):
            _, mb, _, _ = _run(root / "size", jobs=1, trials=args.size_trials, **options)
            sizes[name] = mb
            print(f"  {name:<34} {mb:>7.1f} MB")
        default = sizes["jpeg + compressedDepth (default)"]
        print(f"16UC1 / compressedDepth: {sizes['jpeg + 16UC1'] / default:.2f}x the disk")
    finally:
        shutil.rmtree(root, ignore_errors=True)


if __name__ == "__main__":
    main()
