"""`walkit-data sync` end to end on simulated acquisitions, measured against truth.json."""

from __future__ import annotations

import hashlib
import json
import os
import shutil
import signal
import subprocess
import sys
import time
from pathlib import Path

import numpy as np
import pandas as pd
import pytest

from shared_acquisition import Acquisition
from walkit_data import contracts
from walkit_data.acquisition.simulate import SimulateOptions, simulate
from walkit_data.sync import FrameReader, sync_acquisition

CLI = [sys.executable, "-m", "walkit_data.cli"]
CLOCK_LIMIT_MS = 2.0
# Without a trusted recDate anchor a 2-3 trial acquisition pools little motion evidence: the
# issue's every-trial bound. The 2 ms p95 over a whole acquisition is measured in bench/sync.py.
CLOCK_LIMIT_NO_ANCHOR_MS = 5.0


def _simulate(folder: Path, protocol: Path, *, seed: int, trials: int, **options: object) -> Path:
    """raw/ of one subject of `protocol` (tests/conftest.py's small_protocol), with options."""
    simulate(
        folder,
        subjects=1,
        seed=seed,
        trials=trials,
        protocol_path=protocol,
        options=SimulateOptions(**options),  # type: ignore[arg-type]
        show_progress=False,
    )
    return folder


@pytest.fixture(scope="module")
def raw(small_protocol: Path, tmp_path_factory: pytest.TempPathFactory) -> Path:
    return _simulate(
        tmp_path_factory.mktemp("plain") / "raw",
        small_protocol,
        seed=11,
        trials=2,
        mvn_clock="shared",
    )


@pytest.fixture(scope="module")
def raw_faults(small_protocol: Path, tmp_path_factory: pytest.TempPathFactory) -> Path:
    return _simulate(
        tmp_path_factory.mktemp("faults") / "raw",
        small_protocol,
        seed=12,
        trials=3,
        faults=True,
        mvn_clock="shared",
    )


def test_independent_mvn_clock_is_not_trusted_and_motion_fixes_the_start(
    small_protocol: Path, tmp_path: Path
) -> None:
    raw_dir = _simulate(tmp_path / "raw", small_protocol, seed=14, trials=3)  # MVN PC's own clock
    out = tmp_path / "synced"
    summary = sync_acquisition(raw_dir, out, show_progress=False)
    assert summary.ok == 3, [r.reasons for r in summary.results]
    for subject, trial in _ok_trials(out):
        truth, sync = _truth(raw_dir, subject, trial), _sync(out, subject, trial)
        assert "anchor" in " ".join(sync["warnings"]) or "anchor" in json.dumps(sync["evidence"])
        error_ms = abs(sync["xsens_start_ns"] - truth["xsens_start_ns"]) / 1e6
        assert error_ms <= CLOCK_LIMIT_NO_ANCHOR_MS, (subject, trial, error_ms)


def test_two_trials_do_not_trust_anchors_on_a_clock_60_ms_off(
    tiny_raw: Acquisition, tmp_path: Path
) -> None:
    # Seed 0's MVN PC clock falls ~60 ms after the walker's, within the plausible latencies: two
    # anchors passed the spread test and sync chose them, 58-60 ms wrong, with exit 0. The
    # shared tiny raw/ is that acquisition (seed 0, two trials, the MVN PC's own clock).
    raw_dir = tiny_raw.raw
    out = tmp_path / "synced"
    run = subprocess.run(
        [*CLI, "sync", str(raw_dir), "--out", str(out), "-q"], capture_output=True, text=True
    )
    assert run.returncode == 0, run.stdout + run.stderr
    trials = _ok_trials(out)
    assert len(trials) == 2
    for subject, trial in trials:
        truth, sync = _truth(raw_dir, subject, trial), _sync(out, subject, trial)
        error_ms = abs(sync["xsens_start_ns"] - truth["xsens_start_ns"]) / 1e6
        assert error_ms <= CLOCK_LIMIT_NO_ANCHOR_MS, (subject, trial, sync["method"], error_ms)
        assert sync["method"] != "recdate-anchor"
        assert sync["evidence"]["residuals_ms"]["anchor_minus_motion_based"] > 50.0
        warnings = " ".join(sync["warnings"])
        assert "recDate anchors not trusted: only 2 trials with an anchor" in warnings
        assert "assumed follow lag" in warnings


