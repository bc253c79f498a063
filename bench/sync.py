"""Benchmark of `walkit-data sync` against the reading floor, side by side in one run.

Measures, on simulated acquisitions (made here unless given):

1. speed: `walkit-data sync --jobs 1` of one subject's 24 trials (a subprocess: start-up
   included) against the reading floor of the same files, i.e. iterating every raw message of
   every bag with rosbags (no deserialisation) plus one bare lxml iterparse pass over every MVNX
   (no number conversion); goal <= 2x. Then `--jobs 2` against `--jobs 1` (goal: faster).
   The sides are timed in `--rounds` interleaved rounds (floor, start-up, sync --jobs 1,
   sync --jobs 2; the floor once more at the end) and each side's best is kept, so a busy
   machine slows every side alike; every round's times are in the results.
2. memory: peak RSS of `walkit-data sync` on a 1-minute and on a 5-minute trial (goal: flat).
3. accuracy: |sync.json xsens_start_ns - truth.json xsens_start_ns| over a few subjects, with and
   without --faults (goal: p95 <= 2 ms, max <= 5 ms), and detection of dropped and duplicated
   frames; optionally the same without recDate anchors (MVN 2019 exports) to show the fallback.

Also, on the same subject: the CPU seconds of every sync phase (the real functions wrapped in
place, in one in-process run) beside the floor's two parts and the CLI's imports, each as a share
of the floor: where sync's time goes beyond reading.

Run: `.venv/bin/python bench/sync.py [--work DIR] [--clock-subjects N] [--no-long]`.
"""

from __future__ import annotations

import argparse
import json
import os
import re
import shutil
import subprocess
import sys
import tempfile
import time
from pathlib import Path

CLI = [sys.executable, "-m", "walkit_data.cli"]
LONG_PROTOCOL = """
extends = "walkit"
name = "walkit-long"
description = "one trial of {minutes} minutes (long standing phases)"
repetitions = 1
speeds_mps = [0.7]

[phases]
standing_before_s = {standing}
standing_after_s = {standing}
"""


def simulate(
    out: Path,
    *,
    subjects: int,
    seed: int,
    faults: bool = False,
    trials: int | None = None,
    protocol: Path | None = None,
) -> Path:
    """Simulate raw/ with the project's simulator (skipped when complete already)."""
    from walkit_data.acquisition.simulate import SimulateOptions
    from walkit_data.acquisition.simulate import simulate as run

    options = SimulateOptions(faults=faults)
    run(out, subjects=subjects, seed=seed, trials=trials, protocol_path=protocol,
        options=options, show_progress=True, jobs=2)  # fmt: skip
    return out


def _iterate_bags(raw: Path) -> None:
    """Every bag message, raw (no deserialisation): the floor's first part."""
    from rosbags.highlevel import AnyReader

    for trial in sorted(raw.glob("S*/T*")):
        bag = trial / "walker.bag"
        if not bag.exists():
            bag = trial / "walker"
        with AnyReader([bag]) as reader:
            for _ in reader.messages():
                pass


def _iterparse_mvnx(raw: Path) -> None:
    """One bare lxml pass over every MVNX (no number conversion): the floor's second part."""
    from lxml import etree

    for trial in sorted(raw.glob("S*/T*")):
        for _, element in etree.iterparse(str(trial / "xsens.mvnx"), events=("end",)):
            element.clear()


def reading_floor(raw: Path) -> tuple[float, float]:
    """Wall and CPU seconds to iterate every bag message (no deserialisation) and iterparse
    every MVNX."""
    start = time.perf_counter()
    cpu = time.process_time()
    _iterate_bags(raw)
    _iterparse_mvnx(raw)
    return time.perf_counter() - start, time.process_time() - cpu


def timed_sync(raw: Path, out: Path, jobs: int) -> tuple[float, int, int, float]:
    """Wall seconds, exit code, peak RSS (kB, largest process) and CPU seconds (all processes)
    of one `walkit-data sync`."""
    shutil.rmtree(out, ignore_errors=True)
    wrapper = (
        "import resource, subprocess, sys, time;"
        "t = time.perf_counter();"
        "rc = subprocess.run(sys.argv[1:]).returncode;"
        "u = resource.getrusage(resource.RUSAGE_CHILDREN);"
        "print(time.perf_counter() - t, rc, u.ru_maxrss, u.ru_utime + u.ru_stime)"
    )
    cmd = [*CLI, "sync", str(raw), "--out", str(out), "--jobs", str(jobs), "-q"]
    result = subprocess.run([sys.executable, "-c", wrapper, *cmd], capture_output=True, text=True)
    wall, rc, rss, cpu = result.stdout.split()[-4:]
    return float(wall), int(rc), int(rss), float(cpu)


