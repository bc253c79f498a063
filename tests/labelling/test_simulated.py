"""Against the simulator's truth: `simulate` + `sync` (small camera) then labelling and label-qc.

truth.json is read here only, to score: labelling never sees it.
"""

from __future__ import annotations

import json
import re
import shutil
from pathlib import Path

import numpy as np
import pandas as pd
import pytest

from walkit_data.acquisition.faults import FaultRates
from walkit_data.acquisition.simulate import SimulateOptions, simulate
from walkit_data.labelling import label_trial
from walkit_data.labelling.pipeline import QcSummary, label_qc
from walkit_data.sync import sync_acquisition

from .browser import console_errors, headless_chrome
from .truth_eval import Scores, read_truth, small_protocol

pytestmark = pytest.mark.slow

# Which QC check must flag each fault kind the simulator injects (truth.json "faults").
FAULT_CHECKS: dict[str, tuple[str, ...]] = {
    "dropped_frames": ("dropped_frames",),
    "duplicated_frames": ("duplicated_frames",),
    "stamp_jitter_burst": ("stamp_jitter",),
    "missing_stop_trigger": ("triggers",),
    "xsens_contact_dropout": ("xsens_dropouts",),
    "truncated_mvnx": ("truncated_inputs", "sync_failed"),
    "truncated_bag": ("truncated_inputs", "sync_failed"),
}
HEAVY_FAULTS = FaultRates(
    jitter_burst_probability=0.7,
    extra_dropout_probability=0.7,
    missing_stop_trigger_probability=0.5,
    truncated_bag_probability=0.25,
    truncated_mvnx_probability=0.4,
)


def _acquire(root: Path, *, faults: bool, seed: int, trials: int) -> tuple[Path, QcSummary]:
    protocol = small_protocol(root)
    options = SimulateOptions(faults=faults, fault_rates=HEAVY_FAULTS)
    simulate(
        root / "raw",
        subjects=1,
        seed=seed,
        jobs=2,
        protocol_path=protocol,
        options=options,
        trials=trials,
        show_progress=False,
    )
    sync_acquisition(root / "raw", root / "synced", jobs=2, show_progress=False)
    summary = label_qc(root / "synced", root / "reports", jobs=2, show_progress=False)
    return root, summary


@pytest.fixture(scope="module")
def clean(tmp_path_factory: pytest.TempPathFactory) -> tuple[Path, QcSummary]:
    return _acquire(tmp_path_factory.mktemp("clean"), faults=False, seed=21, trials=4)


@pytest.fixture(scope="module")
def faulty(tmp_path_factory: pytest.TempPathFactory) -> tuple[Path, QcSummary]:
    return _acquire(tmp_path_factory.mktemp("faulty"), faults=True, seed=22, trials=4)


def _scores(root: Path) -> Scores:
    scores = Scores()
    for trial_dir in sorted((root / "synced").glob("S*/T*")):
        if (trial_dir / "sync.json").is_file():
            truth = read_truth(root / "raw" / trial_dir.parent.name / trial_dir.name)
            scores.add(f"{trial_dir.parent.name}/{trial_dir.name}", truth, label_trial(trial_dir))
    return scores


def test_final_transitions_within_a_frame_and_better_than_joy_vel(
    clean: tuple[Path, QcSummary],
) -> None:
    scores = _scores(clean[0])
    print("\n" + scores.table())
    assert len(scores.errors_ms["final"]) == 16
    assert scores.within("final") >= 0.98
    # raw JOY and VEL labels are far off: the operator's delay and the reference's lead
    assert scores.within("joy") < 0.2 and scores.within("vel") < 0.2
    final = np.abs(np.array(scores.errors_ms["final"]))
    joy = np.abs(np.array(scores.errors_ms["joy"], dtype=float))
    assert np.nanmedian(final) < np.nanmedian(joy) / 5
    assert scores.pooled_events().f1 >= 0.98


def test_with_faults_labels_hold_and_events_f1(faulty: tuple[Path, QcSummary]) -> None:
    scores = _scores(faulty[0])
    print("\n" + scores.table())
    assert scores.errors_ms["final"], "no trial synced"
    assert scores.pooled_events().f1 >= 0.98
    # fallbacks may cost accuracy where contacts drop out, never order or plausibility
    assert scores.within("final", 100.0) >= 0.9