@pytest.fixture(scope="module")
def synced(raw: Path) -> Path:
    out = raw.parent / "synced"
    summary = sync_acquisition(raw, out, show_progress=False)
    assert summary.all_ok, [r.reasons for r in summary.results]
    return out


def _truth(raw: Path, subject: str, trial: str) -> dict:
    return json.loads((raw / subject / trial / contracts.TRUTH_FILE).read_text())


def _sync(out: Path, subject: str, trial: str) -> dict:
    return json.loads((out / subject / trial / contracts.SYNC_FILE).read_text())


def _ok_trials(out: Path) -> list[tuple[str, str]]:
    index = pd.read_parquet(out / contracts.INDEX_FILE)
    return [(r.subject, r.trial) for r in index.itertuples() if r.status == "ok"]


def _hashes(folder: Path) -> dict[str, str]:
    return {
        str(p.relative_to(folder)): hashlib.sha256(p.read_bytes()).hexdigest()
        for p in sorted(folder.rglob("*"))
        if p.is_file()
    }


def test_outputs_follow_the_contract(raw: Path, synced: Path) -> None:
    trials = _ok_trials(synced)
    assert len(trials) == 2
    index = pd.read_parquet(synced / contracts.INDEX_FILE)
    assert list(index.columns) == [
        "subject", "trial", "circuit", "direction", "speed_mps", "status", "reasons",
        "path", "source_subject", "source_trial", "source_path",
    ]  # fmt: skip
    assert (index["path"] == index["subject"] + "/" + index["trial"]).all()
    assert (index["source_path"] == index["path"]).all()  # bag layout, canonical names
    assert (index["status"] == "skipped").sum() == 2  # the schedule's trials not simulated
    subject, trial = trials[0]
    folder = synced / subject / trial
    frames = pd.read_parquet(folder / contracts.FRAMES_FILE)
    for column in contracts.FRAMES_COLUMNS:
        assert column in frames.columns
    assert frames["frame_index"].tolist() == list(range(len(frames)))
    assert frames["t_ns"].is_monotonic_increasing and frames["t_ns"].dtype == np.int64
    assert {str(frames[c].dtype) for c in contracts.CONTACT_COLUMNS} == {"int8"}
    assert frames["rgb_ref"].str.startswith("bag:walker.bag:").all()
    events = pd.read_parquet(folder / contracts.EVENTS_FILE)
    assert list(events.columns) == ["subject", "trial", *contracts.EVENTS_COLUMNS]
    assert set(events["subject"]) == {subject} and set(events["trial"]) == {trial}
    assert events["t_ns"].is_monotonic_increasing
    assert set(events["source"]) == {"joy", "vel", "trigger", "gait"}
    truth = _truth(raw, subject, trial)
    presses = events[events["source"] == "joy"]["t_ns"].to_numpy()
    assert len(presses) == len(truth["joy_presses"])
    xsens = pd.read_parquet(folder / contracts.XSENS_FILE)
    assert xsens["t_ns"].is_monotonic_increasing
    assert "Pelvis_velocity_x" in xsens.columns and "LeftFoot_orientation_q0" in xsens.columns
    # contacts on a frame = the Xsens sample at or just before the frame time
    t_x = xsens["t_ns"].to_numpy()
    for row in frames.iloc[:: max(1, len(frames) // 40)].itertuples():
        k = np.searchsorted(t_x, row.t_ns, side="right") - 1
        expected = xsens["lh"].iloc[k] if k >= 0 and row.t_ns < t_x[-1] + 16_666_667 else -1
        assert row.lh == expected
    sync = _sync(synced, subject, trial)
    for key in ("inputs", "xsens_start_ns", "xsens_clock_ppm", "method", "evidence", "camera"):
        assert key in sync
    assert (folder / sync["raw_trial"]).resolve() == (raw / subject / trial).resolve()


@pytest.mark.parametrize("fixture", ["raw", "raw_faults"])
def test_clock_and_camera_faults_against_truth(
    fixture: str, request: pytest.FixtureRequest, tmp_path: Path
) -> None:
    raw_dir: Path = request.getfixturevalue(fixture)
    out = tmp_path / "synced"
    summary = sync_acquisition(raw_dir, out, show_progress=False)
    errors = []
    for subject, trial in _ok_trials(out):
        truth, sync = _truth(raw_dir, subject, trial), _sync(out, subject, trial)
        errors.append(abs(sync["xsens_start_ns"] - truth["xsens_start_ns"]) / 1e6)
        detected = sum(d["missing"] for d in sync["camera"]["dropped_frames"])
        assert detected == len(truth["dropped_frames"]), (subject, trial)
        removed = sync["camera"]["duplicated_frames"]["exact_removed"]
        assert len(removed) == len(truth["duplicated_frames"]), (subject, trial)
    assert errors and max(errors) <= CLOCK_LIMIT_MS, errors
    for result in summary.results:
        if result.status == "failed":  # only an injected truncation may fail a trial
            assert "truncated" in " ".join(result.reasons)
    if fixture == "raw_faults":
        faults = [_truth(raw_dir, s, t)["dropped_frames"] for s, t in _ok_trials(out)]
        assert any(faults), "the faults acquisition should drop frames"


def test_rerun_is_skipped_and_a_killed_run_resumes_to_identical_outputs(
    raw: Path, synced: Path, tmp_path: Path
) -> None:
    before = {p: p.stat().st_mtime_ns for p in synced.rglob("*") if p.is_file()}
    summary = sync_acquisition(raw, synced, show_progress=False)
    assert {r.action for r in summary.results if r.status == "ok"} == {"up-to-date"}
    after = {p: p.stat().st_mtime_ns for p in synced.rglob("*") if p.is_file()}
    assert {p: m for p, m in after.items() if p.name != contracts.INDEX_FILE} == {
        p: m for p, m in before.items() if p.name != contracts.INDEX_FILE
    }
    out = synced.parent / "killed"  # beside synced/: the same relative raw_trial paths
    env = {**os.environ, "PYTHONUNBUFFERED": "1"}
    process = subprocess.Popen(
        # One worker, so the kill after T01 lands before the last trial ends (jobs default 2).
        [*CLI, "sync", str(raw), "--out", str(out), "-q", "-j", "1"], env=env,
        stdout=subprocess.DEVNULL, stderr=subprocess.DEVNULL,
    )  # fmt: skip
    first = out / ".cache" / "S01" / "T01" / "evidence.json"
    deadline = time.monotonic() + 120
    while not first.exists() and process.poll() is None and time.monotonic() < deadline:
        time.sleep(0.02)
    process.send_signal(signal.SIGKILL)
    process.wait()
    assert not (out / contracts.INDEX_FILE).exists(), "killed too late to test resuming"
    rerun = subprocess.run([*CLI, "sync", str(raw), "--out", str(out), "-q"], env=env)
    assert rerun.returncode == 0
    assert _hashes(out) == _hashes(synced)


def test_sync_never_imports_pandas(raw: Path, tmp_path: Path) -> None:
    # Importing pandas costs sync a fixed 0.3 s, more than a trial's MVNX (bench/sync.py).
    script = (
        "import sys; from pathlib import Path; from walkit_data.sync import sync_acquisition;"
        "s = sync_acquisition(Path(sys.argv[1]), Path(sys.argv[2]), show_progress=False);"
        "print(s.all_ok, 'pandas' in sys.modules)"
    )
    result = subprocess.run(
        [sys.executable, "-c", script, str(raw), str(tmp_path / "synced")],
        capture_output=True, text=True, check=True,
    )  # fmt: skip
    assert result.stdout.split() == ["True", "False"]


def test_a_broken_trial_fails_alone_with_its_reason(raw: Path, tmp_path: Path) -> None:
    broken = tmp_path / "raw"
    shutil.copytree(raw, broken)
    mvnx = broken / "S01" / "T02" / contracts.MVNX_FILE
    mvnx.write_text("<mvnx version='4'><this is not xml")
    out = tmp_path / "synced"
    result = subprocess.run(
        [*CLI, "sync", str(broken), "--out", str(out), "-q"], capture_output=True, text=True
    )
    assert result.returncode == 1
    assert "S01/T02" in result.stderr
    index = pd.read_parquet(out / contracts.INDEX_FILE).set_index("trial")
    assert index.loc["T02", "status"] == "failed"
    assert "xsens.mvnx" in index.loc["T02", "reasons"]
    assert index.loc["T01", "status"] == "ok"
    assert not (out / "S01" / "T02").exists()
    missing = subprocess.run([*CLI, "sync", str(tmp_path / "nope"), "--out", str(out)],
                             capture_output=True, text=True)  # fmt: skip
    assert missing.returncode == 2
    assert "walkit-data simulate --out raw/" in missing.stderr


def test_frame_reader_resolves_references_in_one_pass(raw: Path, synced: Path) -> None:
    folder = synced / "S01" / "T01"
    frames = pd.read_parquet(folder / contracts.FRAMES_FILE)
    rng = np.random.default_rng(0)
    rows = rng.choice(len(frames), 12, replace=False)
    refs = [*frames["rgb_ref"].iloc[rows], *frames["depth_ref"].iloc[rows]]
    rng.shuffle(refs)
    with FrameReader(folder) as reader:
        images = dict(reader.read(refs))
    assert set(images) == set(refs)
    rgb = images[frames["rgb_ref"].iloc[rows[0]]]
    depth = images[frames["depth_ref"].iloc[rows[0]]]
    assert rgb.dtype == np.uint8 and rgb.ndim == 3 and rgb.shape[2] == 3
    assert depth.dtype == np.uint16 and depth.shape == rgb.shape[:2]
    assert depth.max() > 255  # millimetres, not an 8-bit rendering


def test_ros2_mcap_acquisition(small_protocol: Path, tmp_path: Path) -> None:
    raw_dir = _simulate(
        tmp_path / "raw",
        small_protocol,
        seed=13,
        trials=1,
        format="mcap",
        rgb="raw",
        depth="16UC1",
        mvn_clock="shared",
    )
    out = tmp_path / "synced"
    summary = sync_acquisition(raw_dir, out, show_progress=False)
    assert summary.ok == 1, [r.reasons for r in summary.results]
    sync = _sync(out, "S01", "T01")
    truth = _truth(raw_dir, "S01", "T01")
    assert abs(sync["xsens_start_ns"] - truth["xsens_start_ns"]) / 1e6 <= CLOCK_LIMIT_MS
    assert sync["bag"]["format"] == "rosbag2"
    frames = pd.read_parquet(out / "S01" / "T01" / contracts.FRAMES_FILE)
    with FrameReader(out / "S01" / "T01") as reader:
        ((ref, image),) = list(reader.read([frames["rgb_ref"].iloc[5]]))
    assert image.shape[2] == 3 and ref.startswith("bag:walker:")


@pytest.mark.parametrize("as_zip", [False, True])
def test_walkit_folder_export_layout(tmp_path: Path, as_zip: bool) -> None:
    import export_factory

    raw_dir = tmp_path / "raw"
    raw_dir.mkdir()
    _, truths = export_factory.write_export(raw_dir, trials=("T01", "T02"), n_frames=30,
                                            as_zip=as_zip)  # fmt: skip
    out = tmp_path / "synced"
    summary = sync_acquisition(raw_dir, out, show_progress=False)
    assert summary.ok == 2, [r.reasons for r in summary.results]
    truth = truths["T02"]
    folder = out / "S01" / "T02"
    frames = pd.read_parquet(folder / contracts.FRAMES_FILE)
    assert frames["t_ns"].tolist() == truth.rgb_stamps_ns.tolist()
    assert frames["depth_ref"].notna().all()
    sync = _sync(out, "S01", "T02")
    assert sync["method"] == "trigger-only"  # no anchor on the walker clock, no odometry
    assert sync["xsens_start_ns"] == truth.start_ns
    picks = [3, 17]
    refs = [*frames["rgb_ref"].iloc[picks], *frames["depth_ref"].iloc[picks]]
    with FrameReader(folder) as reader:
        images = dict(reader.read(refs))
    np.testing.assert_array_equal(images[refs[1]], truth.rgb_frames[17])
    depth_file = frames["depth_ref"].iloc[3].removeprefix("png:")
    np.testing.assert_array_equal(
        images[refs[2]], truth.depth_frames[truth.depth_files.index(depth_file)]
    )
    rerun = sync_acquisition(raw_dir, out, show_progress=False)
    assert {r.action for r in rerun.results} == {"up-to-date"}