def start_up() -> tuple[float, float]:
    """Wall and CPU seconds of `walkit-data sync --help`: the CLI's import and start-up."""
    import resource

    before = resource.getrusage(resource.RUSAGE_CHILDREN)
    start = time.perf_counter()
    subprocess.run([*CLI, "sync", "--help"], capture_output=True, check=True)
    after = resource.getrusage(resource.RUSAGE_CHILDREN)
    cpu = after.ru_utime + after.ru_stime - before.ru_utime - before.ru_stime
    return time.perf_counter() - start, cpu


def _drop_matches(frames: object, truth: list[int], tolerance: int = 2) -> tuple[int, int, int]:
    """(found, false alarms, missed) of dropped frames by position: a detected gap's frame
    numbers (frame_index plus the gaps before it) matched to injected ones within `tolerance`
    frames (inside a stamp-jitter burst a drop's place is uncertain by a frame or two)."""
    import numpy as np

    gap = frames["gap_before"].to_numpy().astype(np.int64)  # type: ignore[index]
    nominal = np.arange(gap.size) + np.cumsum(gap)
    detected = [int(k) - 1 - j for k, g in zip(nominal, gap, strict=True) for j in range(g)]
    free = sorted(truth)
    found = 0
    for k in sorted(detected):
        near = [t for t in free if abs(t - k) <= tolerance]
        if near:
            free.remove(min(near, key=lambda t: abs(t - k)))
            found += 1
    return found, len(detected) - found, len(free)


def clock_errors(raw: Path, synced: Path) -> dict[str, object]:
    """Clock error distribution and camera-fault detection against truth.json."""
    import numpy as np
    import pandas as pd

    index = pd.read_parquet(synced / "index.parquet")
    errors, methods = [], {}
    dropped = [0, 0]
    duplicated = [0, 0]
    by_place = [0, 0, 0]  # found, false alarms, missed
    exact_place = 0
    for row in index.itertuples():
        if row.status != "ok":
            continue
        sync = json.loads((synced / row.subject / row.trial / "sync.json").read_text())
        truth = json.loads((raw / row.subject / row.trial / "truth.json").read_text())
        errors.append(abs(sync["xsens_start_ns"] - truth["xsens_start_ns"]) / 1e6)
        methods[sync["method"]] = methods.get(sync["method"], 0) + 1
        dropped[0] += len(truth["dropped_frames"])
        dropped[1] += sum(d["missing"] for d in sync["camera"]["dropped_frames"])
        duplicated[0] += len(truth["duplicated_frames"])
        duplicated[1] += len(sync["camera"]["duplicated_frames"]["exact_removed"])
        frames = pd.read_parquet(synced / row.subject / row.trial / "frames.parquet")
        found, false, missed = _drop_matches(frames, truth["dropped_frames"])
        exact_place += _drop_matches(frames, truth["dropped_frames"], tolerance=0)[0]
        for i, value in enumerate((found, false, missed)):
            by_place[i] += value
    e = np.asarray(errors)
    return {
        "trials": int(e.size),
        "failed": int((index["status"] == "failed").sum()),
        "p50_ms": float(np.percentile(e, 50)),
        "p95_ms": float(np.percentile(e, 95)),
        "max_ms": float(e.max()),
        "methods": methods,
        "dropped_true_detected": dropped,
        "dropped_found_false_missed": by_place,
        "dropped_found_at_exact_frame": exact_place,
        "duplicated_true_detected": duplicated,
    }


def strip_anchors(raw: Path, out: Path) -> Path:
    """A copy of raw/ whose MVNX exports lack recDateMSecsSinceEpoch (as MVN 2019 writes)."""
    shutil.rmtree(out, ignore_errors=True)
    pattern = re.compile(rb' recDateMSecsSinceEpoch="\d+"')
    for path in sorted(raw.rglob("*")):
        target = out / path.relative_to(raw)
        if path.is_dir():
            target.mkdir(parents=True, exist_ok=True)
        elif path.name == "xsens.mvnx":
            with path.open("rb") as src, target.open("wb") as dst:
                head = src.read(1 << 16)
                dst.write(pattern.sub(b"", head, count=1))
                shutil.copyfileobj(src, dst)
        else:
            os.link(path, target)
    return out