def test_every_injected_fault_is_a_finding_on_its_trial(faulty: tuple[Path, QcSummary]) -> None:
    root, _ = faulty
    qc = json.loads((root / "reports" / "qc.json").read_text())
    by_trial = {(t["subject"], t["trial"]): t for t in qc["trials"]}
    seen = 0
    for truth_path in sorted((root / "raw").glob("S*/T*/truth.json")):
        truth = json.loads(truth_path.read_text())
        key = (truth_path.parent.parent.name, truth_path.parent.name)
        assert key in by_trial, f"{key} missing from qc.json"
        flagged = {f["check"] for f in by_trial[key]["findings"] if f["verdict"] != "PASS"}
        for fault in truth["faults"]:
            # a trial sync could not read is one FAIL finding: nothing else can be measured
            checks = {*FAULT_CHECKS[fault["kind"]], "sync_failed"}
            assert flagged & checks, f"{key}: {fault['kind']} not flagged ({flagged})"
            seen += 1
        if truth.get("depth_corrupted") and "sync_failed" not in flagged:
            assert "depth_corruption" in flagged, f"{key}: sun-corrupted depth not flagged"
    assert seen >= 4


def test_depth_corruption_measured_on_sampled_frames(clean: tuple[Path, QcSummary]) -> None:
    root, _ = clean
    qc = json.loads((root / "reports" / "qc.json").read_text())
    for t in qc["trials"]:
        truth = read_truth(root / "raw" / t["subject"] / t["trial"])
        depth = next(f for f in t["findings"] if f["check"] == "depth_corruption")
        assert depth["measurements"]["from_sampled_frames"] is True
        assert (depth["verdict"] != "PASS") == bool(truth["depth_corrupted"]), depth


def test_simulated_report_loads_with_thumbnails(clean: tuple[Path, QcSummary]) -> None:
    root, summary = clean
    with headless_chrome() as driver:
        driver.get((root / "reports" / "index.html").resolve().as_uri())
        rows = driver.find_elements("css selector", "#trials tbody tr")
        assert len(rows) == summary.trials == 4
        assert console_errors(driver) == []
        driver.get((root / "reports" / "trials" / "S01_T01.html").resolve().as_uri())
        thumbs = driver.find_elements("css selector", ".thumbs img")
        assert len(thumbs) == 4
        assert all(
            driver.execute_script("return arguments[0].naturalWidth", t) == 48 for t in thumbs
        )
        assert console_errors(driver) == []


def test_an_undecodable_thumbnail_frame_fails_its_trial_naming_it(
    clean: tuple[Path, QcSummary], tmp_path: Path
) -> None:
    from dataset.frame_faults import corrupt_bag_frame  # tests/dataset, the bag fault helper

    root, _ = clean
    for name in ("raw", "synced"):
        shutil.copytree(root / name, tmp_path / name)
    record = json.loads((root / "reports/trials/S01_T01.json").read_text())["record"]
    caption = record["thumbnails"][1]["caption"]  # e.g. "turn start (frame 412, xsens)"
    index = int(re.search(r"frame (\d+)", caption).group(1))
    frames = pd.read_parquet(tmp_path / "synced/S01/T01/frames.parquet")
    ref = str(frames.loc[frames["frame_index"] == index, "rgb_ref"].iloc[0])
    bag = tmp_path / "raw/S01/T01/walker.bag"
    saved = bag.read_bytes()
    corrupt_bag_frame(bag.parent, ref)  # 16 bytes flipped in its JPEG

    summary = label_qc(tmp_path / "synced", tmp_path / "reports", jobs=2, show_progress=False)
    assert summary.exit_code("fail") == 1 and summary.failed == 1
    assert re.fullmatch(
        rf"S01/T01: .*walker\.bag: camera frame {index} cannot be decoded "
        rf"\(frame {re.escape(ref)}: cannot decode .*\)",
        summary.errors[0],
    ), summary.errors[0]
    assert summary.ok == 3  # the other trials are labelled

    bag.write_bytes(saved)
    again = label_qc(tmp_path / "synced", tmp_path / "reports", jobs=2, show_progress=False)
    assert again.failed == 0 and again.reused == 3
    for name in ("labels.parquet", "transitions.parquet"):
        assert (tmp_path / "synced/S01/T01" / name).read_bytes() == (
            root / "synced/S01/T01" / name
        ).read_bytes()
