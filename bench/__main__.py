"""Run the benchmarks: `python -m bench [NAME ...] [--full] [--list] [-- ARGS]` (`make bench`).

Each benchmark is a script of this folder, runnable alone (its docstring says what it measures
and against what). Without names this runs the quick set, each script on small inputs, to see
that every measurement still runs and roughly where it stands; `--full` runs the chosen scripts
with their own defaults, the runs whose numbers the README and the issues quote. Arguments after
`--` go to the one chosen script (`python -m bench postprocess -- results/ --split val`).
Exit status: 0 when every script ran, 1 when one failed (each is run, whatever the others did),
2 on a usage error.
"""

from __future__ import annotations

import argparse
import importlib.util
import shlex
import subprocess
import sys
import time
from dataclasses import dataclass
from pathlib import Path

HERE = Path(__file__).resolve().parent
ROOT = HERE.parent


@dataclass(frozen=True)
class Bench:
    """One benchmark script, its small quick run and what it needs beyond the base install."""

    script: str
    quick: tuple[str, ...] | None  # None: not in the quick set (needs an input or a browser)
    needs: tuple[str, ...] = ()  # importable modules (extras) it needs
    about: str = ""


BENCHES: dict[str, Bench] = {
    "simulate": Bench(
        "simulate.py", ("--trials", "2", "--size-trials", "1"), about="simulate, --jobs 1 vs 2"
    ),
    "mvnx": Bench(
        "mvnx.py",
        ("--minutes", "0.5", "--repeat", "1", "--rss-minutes", "0.5"),
        needs=("mvnx",),
        about="read_mvnx vs the PyPI mvnx package",
    ),
    "consistency": Bench(
        "consistency.py",
        ("--trials", "2", "--repeat", "3"),
        about="sync's consistency checks vs reading the trial",
    ),
    "sync": Bench(
        "sync.py", None, about="sync vs the reading floor; RSS; clock error (one subject: long)"
    ),
    "label_qc": Bench("label_qc.py", None, about="label-qc of 48 trials; transition errors"),
    "identical": Bench(
        "identical.py", None, about="every stage's output hashed file by file (a refactor's check)"
    ),
    "dataset": Bench(
        "dataset.py", ("--trials", "2"), about="PNG writing, 2 workers vs a cv2.imwrite loop"
    ),
    "decoder": Bench(
        "decoder.py",
        ("--iterations", "100", "--warmup", "20", "--resnet-iterations", "5"),
        needs=("torch",),
        about="per-prediction latency vs a ResNet-50 forward",
    ),
    "review": Bench(
        "review.py", None, needs=("selenium",), about="review page in headless Chromium"
    ),
    "scale": Bench(
        "scale.py", ("--trials", "2"), needs=("distributed",), about="local runner vs Dask"
    ),
    "postprocess": Bench(
        "postprocess.py", None, about="online post-processing variants (needs RESULTS)"
    ),
    "build": Bench(
        "build.py", None, about="build-balanced at 640x480 vs its read/decode/write floor (long)"
    ),
    "build_memory": Bench(
        "build_memory.py", None, about="build-balanced peak RSS vs trials (SYNCED SYNCED...)"
    ),
    "hub": Bench(
        "hub.py", None, needs=("datasets",), about="load_dataset times, files, shards (DATASET)"
    ),
    "balanced_truth": Bench(
        "balanced_truth.py", None, about="balanced frames against truth.json (DATASET RAW)"
    ),
    "calibration": Bench(
        "calibration.py", None, about="intervals' coverage, widths, ECE on seed 2028 (long)"
    ),
    "calibration_fit": Bench(
        "calibration_fit.py", None, about="the interval model's constants (FIT.csv)"
    ),
    "gait_phases": Bench(
        "gait_phases.py", None, about="gait phases from the MVNX files vs published ranges"
    ),
    "focus": Bench(
        "focus.py", None, about="plain vs mask-guided decoder: focus, F1, counterfactuals (long)"
    ),
    "train_profile": Bench(
        "train_profile.py", None, about="where a training epoch's time goes (DATASET)"
    ),
}


def _parse(argv: list[str]) -> tuple[argparse.Namespace, list[str]]:
    extra: list[str] = []
    if "--" in argv:
        at = argv.index("--")
        argv, extra = argv[:at], argv[at + 1 :]
    parser = argparse.ArgumentParser(prog="python -m bench", description=__doc__.split("\n")[0])
    parser.add_argument("names", nargs="*", help=f"benchmarks to run: {', '.join(BENCHES)}")
    parser.add_argument("--full", action="store_true", help="each script's own (long) defaults")
    parser.add_argument("--list", action="store_true", help="list the benchmarks and stop")
    options = parser.parse_args(argv)
    unknown = [name for name in options.names if name not in BENCHES]
    if unknown:
        parser.error(f"unknown benchmark {', '.join(unknown)} (known: {', '.join(BENCHES)})")
    if extra and len(options.names) != 1:
        parser.error("arguments after -- need exactly one benchmark name")
    return options, extra


def _command(bench: Bench, *, full: bool, extra: list[str]) -> list[str]:
    args = list(extra) if extra else ([] if full or bench.quick is None else list(bench.quick))
    return [sys.executable, str(HERE / bench.script), *args]


def _missing(bench: Bench) -> list[str]:
    return [module for module in bench.needs if importlib.util.find_spec(module) is None]


def main(argv: list[str] | None = None) -> int:
    options, extra = _parse(sys.argv[1:] if argv is None else argv)
    if options.list:
        for name, bench in BENCHES.items():
            quick = "quick" if bench.quick is not None else "by name"
            print(f"{name:12} {quick:8} {bench.about}")
        return 0
    names = options.names or [name for name, bench in BENCHES.items() if bench.quick is not None]
    results: list[tuple[str, str, float]] = []
    for name in names:
        bench = BENCHES[name]
        missing = _missing(bench)
        if missing:
            results.append((name, f"skipped (no {', '.join(missing)})", 0.0))
            continue
        command = _command(bench, full=options.full, extra=extra)
        print(f"== {name}: {shlex.join(command[1:])}", flush=True)
        start = time.perf_counter()
        code = subprocess.run(command, cwd=ROOT, check=False).returncode
        results.append(
            (name, "ok" if code == 0 else f"FAILED (exit {code})", time.perf_counter() - start)
        )
    print("\nbenchmark     result                          seconds")
    for name, verdict, seconds in results:
        print(f"{name:13} {verdict:31} {seconds:7.1f}")
    return 1 if any(verdict.startswith("FAILED") for _, verdict, _ in results) else 0


if __name__ == "__main__":
    sys.exit(main())
