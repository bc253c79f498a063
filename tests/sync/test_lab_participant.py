"""Done-when of issue 13: a participant laid out as the lab's scripts read it syncs, labels and
builds with no renaming (`Participant_1.zip` holding `Participant_1/Trial_<n>/`, per-trial video
names, unpadded nsec, the MVN and "FC" workbooks, no MVNX), built from a simulated subject so
that what sync reads can be checked against what was recorded.
"""

from __future__ import annotations

import json
import shutil
import subprocess
import sys
import zipfile
from pathlib import Path

import export_factory as ef
import numpy as np
import pandas as pd
import pytest

from shared_acquisition import Acquisition
from walkit_data import contracts
from walkit_data.labelling import label_trial, read_synced_trial
from walkit_data.sync import sync_acquisition

CLI = [sys.executable, "-m", "walkit_data.cli"]
CLOCK_LIMIT_MS = 5.0  # trigger + motion, no recDate anchor in a workbook


@pytest.fixture(scope="module")
def sim(tiny_raw: Acquisition) -> Path:
    # The shared tiny raw/ (read-only): seed 0 is a right and a left turn, so that the balanced
    # set has every class.
    return tiny_raw.raw


@pytest.fixture(scope="module")
def lab(sim: Path, tmp_path_factory: pytest.TempPathFactory) -> tuple[Path, list[ef.LabTrial]]:
    raw = tmp_path_factory.mktemp("lab") / "raw"
    raw.mkdir()
    shutil.copy(sim / contracts.ACQUISITION_FILE, raw)
    _, trials = ef.write_lab_participant(sim, raw)
    return raw, trials


def _cli(*args: str | Path) -> subprocess.CompletedProcess[str]:
    return subprocess.run([*CLI, *map(str, args)], capture_output=True, text=True, check=False)


def test_the_lab_layout_is_what_the_lab_reads(lab: tuple[Path, list[ef.LabTrial]]) -> None:
    raw, _ = lab
    with zipfile.ZipFile(raw / "Participant_1.zip") as zf:
        names = zf.namelist()
    assert "Participant_1/Trial_1/gait_rgb_T1_P1.avi" in names
    assert "Participant_1/Trial_2/Xsens_Trial_2_FC.xlsx" in names
    assert not any(name.endswith(".mvnx") for name in names)
    depth = [n.rsplit("_", 1)[1] for n in names if n.endswith(".png")]
    assert any(len(nsec) < len("123456789.png") for nsec in depth)  # unpadded nsec


def test_lab_participant_syncs_labels_and_builds(
    lab: tuple[Path, list[ef.LabTrial]], sim: Path
) -> None:
    raw, trials = lab
    root = raw.parent
    synced, reports, dataset = root / "synced", root / "reports", root / "dataset"
    done = _cli("sync", raw, "--out", synced, "--quiet")
    assert done.returncode == 0, done.stderr
    assert "trial names: Participant_1/Trial_1 -> S01/T01, Participant_1/Trial_2 -> S01/T02" in (
        done.stderr.replace("\n", " ")
    )
    index = pd.read_parquet(synced / contracts.INDEX_FILE)
    columns = ["subject", "trial", "status", "source_subject", "source_trial"]
    assert index[columns].values.tolist() == [
        ["S01", "T01", "ok", "Participant_1", "Trial_1"],
        ["S01", "T02", "ok", "Participant_1", "Trial_2"],
    ]
    assert index["path"].tolist() == ["S01/T01", "S01/T02"]
    assert index["circuit"].notna().all()  # the schedule keyed Trial_<n> matched
    for trial in trials:
        folder = synced / "S01" / trial.sim_trial
        frames = pd.read_parquet(folder / contracts.FRAMES_FILE)
        assert frames["t_ns"].tolist() == trial.rgb_stamps_ns.tolist()
        assert frames["depth_ref"].notna().all() and frames["v_ref"].notna().any()
        xsens = pd.read_parquet(folder / contracts.XSENS_FILE)
        np.testing.assert_array_equal(
            xsens[list(contracts.CONTACT_COLUMNS)].to_numpy(), trial.workbooks["contacts"]
        )
        sync = json.loads((folder / contracts.SYNC_FILE).read_text())
        truth = json.loads((sim / "S01" / trial.sim_trial / "truth.json").read_text())
        assert abs(sync["xsens_start_ns"] - truth["xsens_start_ns"]) / 1e6 < CLOCK_LIMIT_MS
        assert sync["source"] == {"subject": "Participant_1", "trial": trial.source.split("/")[1]}
        assert sync["xsens"]["contacts"].endswith("_FC.xlsx")

    done = _cli("label-qc", synced, "--out", reports, "--jobs", "1", "--no-thumbnails")
    assert done.returncode == 0, done.stdout + done.stderr
    qc = json.loads((reports / "qc.json").read_text())
    assert {t["verdict"] for t in qc["trials"]} <= {"PASS", "WARN"}
    for trial in trials:
        assert (synced / "S01" / trial.sim_trial / contracts.LABELS_FILE).exists()

    done = _cli(
        "build-balanced",
        synced,
        "--out",
        dataset,
        "--jobs",
        "1",
        "--no-progress",
        "--test-subjects",
        "",
        "--val-subjects",
        "",
    )  # one participant: train only
    assert done.returncode == 0, done.stdout + done.stderr
    info = json.loads((dataset / "meta" / "info.json").read_text())
    assert info["splits"]["train"]["per_class"] == {"STOP": 1, "WALK": 1, "TR": 1, "TL": 1}


