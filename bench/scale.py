"""Benchmark: `--scheduler local:2` against `--jobs 2` on the same input, start-up in and out.

In one run, over the same simulated acquisition (`--subjects N`, made first, not timed):

- **start-up included**: the commands as a user runs them (`walkit-data sync`, `label-qc` and
  `build-balanced`, each in its own process, into fresh folders), `--jobs 2` and
  `--scheduler local:2`;
- **start-up excluded**: the same stages in this process, `run_all`'s local pool at 2 jobs
  against `walkit_data.cluster.connect("local:2")`, the cluster started and its workers warmed
  (the stages' modules imported, as in a cluster that ran a command before) before the clock
  starts;
- **per-task overhead**: no-op tasks through `run_all` on the cluster and in the local pool, the
  LocalCluster's start, and the bytes each stage's tasks ship (the pickled function and item
  sent, the pickled outcome returned; measured around `parallel._run_on_cluster`).

From these it says at what study size a cluster of W workers on other machines would pay off
against `--jobs 2` here: the cluster's start and per-task overhead against the per-trial work
it spreads. Goal (issues 17, 31): local:2 within 15 % of --jobs 2 with start-up excluded, for a
4-subject acquisition. The machine's load average is recorded: on a shared machine it moves
the numbers.

Run: .venv/bin/python bench/scale.py [--subjects N] [--trials K] [--work DIR]
Writes bench/out/scale.json.
"""

from __future__ import annotations

import argparse
import json
import os
import pickle
import shutil
import subprocess
import sys
import tempfile
import time
from collections.abc import Callable, Iterator
from contextlib import contextmanager
from pathlib import Path
from typing import Any

import cloudpickle

ROOT = Path(__file__).resolve().parents[1]
OUT = ROOT / "bench" / "out" / "scale.json"
NOOP_TASKS = 200
GOAL = 1.15  # Dask 2 workers / local 2 jobs, start-up excluded
CLI = [sys.executable, "-m", "walkit_data.cli"]
BUILD = ["-q", "--test-subjects", "", "--val-subjects", ""]  # every subject trains
STAGES = ("sync", "label_qc", "build")
STAGE_MODULES = ("walkit_data.sync.pipeline", "walkit_data.labelling.pipeline",
                 "walkit_data.dataset.build")  # fmt: skip


def noop(item: int) -> int:
    """A task that does nothing: what is left of its time is the runner's."""
    return item


def _make_raw(work: Path, subjects: int, trials: int | None) -> Path:
    from walkit_data.acquisition.simulate import simulate

    raw = work / "raw"
    simulate(raw, subjects=subjects, seed=0, jobs=2, trials=trials, show_progress=False)
    return raw


def _cli(args: list[str], cwd: Path, accepted: tuple[int, ...] = (0,)) -> float:
    started = time.perf_counter()
    done = subprocess.run([*CLI, *args], cwd=cwd, capture_output=True, text=True, check=False)
    seconds = time.perf_counter() - started
    if done.returncode not in accepted:
        raise SystemExit(f"{' '.join(args)} failed ({done.returncode}): {done.stderr[-2000:]}")
    return seconds


def _with_startup(work: Path, raw: Path) -> dict[str, dict[str, float]]:
    """Each stage as its own command, into a fresh folder: start-up included."""
    rows: dict[str, dict[str, float]] = {}
    for name, extra in (("--jobs 2", ["--jobs", "2"]), ("local:2", ["--scheduler", "local:2"])):
        root = work / f"cli-{name.strip('-').replace(' ', '').replace(':', '')}"
        root.mkdir()
        rows[name] = {
            "sync_s": _cli(["sync", str(raw), "--out", "synced", "-q", *extra], root),
            # Exit 1 is also a trial whose labels FAIL QC (a few in a 4-subject simulation):
            # the run is complete; the build after it checks every trial's labels.
            "label_qc_s": _cli(
                ["label-qc", "synced", "--out", "reports", "-q", *extra], root, accepted=(0, 1)
            ),
            "build_s": _cli(["build-balanced", "synced", "--out", "dataset", *BUILD, *extra], root),
        }
    return rows