def cli_rss_mb() -> float:
    """Peak RSS (MB) of `walkit-data sync --help`: what the imports alone take."""
    wrapper = (
        "import resource, subprocess, sys;"
        "subprocess.run(sys.argv[1:], capture_output=True);"
        "print(resource.getrusage(resource.RUSAGE_CHILDREN).ru_maxrss)"
    )
    result = subprocess.run(
        [sys.executable, "-c", wrapper, *CLI, "sync", "--help"], capture_output=True, text=True
    )
    return round(int(result.stdout.split()[-1]) / 1024, 1)


# Where sync's CPU time goes, phase by phase: (label, module, function), each wrapped in place.
# Nested phases are listed under their parent and are part of its time.
PHASES = (
    ("read the walker bag (rosbags)", "walkit_data.sync.sources", "read_walker"),
    ("read the MVNX (lxml + numbers)", "walkit_data.sync.sources", "read_xsens"),
    ("  of which: text to numbers (Arrow CSV)", "walkit_data.sync.mvnx", "_parse_block"),
    ("camera frames and drops", "walkit_data.sync.pipeline", "build_frames"),
    ("clock evidence (motion fit)", "walkit_data.sync.pipeline", "_trial_evidence"),
    ("consistency checks", "walkit_data.sync.consistency", "check_trial"),
    ("trial cache writes (Arrow IPC)", "walkit_data.sync.columns", "write_ipc"),
    ("pass 2: clock, resampling, writes", "walkit_data.sync.pipeline", "finish_trial"),
    ("  of which: Parquet writes", "walkit_data.sync.pipeline", "_write_parquet"),
)


def phase_breakdown(raw: Path, out: Path) -> dict[str, float]:
    """CPU seconds of each sync phase (PHASES) in one in-process `sync --jobs 1`, the floor's two
    parts beside, and the CLI's imports in a fresh interpreter (what the in-process floor never
    pays)."""
    import importlib

    spent: dict[str, float] = {}
    originals = []
    for label, module_name, name in PHASES:
        module = importlib.import_module(module_name)
        function = getattr(module, name)
        originals.append((module, name, function))

        def timed(*args: object, _f=function, _label=label, **kwargs: object) -> object:
            started = time.process_time()
            try:
                return _f(*args, **kwargs)
            finally:
                spent[_label] = spent.get(_label, 0.0) + time.process_time() - started

        setattr(module, name, timed)
    from walkit_data.sync.pipeline import sync_acquisition

    shutil.rmtree(out, ignore_errors=True)
    started = time.process_time()
    try:
        sync_acquisition(raw, out, jobs=1, show_progress=False)
    finally:
        for module, name, function in originals:
            setattr(module, name, function)
    total = time.process_time() - started
    top = sum(value for label, value in spent.items() if not label.startswith(" "))
    result = {label: spent.get(label, 0.0) for label, _, _ in PHASES}
    result["everything else in sync (index, session fit, stamps)"] = total - top
    result["sync in process, total"] = total
    for label, part in (
        ("floor: rosbags iteration", _iterate_bags),
        ("floor: lxml iterparse", _iterparse_mvnx),
    ):
        started = time.process_time()
        part(raw)
        result[label] = time.process_time() - started
    imports = (
        "import resource, subprocess, sys;"
        "subprocess.run([sys.executable, '-c', sys.argv[1]]);"
        "u = resource.getrusage(resource.RUSAGE_CHILDREN); print(u.ru_utime + u.ru_stime)"
    )
    modules = "import walkit_data.cli, walkit_data.sync.pipeline"
    done = subprocess.run([sys.executable, "-c", imports, modules], capture_output=True, text=True)
    result["CLI start-up: interpreter and imports"] = float(done.stdout.split()[-1])
    return result


def machine_load() -> str:
    try:
        one, five, _ = os.getloadavg()
    except OSError:
        return "load unknown"
    return f"load average {one:.1f} / {five:.1f} on {os.cpu_count()} CPUs"


