"""Benchmark: build-balanced of one simulated subject, local runner vs a Dask LocalCluster.

In one run, over the same synced/ (made first, not timed): the local process pool at 1 and 2 jobs
and `walkit_data.cluster.connect("local:N")` at 1 and 2 workers, each into a fresh dataset/
(labels computed inside the tasks, so nothing is reused). A cluster's start is timed apart from
its build. Goal (issue 17): the 2-worker Dask build within 15 % of the local 2-job build. The
per-task overhead Dask adds is timed with no-op tasks through `run_all`, on the cluster and in
the local pool. The machine's load average is recorded: on a shared machine it moves the numbers.

Run: .venv/bin/python bench/scale.py [--trials K] [--work DIR]
Writes bench/out/scale.json.
"""

from __future__ import annotations

import argparse
import json
import os
import shutil
import tempfile
import time
from pathlib import Path

ROOT = Path(__file__).resolve().parents[1]
OUT = ROOT / "bench" / "out" / "scale.json"
NOOP_TASKS = 200
GOAL = 1.15  # Dask 2 workers / local 2 jobs


def noop(item: int) -> int:
    """A task that does nothing: what is left of its time is the runner's."""
    return item


def _make_synced(work: Path, trials: int | None) -> Path:
    from walkit_data.acquisition.simulate import simulate
    from walkit_data.labelling.pipeline import label_qc
    from walkit_data.sync import sync_acquisition

    raw, synced = work / "raw", work / "synced"
    simulate(raw, subjects=1, seed=0, jobs=2, trials=trials, show_progress=False)
    sync_acquisition(raw, synced, jobs=2, show_progress=False)
    label_qc(synced, work / "reports", jobs=2, show_progress=False)  # build-balanced needs labels
    return synced


def _build(synced: Path, out: Path, jobs: int) -> tuple[float, int]:
    from walkit_data.dataset.build import build_balanced
    from walkit_data.dataset.options import BuildOptions

    shutil.rmtree(out, ignore_errors=True)
    everyone_trains = BuildOptions(test_subjects=(), val_subjects=())  # one subject: no test split
    started = time.perf_counter()
    summary = build_balanced(synced, out, options=everyone_trains, jobs=jobs, show_progress=False)
    return time.perf_counter() - started, summary.frames


def _noop_ms(jobs: int) -> float:
    from walkit_data.parallel import run_all

    started = time.perf_counter()
    outcomes = run_all(noop, list(range(NOOP_TASKS)), jobs=jobs, show_progress=False)
    assert all(o.ok for o in outcomes)
    return (time.perf_counter() - started) / NOOP_TASKS * 1e3


def main() -> None:
    parser = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    parser.add_argument("--trials", type=int, default=None, help="First K trials (default all).")
    parser.add_argument("--work", type=Path, default=None, help="Scratch folder (default tmp).")
    args = parser.parse_args()
    from walkit_data.cluster import connect

    work = args.work or Path(tempfile.mkdtemp(prefix="walkit-scale-"))
    work.mkdir(parents=True, exist_ok=True)
    load_before = os.getloadavg()
    synced = _make_synced(work, args.trials)
    rows: dict[str, dict[str, float]] = {}
    for jobs in (1, 2):
        seconds, frames = _build(synced, work / f"local-{jobs}", jobs)
        rows[f"local --jobs {jobs}"] = {"build_s": seconds, "frames": frames}
    local_noop = _noop_ms(2)
    dask_noop = 0.0
    for workers in (1, 2):
        started = time.perf_counter()
        with connect(f"local:{workers}", inputs=[synced], outputs=[work]):
            start_s = time.perf_counter() - started
            seconds, frames = _build(synced, work / f"dask-{workers}", 1)
            if workers == 1:
                dask_noop = _noop_ms(1)
        rows[f"dask local:{workers}"] = {"build_s": seconds, "frames": frames, "start_s": start_s}
    ratio = rows["dask local:2"]["build_s"] / rows["local --jobs 2"]["build_s"]
    result = {
        "trials": args.trials or "all",
        "cpus": os.cpu_count(),
        "load_average_before": load_before,
        "load_average_after": os.getloadavg(),
        "runs": rows,
        "ratio_dask2_over_local2": ratio,
        "goal": f"<= {GOAL}",
        "noop_ms_per_task": {"dask local:1 (serial)": dask_noop, "local pool --jobs 2": local_noop},
        "dask_overhead_ms_per_task": dask_noop,
    }
    for name, row in rows.items():
        start = f", cluster start {row['start_s']:.1f} s" if "start_s" in row else ""
        print(f"{name:>16}: build {row['build_s']:7.1f} s ({row['frames']:.0f} frames){start}")
    print(f"Dask 2 workers / local 2 jobs: {ratio:.3f} (goal <= {GOAL})")
    print(
        f"no-op task: {dask_noop:.2f} ms on Dask (1 worker, serial), "
        f"{local_noop:.2f} ms in the local pool (2 jobs)"
    )
    print(f"load average before {load_before}, after {result['load_average_after']}")
    OUT.parent.mkdir(parents=True, exist_ok=True)
    OUT.write_text(json.dumps(result, indent=2) + "\n")
    print(f"wrote {OUT}")
    if args.work is None:
        shutil.rmtree(work, ignore_errors=True)


if __name__ == "__main__":
    main()
