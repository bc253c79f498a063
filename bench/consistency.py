"""Cost of sync's consistency checks (sync/consistency/) against reading the trial they judge.

For each trial of an acquisition (simulated here unless RAW is given): the time of reading its
raw files as sync's read pass does (`RawTrialSource.read`: bag and MVNX, the floor the checks
ride on), and the best of `--repeat` runs of the trial checks on the streams in memory
(`TrialStreams.of` + odometry, turn, walking); then the recording date check over every trial.
Goal: the checks cost under 2 % of the read. Prints one line per trial and a summary.

Run: `.venv/bin/python bench/consistency.py [RAW] [--trials N] [--repeat K]`.
"""

from __future__ import annotations

import argparse
import statistics
import sys
import tempfile
import time
from pathlib import Path

from walkit_data.acquisition.simulate import simulate
from walkit_data.sync import consistency
from walkit_data.sync.clock import TrialEvidence
from walkit_data.sync.pipeline import discover
from walkit_data.sync.trial import AcquisitionConfig, WalkerStreams, XsensStreams


def _evidence(key: str, subject: str, walker: WalkerStreams, xsens: XsensStreams) -> TrialEvidence:
    starts = [int(t) for t, e in zip(walker.trigger_t, walker.trigger_edges, strict=True)
              if e == "start"]  # fmt: skip
    return TrialEvidence(
        key=key, subject=subject, trigger_start_ns=min(starts) if starts else None,
        trigger_stop_ns=None, rec_date_ms=xsens.rec_date_ms, n_frames=xsens.n_frames,
        rate_hz=xsens.frame_rate, duration_s=float(xsens.time_s[-1]),
        bag_start_ns=int(walker.odom_t[0]) if walker.odom_t.size else None, motion=None,
        xsens_file=str(xsens.path), walker_file=str(walker.bag_path),
    )  # fmt: skip


def _velocity(xsens: XsensStreams) -> tuple[object, object] | None:
    ch = xsens.channels
    if "Pelvis_velocity_x" in ch and "Pelvis_velocity_y" in ch:
        return ch["Pelvis_velocity_x"], ch["Pelvis_velocity_y"]
    return None


def main() -> int:
    parser = argparse.ArgumentParser(description=__doc__.split("\n")[0])
    parser.add_argument("raw", nargs="?", type=Path, help="an acquisition (default: simulate)")
    parser.add_argument("--trials", type=int, default=4, help="trials simulated without RAW")
    parser.add_argument("--repeat", type=int, default=5, help="runs of the checks per trial")
    options = parser.parse_args()
    with tempfile.TemporaryDirectory(prefix="walkit-consistency-") as tmp:
        raw = options.raw
        if raw is None:
            raw = Path(tmp) / "raw"
            simulate(raw, subjects=1, seed=5, trials=options.trials, show_progress=False)
        config = AcquisitionConfig.load(raw)
        evidences: list[TrialEvidence] = []
        reads: list[float] = []
        checks: list[float] = []
        for found in discover(raw):
            if found.source is None or found.source.missing() is not None:
                continue
            key = f"{found.subject}/{found.trial}"
            start = time.perf_counter()
            read = found.source.read(config, trial=key)
            read_s = time.perf_counter() - start
            evidence = _evidence(key, found.subject, read.walker, read.xsens)
            evidences.append(evidence)
            best = float("inf")
            for _ in range(options.repeat):
                start = time.perf_counter()
                streams = consistency.TrialStreams.of(
                    evidence, read.walker, read.xsens, found.spec, _velocity(read.xsens),  # type: ignore[arg-type]
                    turn_angle_deg=config.turn_angle_deg,
                )  # fmt: skip
                for check in consistency.CHECKS:
                    if check.func is not None:
                        check.func(streams, consistency.LIMITS)
                best = min(best, time.perf_counter() - start)
            reads.append(read_s)
            checks.append(best)
            print(f"{key}: read {read_s * 1e3:8.1f} ms, checks {best * 1e3:6.2f} ms "
                  f"({best / read_s:.2%})")  # fmt: skip
        start = time.perf_counter()
        consistency.check_recording_dates(evidences)
        dates_s = time.perf_counter() - start
    if not reads:
        print("no trial to measure", file=sys.stderr)
        return 1
    print(
        f"{len(reads)} trials: read median {statistics.median(reads) * 1e3:.1f} ms, checks "
        f"median {statistics.median(checks) * 1e3:.2f} ms (max {max(checks) * 1e3:.2f} ms), "
        f"{sum(checks) / sum(reads):.2%} of the read; recording date check over all trials "
        f"{dates_s * 1e3:.2f} ms"
    )
    return 0


if __name__ == "__main__":
    sys.exit(main())
