"""Every failure counted in label-qc: the trial list is synced/index.parquet's, and every listed
trial that is missing or unreadable is a failed trial with its reason (exit 1); hidden or
temporary folders are never trials; a repaired folder reruns to the undisturbed labels."""

from __future__ import annotations

import re
import shutil
import subprocess
import sys
from pathlib import Path

import pandas as pd
from typer.testing import CliRunner

from walkit_data.cli import app
from walkit_data.labelling.pipeline import label_qc

from .synced_factory import FactorySpec, build_synced_trial

SPECS = {
    "T01": FactorySpec(direction="right", speed_mps=0.7, seed=11),
    "T02": FactorySpec(direction="left", speed_mps=0.5, seed=12),
    "T03": FactorySpec(direction="right", speed_mps=1.0, seed=13),
    "T04": FactorySpec(direction="left", speed_mps=0.7, seed=14),
}
LABEL_FILES = ("labels.parquet", "transitions.parquet")


def _write_index(synced: Path, statuses: dict[str, tuple[str, str]]) -> None:
    """synced/index.parquet for subject S01: trial -> (status, reasons)."""
    rows = []
    for trial, (status, reasons) in statuses.items():
        spec = SPECS.get(trial, FactorySpec())
        rows.append(
            {
                "subject": "S01",
                "trial": trial,
                "circuit": f"{spec.direction}-wide",
                "direction": spec.direction,
                "speed_mps": spec.speed_mps,
                "status": status,
                "reasons": reasons,
            }
        )
    pd.DataFrame(rows).to_parquet(synced / "index.parquet", index=False)


def _synced(root: Path) -> Path:
    synced = root / "synced"
    for trial, spec in SPECS.items():
        build_synced_trial(synced, "S01", trial, spec)
    statuses = {trial: ("ok", "") for trial in SPECS}
    statuses["T05"] = ("failed", "walker.bag: truncated")
    statuses["T06"] = ("skipped", "no raw trial folder")
    _write_index(synced, statuses)
    return synced


def _label_qc(synced: Path, out: Path) -> tuple[int, list[str]]:
    result = CliRunner().invoke(
        app, ["label-qc", str(synced), "--out", str(out), "--no-thumbnails"], env={"COLUMNS": "300"}
    )
    # the progress bar's lines aside (label-qc has no option to hide it)
    return result.exit_code, [line for line in result.output.splitlines() if "━" not in line]


def test_every_listed_trial_missing_or_unreadable_fails_and_the_rest_is_labelled(tmp_path: Path):
    synced = _synced(tmp_path / "broken")
    trial = synced / "S01"
    # crash leftovers holding complete trials, and a stray folder: never trials
    shutil.copytree(trial / "T01", trial / ".T04.old")
    shutil.copytree(trial / "T01", trial / ".T02.x.tmp")
    shutil.copytree(trial / "T01", synced / ".S03")
    saved = {name: (trial / name).read_bytes() for name in ("T03/sync.json", "T04/xsens.parquet")}
    shutil.rmtree(trial / "T02")
    (trial / "T03/sync.json").unlink()
    (trial / "T04/xsens.parquet").unlink()  # sync.json says Xsens was synced

    out = tmp_path / "broken/reports"
    code, lines = _label_qc(synced, out)
    assert code == 1, "\n".join(lines)
    assert re.fullmatch(
        r"label-qc: 1 ok, 4 failed, 0 already done, 1 not synced, in [\d.]+ s: .*", lines[0]
    ), lines[0]
    failed = [line for line in lines if line.startswith("failed:")]
    assert failed == [
        f"failed: S01/T02: {trial / 'T02'}: trial folder missing (listed in index.parquet)",
        f"failed: S01/T03: {trial / 'T03/sync.json'}: missing",
        f"failed: S01/T04: {trial / 'T04/xsens.parquet'}: missing (run `walkit-data sync`)",
        "failed: S01/T05: sync failed: walker.bag: truncated",
    ]
    qc = pd.read_json(out / "qc.json", typ="series")
    assert sorted(f"{t['subject']}/{t['trial']}" for t in qc["trials"]) == [
        f"S01/T0{n}" for n in range(1, 6)
    ]
    assert all((trial / "T01" / name).is_file() for name in LABEL_FILES)
    assert (out / "trials/S01_T01.html").is_file() and (out / "trials/S01_T01.png").is_file()
    assert not (trial / "T04/labels.parquet").exists()  # no fallback labels in its place

    # Repaired, the rerun labels every trial as an undisturbed run does.
    build_synced_trial(synced, "S01", "T02", SPECS["T02"])
    for name, data in saved.items():
        (trial / name).write_bytes(data)
    _write_index(synced, {t: ("ok", "") for t in SPECS})  # T05 synced again, T06 dropped
    code, lines = _label_qc(synced, out)
    assert code == 0, lines
    assert lines[0].startswith("label-qc: 3 ok, 0 failed, 1 already done, 0 not synced"), lines
    clean = _synced(tmp_path / "clean")
    _write_index(clean, {t: ("ok", "") for t in SPECS})
    assert label_qc(clean, tmp_path / "clean/reports", show_progress=False).exit_code("fail") == 0
    for name in SPECS:
        for file in LABEL_FILES:
            assert (trial / name / file).read_bytes() == (clean / "S01" / name / file).read_bytes()


def test_a_corrupt_index_is_one_line_and_exit_1(tmp_path: Path):
    synced = _synced(tmp_path)
    (synced / "index.parquet").write_bytes(b"PAR1 not really")
    result = subprocess.run(
        [
            sys.executable,
            "-m",
            "walkit_data.cli",
            "label-qc",
            str(synced),
            "--out",
            str(tmp_path / "r"),
        ],
        capture_output=True,
        text=True,
        check=False,
    )
    assert result.returncode == 1
    lines = [line for line in result.stderr.splitlines() if line.strip()]
    assert len(lines) == 1, result.stderr
    assert lines[0].startswith(f"error: {synced / 'index.parquet'}: unreadable Parquet")
    assert not (tmp_path / "r").exists()


def test_without_an_index_only_s_t_folders_are_trials(tmp_path: Path):
    synced = tmp_path / "synced"
    build_synced_trial(synced, "S01", "T01", SPECS["T01"])
    for leftover in ("S01/.T04.old", "S01/.T02.x.tmp", "S01/T03-copy", "notes"):
        shutil.copytree(synced / "S01/T01", synced / leftover)
    summary = label_qc(synced, tmp_path / "reports", thumbnails=False, show_progress=False)
    assert summary.trials == 1 and summary.failed == 0
    assert [r["row"]["trial_id"] for r in summary.records] == ["S01/T01"]