def main() -> None:
    parser = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    parser.add_argument(
        "--work", type=Path, default=Path(tempfile.gettempdir()) / "walkit-bench-sync"
    )
    parser.add_argument("--clock-subjects", type=int, default=2)
    parser.add_argument("--no-long", action="store_true", help="skip the 1/5-minute RSS trials")
    parser.add_argument("--no-anchor-check", action="store_true")
    parser.add_argument("--no-clock", action="store_true", help="skip the clock accuracy part")
    parser.add_argument("--raw-speed", type=Path, help="an existing one-subject raw/ to time")
    parser.add_argument(
        "--rounds", type=int, default=2, help="interleaved speed rounds (best of each side kept)"
    )
    parser.add_argument("--raw-plain", type=Path, help="an existing raw/ for the clock check")
    parser.add_argument("--raw-faults", type=Path, help="an existing --faults raw/")
    args = parser.parse_args()
    work: Path = args.work
    work.mkdir(parents=True, exist_ok=True)
    report: dict[str, object] = {"machine": machine_load()}

    # 1. speed: one subject, 24 trials
    raw = args.raw_speed or simulate(work / "raw-speed", subjects=1, seed=101)
    reading_floor(raw)  # warm the page cache for both sides
    # Interleaved rounds, the best of each side kept: every side sees the machine's load alike.
    floors, ones, twos, ups = [], [], [], []
    for _ in range(args.rounds):
        floors.append(reading_floor(raw))
        ups.append(start_up())
        ones.append(timed_sync(raw, work / "synced-j1", 1))
        twos.append(timed_sync(raw, work / "synced-j2", 2))
    floors.append(reading_floor(raw))
    floor, floor_cpu = min(f[0] for f in floors), min(f[1] for f in floors)
    startup, startup_cpu = min(u[0] for u in ups), min(u[1] for u in ups)
    sync1, rc1, rss1, cpu1 = min(ones)
    sync2, rc2, rss2, cpu2 = min(twos)
    cpu1, cpu2 = min(r[3] for r in ones), min(r[3] for r in twos)
    rc1, rc2 = max(r[1] for r in ones), max(r[1] for r in twos)
    size_mb = sum(p.stat().st_size for p in raw.rglob("*") if p.is_file()) / 1e6
    report["speed"] = {
        "trials": len(list(raw.glob("S*/T*"))),
        "rounds": args.rounds,
        "all_s": {
            "floor": [round(f[0], 2) for f in floors],
            "sync_jobs1": [round(r[0], 2) for r in ones],
            "sync_jobs2": [round(r[0], 2) for r in twos],
        },
        "raw_MB": round(size_mb, 1),
        "floor_s": round(floor, 2),
        "floor_cpu_s": round(floor_cpu, 2),
        "sync_jobs1_s": round(sync1, 2),
        "sync_jobs1_cpu_s": round(cpu1, 2),
        "sync_jobs2_s": round(sync2, 2),
        "sync_jobs2_cpu_s": round(cpu2, 2),
        "ratio_jobs1_to_floor": round(sync1 / floor, 2),
        "cpu_ratio_jobs1_to_floor": round(cpu1 / floor_cpu, 2),
        "ratio_jobs2_to_jobs1": round(sync2 / sync1, 2),
        "cli_start_up_s": round(startup, 2),
        "cli_start_up_cpu_s": round(startup_cpu, 2),
        "ratio_jobs1_minus_start_up_to_floor": round((sync1 - startup) / floor, 2),
        "cpu_ratio_jobs1_minus_start_up_to_floor": round((cpu1 - startup_cpu) / floor_cpu, 2),
        "peak_rss_MB": [round(rss1 / 1024, 1), round(rss2 / 1024, 1)],
        "exit_codes": [rc1, rc2],
    }
    print(f"[speed] {machine_load()}; best of {args.rounds} interleaved rounds")
    print(f"  reading floor (rosbags iterate + lxml iterparse): {floor:7.2f} s wall "
          f"{floor_cpu:6.2f} s CPU ({size_mb:.0f} MB)")  # fmt: skip
    print(f"  walkit-data sync --jobs 1 (start-up included):    {sync1:7.2f} s wall "
          f"{cpu1:6.2f} s CPU; ratio {sync1 / floor:.2f}x wall, {cpu1 / floor_cpu:.2f}x CPU "
          "(goal <= 2x)")  # fmt: skip
    print(f"  walkit-data sync --jobs 2:                        {sync2:7.2f} s wall "
          f"{cpu2:6.2f} s CPU; wall ratio to --jobs 1 {sync2 / sync1:.2f} (goal < 1)")  # fmt: skip
    print(f"  CLI start-up alone (walkit-data sync --help):     {startup:7.2f} s wall "
          f"{startup_cpu:6.2f} s CPU; --jobs 1 without it: {(sync1 - startup) / floor:.2f}x wall, "
          f"{(cpu1 - startup_cpu) / floor_cpu:.2f}x CPU")  # fmt: skip
    rounds = report["speed"]["all_s"]  # type: ignore[index]
    print(f"  every round (s): floor {rounds['floor']}, --jobs 1 {rounds['sync_jobs1']}, "
          f"--jobs 2 {rounds['sync_jobs2']}")  # fmt: skip

    phases = phase_breakdown(raw, work / "synced-phases")
    report["speed"]["cpu_phases_s"] = {k: round(v, 3) for k, v in phases.items()}  # type: ignore[index]
    floor_parts = phases["floor: rosbags iteration"] + phases["floor: lxml iterparse"]
    print("  CPU seconds by phase (one in-process sync --jobs 1; share of the floor's CPU):")
    for label, seconds in phases.items():
        print(f"    {label:<55} {seconds:6.2f} s  {seconds / floor_parts:6.1%}")

    # 2. memory: a 1-minute and a 5-minute trial
    if not args.no_long:
        rss = {}
        for minutes, standing in ((1, 20.0), (5, 140.0)):
            protocol = work / f"long{minutes}.toml"
            protocol.write_text(LONG_PROTOCOL.format(minutes=minutes, standing=standing))
            long_raw = simulate(work / f"raw-{minutes}min", subjects=1, seed=200 + minutes,
                                trials=1, protocol=protocol)  # fmt: skip
            _, rc, peak, _ = timed_sync(long_raw, work / f"synced-{minutes}min", 1)
            truth = json.loads(next(long_raw.glob("S*/T*/truth.json")).read_text())
            length = (truth["end_ns"] - truth["start_ns"]) / 1e9
            rss[f"{minutes}min"] = {
                "trial_s": round(length, 1),
                "peak_rss_MB": round(peak / 1024, 1),
                "exit": rc,
            }
            print(f"[memory] {length:6.1f} s trial: peak RSS {peak / 1024:7.1f} MB (exit {rc})")
        report["memory"] = rss
        one, five = rss["1min"]["peak_rss_MB"], rss["5min"]["peak_rss_MB"]
        print(f"  ratio 5-min / 1-min peak RSS: {five / one:.2f} (flat = ~1)")

        base = cli_rss_mb()
        report["memory"]["cli_baseline_rss_MB"] = base  # type: ignore[index]
        print(f"  CLI alone (walkit-data sync --help): peak RSS {base:.1f} MB")

    # 3. clock accuracy, with and without faults (and without anchors)
    accuracy = {}
    for label, faults in () if args.no_clock else (("plain", False), ("faults", True)):
        given = args.raw_faults if faults else args.raw_plain
        acq = given or simulate(work / f"raw-clock-{label}", subjects=args.clock_subjects,
                                seed=300 + int(faults), faults=faults)  # fmt: skip
        out = work / f"synced-clock-{label}"
        timed_sync(acq, out, 2)
        accuracy[label] = clock_errors(acq, out)
        if label == "plain" and not args.no_anchor_check:
            bare = strip_anchors(acq, work / "raw-clock-no-anchor")
            out = work / "synced-clock-no-anchor"
            timed_sync(bare, out, 2)
            accuracy["no-anchor"] = clock_errors(bare, out)
    report["clock"] = accuracy
    for label, values in accuracy.items():
        print(
            f"[clock {label:9s}] {values['trials']} trials ({values['failed']} failed): |error| "
            f"p50 {values['p50_ms']:.2f} ms, p95 {values['p95_ms']:.2f} ms, "
            f"max {values['max_ms']:.2f} ms; dropped true/detected "
            f"{values['dropped_true_detected']} (by place +-2 frames: found/false/missed "
            f"{values['dropped_found_false_missed']}, at the exact frame "
            f"{values['dropped_found_at_exact_frame']}), duplicated "
            f"{values['duplicated_true_detected']}; "
            f"{values['methods']}"
        )
    (work / "bench_sync.json").write_text(json.dumps(report, indent=2) + "\n")
    print(f"results: {work / 'bench_sync.json'}")


if __name__ == "__main__":
    main()
