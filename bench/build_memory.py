"""Benchmark: peak memory of build-balanced against the number of trials (issue 18: flat).

For each synced/ folder given (e.g. 1 subject and 15 subjects), in one run: `walkit-data
build-balanced SYNCED --out WORK/<n> --jobs 2` in a new folder, its main process's and its
workers' resident memory sampled every 20 ms from /proc (the main process holds what grows
with the study: the plan, the records, the manifest; a worker holds one trial). With
`--peer-src SRC` the same builds run with another checkout's src/ (e.g. the code before the
change), side by side.

Run: .venv/bin/python bench/build_memory.py SYNCED [SYNCED ...] [--work DIR] [--peer-src DIR]
Writes bench/out/build_memory.json.
"""

from __future__ import annotations

import argparse
import json
import os
import shutil
import subprocess
import sys
import threading
import time
from pathlib import Path
from typing import Any

ROOT = Path(__file__).resolve().parents[1]
OUT = ROOT / "bench" / "out" / "build_memory.json"


def _rss_mib(pid: int) -> float:
    try:
        with open(f"/proc/{pid}/status", encoding="ascii") as handle:
            for line in handle:
                if line.startswith("VmRSS:"):
                    return int(line.split()[1]) / 1024
    except (OSError, ValueError):
        pass
    return 0.0


def _children(pid: int) -> list[int]:
    try:
        with open(f"/proc/{pid}/task/{pid}/children", encoding="ascii") as handle:
            return [int(part) for part in handle.read().split()]
    except OSError:
        return []


def _trials(synced: Path) -> int:
    """The trials sync wrote (index.parquet also lists those it skipped or failed)."""
    from walkit_data.sync.files import read_synced_index

    return sum(1 for entry in read_synced_index(synced) if entry.status == "ok")


def _split_args(synced: Path) -> list[str]:
    """The study's split where synced/ has its subjects (15 of them), else every subject trains
    (what build-balanced did, unasked, before absent split subjects were refused)."""
    from walkit_data.contracts import DEFAULT_TEST_SUBJECTS, DEFAULT_VAL_SUBJECTS
    from walkit_data.sync.files import read_synced_index

    present = {int(entry.subject[1:]) for entry in read_synced_index(synced)}
    if present >= {*DEFAULT_TEST_SUBJECTS, *DEFAULT_VAL_SUBJECTS}:
        return []
    return ["--test-subjects", "", "--val-subjects", ""]


def _build(synced: Path, out: Path, src: Path) -> dict[str, Any]:
    shutil.rmtree(out, ignore_errors=True)
    env = {**os.environ, "PYTHONPATH": str(src)}
    command = [sys.executable, "-c", "from walkit_data.cli import main; main()", "build-balanced",
               str(synced), "--out", str(out), "--jobs", "2", "--no-progress",
               *_split_args(synced)]  # fmt: skip
    started = time.perf_counter()
    process = subprocess.Popen(command, env=env, stdout=subprocess.PIPE, stderr=subprocess.STDOUT)
    peaks = {"main": 0.0, "worker": 0.0}

    def sample() -> None:
        while process.poll() is None:
            peaks["main"] = max(peaks["main"], _rss_mib(process.pid))
            for child in _children(process.pid):
                peaks["worker"] = max(peaks["worker"], _rss_mib(child))
            time.sleep(0.02)

    sampler = threading.Thread(target=sample, daemon=True)
    sampler.start()
    output, _ = process.communicate()
    sampler.join()
    wall = time.perf_counter() - started
    if process.returncode != 0:
        raise SystemExit(f"build-balanced failed ({process.returncode}): {output.decode()[-2000:]}")
    files = sum(1 for path in out.rglob("*") if path.is_file())
    return {
        "wall_s": round(wall, 1),
        "main_peak_mib": round(peaks["main"], 1),
        "worker_peak_mib": round(peaks["worker"], 1),
        "files": files,
    }


def main() -> None:
    parser = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    parser.add_argument("synced", type=Path, nargs="+", help="synced/ folders, labelled")
    parser.add_argument("--work", type=Path, default=Path("/tmp/walkit-bench-build-memory"))
    parser.add_argument("--peer-src", type=Path, help="also build with this src/ (e.g. main's)")
    parser.add_argument("--keep", action="store_true", help="keep the datasets built")
    args = parser.parse_args()
    sources = {"now": ROOT / "src"} | ({"peer": args.peer_src} if args.peer_src else {})
    rows: list[dict[str, Any]] = []
    for synced in args.synced:
        trials = _trials(synced)
        for name, src in sources.items():
            out = args.work / f"{name}-{trials}"
            row = {"code": name, "synced": str(synced), "trials": trials}
            row |= _build(synced, out, src)
            print(json.dumps(row))
            rows.append(row)
            if not args.keep:
                shutil.rmtree(out, ignore_errors=True)
    for name in sources:
        mine = sorted((r for r in rows if r["code"] == name), key=lambda r: r["trials"])
        if len(mine) >= 2:
            small, large = mine[0], mine[-1]
            growth = large["main_peak_mib"] / small["main_peak_mib"]
            per_trial = (large["main_peak_mib"] - small["main_peak_mib"]) / max(
                1, large["trials"] - small["trials"]
            )
            print(f"{name}: main peak x{growth:.2f} from {small['trials']} to {large['trials']} "
                  f"trials ({per_trial:.3f} MiB per trial)")  # fmt: skip
    OUT.parent.mkdir(parents=True, exist_ok=True)
    OUT.write_text(json.dumps(rows, indent=2) + "\n")
    print(f"results: {OUT}")


if __name__ == "__main__":
    main()
