"""Benchmark: labelling + QC (report included) of 48 simulated trials, and label accuracy.

Run: .venv/bin/python bench/label_qc.py [--profile default|clinical] [--synced DIR --raw DIR]
[--jobs 2]

Without --synced it simulates 2 subjects (48 trials) of the profile with `walkit-data simulate`
and syncs them into bench/out/ (bench/out/clinical/ for the clinical profile; kept, so a rerun
starts at the timing). It then times `label_qc` from scratch
(--force) against the goal of 20 s, and, from truth.json, scores the final transitions beside
the reference rule (the study's baseline), raw JOY and raw VEL, and the HS/TO events.
"""

from __future__ import annotations

import argparse
import os
import resource
import sys
import time
from pathlib import Path

GOAL_S = 20.0
FRAME_MS = 1000.0 / 30.0  # one camera frame


def _cpu_s() -> float:
    own = resource.getrusage(resource.RUSAGE_SELF)
    children = resource.getrusage(resource.RUSAGE_CHILDREN)  # the finished worker processes
    return own.ru_utime + own.ru_stime + children.ru_utime + children.ru_stime


def _prepare(out: Path, jobs: int, faults: bool, profile: str) -> tuple[Path, Path]:
    from walkit_data.acquisition.simulate import SimulateOptions, simulate
    from walkit_data.sync import sync_acquisition

    raw, synced = out / "raw", out / "synced"
    options = SimulateOptions(faults=faults, profile=profile)
    simulate(raw, subjects=2, seed=11, jobs=jobs, options=options)
    sync_acquisition(raw, synced, jobs=jobs)
    return raw, synced


def main() -> None:
    parser = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    parser.add_argument("--synced", type=Path, default=None)
    parser.add_argument("--raw", type=Path, default=None)
    parser.add_argument("--out", type=Path, default=None)
    parser.add_argument("--profile", choices=("default", "clinical"), default="default")
    parser.add_argument("--jobs", type=int, default=2)
    parser.add_argument("--faults", action="store_true", help="simulate with --faults")
    args = parser.parse_args()
    if args.out is None:
        out = Path(__file__).parent / "out"
        args.out = out if args.profile == "default" else out / args.profile

    sys.path.insert(0, str(Path(__file__).resolve().parents[1] / "tests"))
    import numpy as np

    from labelling.truth_eval import Scores, read_truth
    from walkit_data.labelling import label_trial
    from walkit_data.labelling.pipeline import label_qc
    from walkit_data.sync.index import read_synced_index

    if args.synced is None:
        raw, synced = _prepare(args.out, args.jobs, args.faults, args.profile)
    else:
        synced = args.synced
        raw = args.raw if args.raw is not None else synced.parent / "raw"
    trials = [entry.path for entry in read_synced_index(synced) if entry.status == "ok"]
    reports = args.out / "reports"

    load_before = os.getloadavg()[0]
    cpu0 = _cpu_s()
    started = time.perf_counter()
    summary = label_qc(synced, reports, jobs=args.jobs, force=True, show_progress=False)
    seconds = time.perf_counter() - started
    cpu = _cpu_s() - cpu0
    print(f"label-qc of {len(trials)} trials, --jobs {args.jobs}, report included: {seconds:.1f} s")
    verdict = "met" if seconds <= GOAL_S else "MISSED"
    print(f"goal {GOAL_S:.0f} s: ratio {seconds / GOAL_S:.2f} ({verdict})")
    print(
        f"CPU time of all processes: {cpu:.1f} s ({cpu / max(1, len(trials)):.2f} s per trial); "
        f"on {args.jobs} idle cores that is about {cpu / args.jobs:.1f} s "
        f"(load average before the run: {load_before:.1f} on {os.cpu_count()} CPUs)"
    )
    print(f"verdicts: {summary.verdicts}; report {summary.index_html}")

    scores = Scores()
    for trial_dir in trials:
        truth_dir = raw / trial_dir.parent.name / trial_dir.name
        if (truth_dir / "truth.json").is_file():
            scores.add(trial_dir.name, read_truth(truth_dir), label_trial(trial_dir))
    if scores.errors_ms["final"]:
        print("\ntransition error against truth.json (final = Xsens-corrected label):")
        print(scores.table())
        for key in ("final", "rule", "joy", "vel"):
            print(
                f"  {key:6s} within ±1 frame {100 * scores.within(key):5.1f} %, "
                f"±3 frames {100 * scores.within(key, 3 * FRAME_MS):5.1f} %"
            )
        coverage = scores.interval_coverage()
        if coverage is not None:
            share, width = coverage
            print(
                f"95 % intervals of the final transitions: contain the truth for "
                f"{100 * share:.1f} % (goal 93-97 %), median width {width:.1f} ms"
            )
            for origin, (o_share, o_width, count) in scores.interval_coverage_by_origin().items():
                print(
                    f"  {origin:12s} n {count:4d}: {100 * o_share:5.1f} %, median {o_width:7.1f} ms"
                )
        gain = 100 * (scores.within("final") - scores.within("rule"))
        print(
            f"gain of the improved rule over the reference rule: {gain:+.1f} points within ±33 ms"
        )
        print("turn start and end only (where the two Xsens rules differ):")
        for key in ("final", "rule", "joy", "vel"):
            a = np.abs(scores.turn_errors(key))
            ok = a[np.isfinite(a)]
            share = 100 * np.mean(np.nan_to_num(a, nan=np.inf) <= 33.4)
            print(
                f"  {key:6s} n {len(a)}: within ±33 ms {share:5.1f} %, "
                f"p50 {np.percentile(ok, 50):6.1f} ms, p95 {np.percentile(ok, 95):7.1f} ms, "
                f"max {ok.max():7.1f} ms"
            )


if __name__ == "__main__":
    main()