class _Shipped:
    """Bytes sent to and back from the cluster's tasks, per stage call of `run_all`."""

    def __init__(self) -> None:
        self.calls: list[dict[str, Any]] = []

    @contextmanager
    def measuring(self) -> Iterator[None]:
        from walkit_data import parallel

        original = parallel._run_on_cluster

        def measured(on: Any, func: Callable[[Any], Any], items: Any, *args: Any) -> Any:
            sent = [len(cloudpickle.dumps((func, item))) for item in items]
            outcomes = original(on, func, items, *args)
            back = [len(pickle.dumps(outcome)) for outcome in outcomes.values()]
            self.calls.append(
                {
                    "task": getattr(func, "__qualname__", str(func)),
                    "tasks": len(items),
                    "sent_bytes_mean": sum(sent) / max(len(sent), 1),
                    "returned_bytes_mean": sum(back) / max(len(back), 1),
                }
            )
            return outcomes

        parallel._run_on_cluster = measured  # type: ignore[assignment]
        try:
            yield
        finally:
            parallel._run_on_cluster = original


def _stages(raw: Path, root: Path, jobs: int) -> dict[str, float]:
    """sync, label-qc and build-balanced in this process; each stage's seconds."""
    from walkit_data.dataset.build import build_balanced
    from walkit_data.dataset.options import BuildOptions
    from walkit_data.labelling.pipeline import label_qc
    from walkit_data.sync import sync_acquisition

    synced = root / "synced"
    seconds: dict[str, float] = {}
    started = time.perf_counter()
    sync_acquisition(raw, synced, jobs=jobs, show_progress=False)
    seconds["sync_s"] = time.perf_counter() - started
    started = time.perf_counter()
    label_qc(synced, root / "reports", jobs=jobs, show_progress=False)
    seconds["label_qc_s"] = time.perf_counter() - started
    started = time.perf_counter()
    everyone_trains = BuildOptions(test_subjects=(), val_subjects=())
    build_balanced(
        synced, root / "dataset", options=everyone_trains, jobs=jobs, show_progress=False
    )
    seconds["build_s"] = time.perf_counter() - started
    return seconds


def _noop_ms(jobs: int) -> float:
    from walkit_data.parallel import run_all

    started = time.perf_counter()
    outcomes = run_all(noop, list(range(NOOP_TASKS)), jobs=jobs, show_progress=False)
    assert all(o.ok for o in outcomes)
    return (time.perf_counter() - started) / NOOP_TASKS * 1e3


def _without_startup(work: Path, raw: Path) -> tuple[dict[str, dict[str, float]], Any, float]:
    from walkit_data.cluster import connect

    rows = {"--jobs 2": _stages(raw, work / "inproc-jobs2", 2)}
    rows["--jobs 2"]["noop_ms"] = _noop_ms(2)
    shipped = _Shipped()
    started = time.perf_counter()
    with connect("local:2", inputs=[raw], outputs=[work]) as on:
        on.start_local(2)
        # What a cluster that ran a command before has done: import the stages' modules.
        on.client.run(exec, f"import {', '.join(STAGE_MODULES)}")
        start_s = time.perf_counter() - started
        with shipped.measuring():
            rows["local:2"] = _stages(raw, work / "inproc-local2", 1)
        rows["local:2"]["noop_ms"] = _noop_ms(1)
    return rows, shipped.calls, start_s


def _pays_off(start_s: float, per_trial_s: float, overhead_s: float, workers: int) -> float | None:
    """Trials from which W cluster workers beat the local 2 jobs (None: never).

    Local: trials x per-trial work / 2. Cluster: its start (the LocalCluster's here, an upper
    bound for connecting to a running one) + trials x (work + overhead) / W.
    """
    gain = per_trial_s / 2 - (per_trial_s + overhead_s) / workers
    return None if gain <= 0 else start_s / gain