def test_euler_only_workbook_labels_by_the_flagged_fallback(sim: Path, tmp_path: Path) -> None:
    raw = tmp_path / "raw"
    raw.mkdir()
    shutil.copy(sim / contracts.ACQUISITION_FILE, raw)
    ef.write_lab_participant(
        sim, raw, participant=4, contacts="none", orientation="euler", as_zip=False,
        only=("T01",),
    )  # fmt: skip
    summary = sync_acquisition(raw, tmp_path / "synced", show_progress=False)
    assert summary.ok == 1, [r.reasons for r in summary.results]
    folder = tmp_path / "synced" / "S04" / "T01"
    sync = json.loads((folder / contracts.SYNC_FILE).read_text())
    assert sync["xsens"]["contacts"] is None
    assert any("no foot contacts" in warning for warning in sync["warnings"])
    labels = label_trial(folder)
    final = labels.transitions[labels.transitions["stream"] == "final"]
    assert len(final) == 4 and final["t_ns"].notna().all()
    assert all("contacts-unusable" in estimate.flags for estimate in labels.estimates)
    assert read_synced_trial(folder).xsens is not None
    # The turn comes from the pelvis heading the Euler angles give: not a contact rule.
    assert set(final["origin"]) <= {"kinematics", "fusion", "joy", "vel"}
    assert "kinematics" in set(final["origin"])


def test_bag_layout_with_the_labs_folder_names(sim: Path, tmp_path: Path) -> None:
    raw = tmp_path / "raw"
    trial = raw / "Participant_7" / "Trial_1"
    trial.mkdir(parents=True)
    for name in ("walker.bag", contracts.MVNX_FILE):
        (trial / name).symlink_to(sim / "S01" / "T01" / name)
    shutil.copy(sim / contracts.ACQUISITION_FILE, raw)
    shutil.copy(sim / "S01" / contracts.SCHEDULE_FILE, raw / "Participant_7")
    summary = sync_acquisition(raw, tmp_path / "synced", show_progress=False)
    index = pd.read_parquet(tmp_path / "synced" / contracts.INDEX_FILE).set_index("trial")
    assert index.loc["T01", ["subject", "status", "source_subject", "source_trial"]].tolist() == [
        "S07", "ok", "Participant_7", "Trial_1",
    ]  # fmt: skip
    assert index.loc["T01", "source_path"] == "Participant_7/Trial_1"
    # the schedule's T01 row is Trial_1's; its other rows were planned, not recorded
    schedule = pd.read_csv(sim / "S01" / contracts.SCHEDULE_FILE).set_index("trial")
    assert index.loc["T01", "circuit"] == schedule.loc["T01", "circuit"]
    assert set(index.loc[index.index != "T01", "status"]) == {"skipped"}
    assert summary.all_ok
    assert (tmp_path / "synced" / "S07" / "T01" / contracts.FRAMES_FILE).exists()
