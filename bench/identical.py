"""Every stage's output, file by file: the check that a refactor or a speed-up changed no byte.

`snapshot` runs the stages (simulate, sync, label-qc, build-balanced, export mcap / lerobot /
elan) on three acquisitions, the demo's (4 subjects of the demo protocol), the default (healthy
adults) and the faults one (recording faults injected), and writes the sha256 of every file they
made to a manifest. `compare` says which files differ, appeared or went missing between two
manifests (exit 1 when any did).

The stages run with relative paths and, after each stage, every file gets one fixed modification
time (the input stamps record both; an ELAN file's date and absolute video URL are left out of its
digest), so two runs of the same code give the same bytes. `snapshot
--twice` runs everything twice and lists under "volatile" any file that still differs (left out
of comparisons, and a finding in itself).

Run, before and after a change:
    .venv/bin/python bench/identical.py snapshot --out /tmp/before.json
    (change the code)
    .venv/bin/python bench/identical.py snapshot --out /tmp/after.json
    .venv/bin/python bench/identical.py compare /tmp/before.json /tmp/after.json
"""

from __future__ import annotations

import argparse
import hashlib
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
LOG = "stages.log"
FIXED_TIME_NS = 1_767_225_600 * 10**9  # 2026-01-01 00:00 UTC
# An ELAN file records when it was written and its video's absolute URL (ELAN wants one): both
# left out of its digest.
_ELAN_VOLATILE = re.compile(rb'( DATE=| MEDIA_URL=)"[^"]*"')
DEMO_PROTOCOL = "demo"

# name: (simulate options, build options)
ACQUISITIONS: dict[str, tuple[list[str], list[str]]] = {
    "demo": (
        ["--subjects", "4", "--protocol", DEMO_PROTOCOL],
        ["--test-subjects", "4", "--val-subjects", "3"],
    ),
    "default": (
        ["--subjects", "2", "--trials", "4"],
        ["--test-subjects", "2", "--val-subjects", "1"],
    ),
    "faults": (
        ["--subjects", "2", "--trials", "4", "--faults", "--seed", "5"],
        ["--test-subjects", "2", "--val-subjects", "1"],
    ),
}


def _protocol_path(name: str) -> str:
    from walkit_data.protocols import shipped_protocol_path

    return str(shipped_protocol_path(name))


def _run(args: list[str], root: Path) -> int:
    # Relative paths from the acquisition's folder: outputs that record their inputs' paths are
    # then the same wherever the snapshot runs.
    with (root / LOG).open("a") as out:
        out.write(f"$ {' '.join(args)}\n")
        out.flush()
        return subprocess.run(
            [*CLI, *args], stdout=out, stderr=subprocess.STDOUT, check=False, cwd=root
        ).returncode


def _fix_times(folder: Path) -> None:
    """Every file's modification time set to one instant: the stages' input stamps record them,
    and a fresh simulation would otherwise make every stamp, and what digests it, differ."""
    for path in folder.rglob("*"):
        os.utime(path, ns=(FIXED_TIME_NS, FIXED_TIME_NS))


def run_stages(work: Path, name: str, jobs: int) -> dict[str, int]:
    """Every stage on one acquisition under work/name; each stage's exit code."""
    simulate_options, build_options = ACQUISITIONS[name]
    simulate_options = [
        _protocol_path(option) if option == DEMO_PROTOCOL else option for option in simulate_options
    ]
    root = work / name
    root.mkdir(parents=True, exist_ok=True)
    jobs_option = ["--jobs", str(jobs), "--quiet"]
    stages = {
        "simulate": ["simulate", "--out", "raw", *simulate_options, *jobs_option],
        "sync": ["sync", "raw", "--out", "synced", *jobs_option],
        "label-qc": ["label-qc", "synced", "--out", "reports", *jobs_option],
        "build-balanced": [
            "build-balanced", "synced", "--out", "dataset", *build_options, *jobs_option
        ],
        "export mcap": ["export", "mcap", "synced", "--out", "mcap", "--reports", "reports"],
        "export lerobot": ["export", "lerobot", "synced", "--out", "lerobot", *build_options],
        "export elan": ["export", "elan", "synced", "--out", "elan"],
    }  # fmt: skip
    codes = {}
    for stage, args in stages.items():
        codes[stage] = _run(args, root)
        _fix_times(root)  # what the next stage stamps as its inputs
    return codes