def main() -> None:
    parser = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    parser.add_argument("--subjects", type=int, default=1, help="Simulated subjects (default 1).")
    parser.add_argument("--trials", type=int, default=None, help="First K trials each.")
    parser.add_argument("--work", type=Path, default=None, help="Scratch folder (default tmp).")
    args = parser.parse_args()
    os.environ.setdefault("PYTHONPATH", str(ROOT / "src"))
    work = args.work or Path(tempfile.mkdtemp(prefix="walkit-scale-"))
    work.mkdir(parents=True, exist_ok=True)
    load_before = os.getloadavg()
    raw = _make_raw(work, args.subjects, args.trials)
    trials = sum(1 for _ in raw.glob("S*/T*/"))
    with_startup = _with_startup(work, raw)
    without_startup, shipped, start_s = _without_startup(work, raw)
    ratios = {
        f"{kind} {stage}": rows["local:2"][f"{stage}_s"] / rows["--jobs 2"][f"{stage}_s"]
        for kind, rows in (("with start-up", with_startup), ("without start-up", without_startup))
        for stage in STAGES
    }
    local = without_startup["--jobs 2"]
    per_trial_s = 2 * sum(local[f"{stage}_s"] for stage in STAGES) / trials  # one worker's
    # Each trial goes through every run_all call of the stages (sync and build have two each).
    overhead_s = max(len(shipped), 1) * without_startup["local:2"]["noop_ms"] / 1e3
    pays_off = {
        f"{workers} workers": _pays_off(start_s, per_trial_s, overhead_s, workers)
        for workers in (2, 4, 8, 32)
    }
    result = {
        "subjects": args.subjects,
        "trials": trials,
        "cpus": os.cpu_count(),
        "load_average_before": load_before,
        "load_average_after": os.getloadavg(),
        "with_startup": with_startup,
        "without_startup": without_startup,
        "ratios_local2_over_jobs2": ratios,
        "goal": f"<= {GOAL} without start-up",
        "cluster_start_s": start_s,
        "shipped_per_task": shipped,
        "per_trial_work_s": per_trial_s,
        "pays_off_from_trials": pays_off,
    }
    for kind, rows in (("start-up included", with_startup), ("start-up excluded", without_startup)):
        for name, row in rows.items():
            noop_ms = f", no-op task {row['noop_ms']:.2f} ms" if "noop_ms" in row else ""
            print(
                f"{kind:>18} {name:>9}: sync {row['sync_s']:6.1f} s, label-qc "
                f"{row['label_qc_s']:6.1f} s, build {row['build_s']:6.1f} s{noop_ms}"
            )
    for name, ratio in ratios.items():
        print(f"local:2 / --jobs 2, {name}: {ratio:.3f}")
    print(f"LocalCluster start (2 workers, warmed): {start_s:.1f} s")
    for call in shipped:
        print(
            f"  {call['task']}: {call['tasks']} tasks, {call['sent_bytes_mean']:.0f} B sent and "
            f"{call['returned_bytes_mean']:.0f} B returned per task"
        )
    for name, trials_needed in pays_off.items():
        verdict = "never (the same CPUs)" if trials_needed is None else f"{trials_needed:.0f}"
        print(f"cluster of {name} on other machines pays off from trials: {verdict}")
    after = result["load_average_after"]
    print(f"{trials} trials; load average before {load_before}, after {after}")
    OUT.parent.mkdir(parents=True, exist_ok=True)
    OUT.write_text(json.dumps(result, indent=2) + "\n")
    print(f"wrote {OUT}")
    if args.work is None:
        shutil.rmtree(work, ignore_errors=True)


if __name__ == "__main__":
    main()