def digests(root: Path) -> dict[str, str]:
    """sha256 of every file under root, by path relative to root (the stage logs left out)."""
    found: dict[str, str] = {}
    for path in sorted(root.rglob("*")):
        if path.is_file() and path.name != LOG:
            content = path.read_bytes()
            if path.suffix == ".eaf":
                content = _ELAN_VOLATILE.sub(rb"\1", content)
            found[path.relative_to(root).as_posix()] = hashlib.sha256(content).hexdigest()
    return found


def snapshot(out: Path, *, work: Path | None, jobs: int, twice: bool) -> int:
    started = time.perf_counter()
    runs: list[dict[str, str]] = []
    codes: dict[str, dict[str, int]] = {}
    for round_ in range(2 if twice else 1):
        folder = (work or Path(tempfile.mkdtemp(prefix="walkit-identical-"))) / f"run{round_}"
        if folder.exists():
            shutil.rmtree(folder)
        for name in ACQUISITIONS:
            codes[name] = run_stages(folder, name, jobs)
            print(f"run {round_}: {name}: {codes[name]}", flush=True)
        runs.append(digests(folder))
        if work is None:
            shutil.rmtree(folder.parent)
    files = runs[0]
    volatile = sorted(path for path in files if len(runs) > 1 and runs[1].get(path) != files[path])
    manifest = {
        "codes": codes,
        "files": {path: digest for path, digest in files.items() if path not in volatile},
        "volatile": volatile,
    }
    out.write_text(json.dumps(manifest, indent=1, sort_keys=True) + "\n")
    print(
        f"{len(manifest['files'])} files hashed, {len(volatile)} volatile, "
        f"{time.perf_counter() - started:.0f} s -> {out}"
    )
    return 0


def compare(before_path: Path, after_path: Path) -> int:
    before = json.loads(before_path.read_text())
    after = json.loads(after_path.read_text())
    skipped = set(before.get("volatile", [])) | set(after.get("volatile", []))
    old = {path: digest for path, digest in before["files"].items() if path not in skipped}
    new = {path: digest for path, digest in after["files"].items() if path not in skipped}
    changed = sorted(path for path in old.keys() & new.keys() if old[path] != new[path])
    missing = sorted(old.keys() - new.keys())
    added = sorted(new.keys() - old.keys())
    for title, paths in (("differ", changed), ("missing", missing), ("new", added)):
        for path in paths:
            print(f"{title}: {path}")
    if before.get("codes") != after.get("codes"):
        print(f"exit codes differ: {before.get('codes')} -> {after.get('codes')}")
    same = len(old.keys() & new.keys()) - len(changed)
    print(
        f"{same} files identical, {len(changed)} differ, {len(missing)} missing, "
        f"{len(added)} new ({len(skipped)} volatile files left out)"
    )
    return 1 if changed or missing or added or before.get("codes") != after.get("codes") else 0


def main() -> int:
    parser = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    commands = parser.add_subparsers(dest="command", required=True)
    snap = commands.add_parser("snapshot", help="run every stage and hash every file")
    snap.add_argument("--out", type=Path, required=True, help="manifest JSON to write")
    snap.add_argument("--work", type=Path, help="keep the outputs here (default: a temp folder)")
    snap.add_argument("--jobs", type=int, default=2)
    snap.add_argument("--twice", action="store_true", help="run twice; leave out what differs")
    cmp = commands.add_parser("compare", help="compare two manifests")
    cmp.add_argument("before", type=Path)
    cmp.add_argument("after", type=Path)
    args = parser.parse_args()
    if args.command == "snapshot":
        return snapshot(args.out, work=args.work, jobs=args.jobs, twice=args.twice)
    return compare(args.before, args.after)


if __name__ == "__main__":
    raise SystemExit(main())
