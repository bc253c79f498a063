"""`simulate`: raw/ layout, independent readers on every written trial, faults, atomic resume."""

from __future__ import annotations

import csv
import itertools
import json
import os
import shutil
import signal
import subprocess
import sys
import time
import tomllib
from pathlib import Path

import numpy as np
import pytest
from lxml import etree
from mcap.reader import make_reader
from mcap_ros2.decoder import DecoderFactory
from rosbags.highlevel import AnyReader
from rosbags.typesys import Stores, get_typestore
from scenario_fixture import write_short_protocol

import mvnx
import walkit_data.acquisition.simulate as simulate_module
from walkit_data.acquisition.simulate import (
    SimulateOptions,
    options_hash,
    simulate,
    trial_is_complete,
    with_rates,
)
from walkit_data.contracts import DEFAULT_TOPICS, NS_PER_MS, NS_PER_S, Action
from walkit_data.protocols import load_protocol, read_schedule, schedule_for_subject

ROS1 = get_typestore(Stores.ROS1_NOETIC)


@pytest.fixture(scope="module")
def two_subjects(tmp_path_factory):  # type: ignore[no-untyped-def]
    """`simulate --subjects 2` with the full WALKit protocol, one complete trial per subject."""
    out = tmp_path_factory.mktemp("sim") / "raw"
    summary = simulate(out, subjects=2, seed=11, jobs=1, trials=1, show_progress=False)
    return out, summary


def _trial_dirs(out: Path) -> list[Path]:
    return sorted(p for p in out.glob("S*/T*") if p.is_dir())


def test_layout_of_raw(two_subjects) -> None:  # type: ignore[no-untyped-def]
    out, summary = two_subjects
    assert summary.ok and len(summary.written) == 2 and not summary.skipped
    acquisition = tomllib.loads((out / "acquisition.toml").read_text())
    assert acquisition["schema_version"] == 1 and acquisition["seed"] == 11
    assert acquisition["protocol"]["name"] == "walkit"
    assert acquisition["walker"]["wheel_separation_m"] == 0.54
    assert acquisition["camera"] == {
        "rate_hz": 30.0,
        "width": 160,
        "height": 160,
        "rgb_encoding": "jpeg",
        "depth_encoding": "compressedDepth",
    }
    assert set(acquisition["topics"]) == set(DEFAULT_TOPICS)
    assert acquisition["storage"]["format"] == "rosbag1"
    with (out / "subjects.csv").open() as handle:
        rows = list(csv.DictReader(handle))
    assert [r["subject"] for r in rows] == ["S01", "S02"]
    assert list(rows[0]) == ["subject", "gender", "age", "height_cm", "mass_kg"]
    assert [p.relative_to(out).as_posix() for p in _trial_dirs(out)] == ["S01/T01", "S02/T01"]
    assert not list(out.rglob(".*.tmp"))


def test_schedules_hold_all_24_trials_in_a_seeded_order(two_subjects) -> None:  # type: ignore[no-untyped-def]
    out, _ = two_subjects
    protocol = load_protocol()
    orders = []
    for number in (1, 2):
        schedule = read_schedule(out / f"S0{number}" / "schedule.csv")
        assert len(schedule) == 24
        combos = {(s.circuit, s.speed_mps, s.repetition) for s in schedule}
        assert len(combos) == 24  # 4 circuits x 3 speeds x 2 repetitions, each once
        assert schedule == schedule_for_subject(protocol, number, 11)  # same seed, same order
        orders.append([(s.circuit, s.speed_mps, s.repetition) for s in schedule])
    assert orders[0] != orders[1]  # a different order per subject
    # A full `simulate --subjects 2` makes one job per schedule row: 48 trials.
    assert sum(len(read_schedule(p)) for p in out.glob("S*/schedule.csv")) == 48


def test_every_trial_reads_with_the_independent_readers(two_subjects) -> None:  # type: ignore[no-untyped-def]
    out, _ = two_subjects
    for trial in _trial_dirs(out):
        truth = json.loads((trial / "truth.json").read_text())
        spec = truth["schedule"]
        with AnyReader([trial / "walker.bag"], default_typestore=ROS1) as reader:
            topics = {c.topic for c in reader.connections}
            assert topics == set(SimulateOptions().bag_options().topics().values())
            stamps = []
            cmd: list[tuple[int, float, float]] = []
            wheels: list[tuple[int, float, float]] = []
            for connection, timestamp, raw in reader.messages():
                message = reader.deserialize(raw, connection.msgtype)
                if connection.topic == DEFAULT_TOPICS["rgb"]:
                    stamps.append(
                        message.header.stamp.sec * NS_PER_S + message.header.stamp.nanosec
                    )
                elif connection.topic == DEFAULT_TOPICS["cmd_vel"]:
                    cmd.append((timestamp, message.linear.x, message.angular.z))
                elif connection.topic == DEFAULT_TOPICS["wheel_cmd"]:
                    wheels.append((timestamp, float(message.data[0]), float(message.data[1])))
        period = np.diff(np.sort(stamps))
        assert abs(np.median(period) - NS_PER_S / 30) < 0.5 * NS_PER_MS
        assert len(stamps) == truth["camera"]["frames_written"]
        # eq. 3.1 in the bag, and |v/w| = R in every turn sample
        v = np.array([c[1] for c in cmd])
        w = np.array([c[2] for c in cmd])
        assert [c[0] for c in cmd] == [x[0] for x in wheels]
        assert np.max(np.abs(np.array([x[1] for x in wheels]) - (v - 0.27 * w))) < 1e-9
        assert np.max(np.abs(np.array([x[2] for x in wheels]) - (v + 0.27 * w))) < 1e-9
        turning = np.abs(w) > 1e-9
        assert np.max(np.abs(v[turning] / np.abs(w[turning]) - spec["radius_m"])) < 1e-9
        assert np.all(np.sign(w[turning]) == (-1 if spec["direction"] == "right" else 1))
        # the Xsens export with the PyPI parser
        parsed = mvnx.MVNX(str(trial / "xsens.mvnx"))
        assert parsed.frameRate == "60"
        assert parsed.footContacts.shape == (truth["xsens"]["frames"], 4)
        # truth.json: the true intervals, in order and contiguous
        turn = Action.TR if spec["direction"] == "right" else Action.TL
        intervals = truth["intervals"]
        assert [i["label"] for i in intervals] == [0, 1, int(turn), 1, 0]
        assert all(a["end_ns"] == b["start_ns"] for a, b in itertools.pairwise(intervals))
        assert truth["schema_version"] == 1 and truth["dropped_frames"] == []
        assert {"xsens_start_ns", "xsens_clock_ppm", "gait_events", "faults"} <= set(truth)


def test_rerun_skips_complete_trials(two_subjects) -> None:  # type: ignore[no-untyped-def]
    out, _ = two_subjects
    before = {p: p.stat().st_mtime_ns for p in out.glob("S*/T*/*")}
    summary = simulate(out, subjects=2, seed=11, jobs=1, trials=1, show_progress=False)
    assert len(summary.skipped) == 2 and not summary.written
    assert {p: p.stat().st_mtime_ns for p in out.glob("S*/T*/*")} == before


def test_a_trial_cut_after_the_run_is_not_complete(two_subjects, tmp_path: Path) -> None:  # type: ignore[no-untyped-def]
    out, _ = two_subjects
    copy = tmp_path / "T01"
    shutil.copytree(out / "S01" / "T01", copy)
    expected = json.loads((copy / "truth.json").read_text())["options_hash"]
    assert trial_is_complete(copy, expected, SimulateOptions())
    with (copy / "walker.bag").open("r+b") as handle:
        handle.truncate(1000)
    assert not trial_is_complete(copy, expected, SimulateOptions())


def test_faults_are_injected_and_recorded(tmp_path: Path) -> None:
    options = with_rates(
        SimulateOptions(format="mcap", faults=True),
        jitter_burst_probability=1.0,
        extra_dropout_probability=1.0,
        missing_stop_trigger_probability=1.0,
        truncated_bag_probability=0.0,
        truncated_mvnx_probability=1.0,
    )
    out = tmp_path / "raw"
    protocol = write_short_protocol(tmp_path)
    summary = simulate(
        out, subjects=1, seed=3, protocol_path=protocol, options=options, trials=1,
        show_progress=False,
    )  # fmt: skip
    assert summary.ok, summary.failed
    trial = out / "S01" / "T01"
    truth = json.loads((trial / "truth.json").read_text())
    kinds = {fault["kind"] for fault in truth["faults"]}
    assert {
        "dropped_frames",
        "duplicated_frames",
        "stamp_jitter_burst",
        "missing_stop_trigger",
        "xsens_contact_dropout",
        "truncated_mvnx",
    } <= kinds
    dropped = truth["dropped_frames"]
    assert len(dropped) >= 1 and len(dropped) == pytest.approx(
        0.005 * truth["camera"]["frames_nominal"], abs=1.5
    )
    with pytest.raises(etree.XMLSyntaxError):
        etree.parse(str(trial / "xsens.mvnx"))
    counts: dict[str, int] = {}
    triggers = []
    with next((trial / "walker").glob("*.mcap")).open("rb") as handle:
        reader = make_reader(handle, decoder_factories=[DecoderFactory()])
        for _, channel, _, decoded in reader.iter_decoded_messages():
            counts[channel.topic] = counts.get(channel.topic, 0) + 1
            if channel.topic == DEFAULT_TOPICS["trigger"]:
                triggers.append(decoded.frame_id)
    assert triggers == ["start"]  # the stop edge is missing
    assert counts[DEFAULT_TOPICS["rgb"]] == truth["camera"]["frames_written"]
    assert truth["camera"]["frames_written"] == (
        truth["camera"]["frames_nominal"] - len(dropped) + len(truth["duplicated_frames"])
    )


def test_a_failing_trial_costs_only_itself_and_a_full_disk_stops_the_run(
    tmp_path: Path, monkeypatch
) -> None:  # type: ignore[no-untyped-def]
    from walkit_data.errors import StorageError

    real = simulate_module.write_mvnx
    error: list[Exception] = []

    def failing(path, scenario, recording, **kwargs):  # type: ignore[no-untyped-def]
        if scenario.spec.trial == "T01":
            path.write_text("<mvnx")  # half-written, then it breaks
            raise error[0]
        return real(path, scenario, recording, **kwargs)

    monkeypatch.setattr(simulate_module, "write_mvnx", failing)
    out = tmp_path / "raw"
    protocol = write_short_protocol(tmp_path)
    error.append(OSError(5, "Input/output error"))  # EIO: this trial's, not the disk's refusal
    summary = simulate(
        out, subjects=1, seed=1, protocol_path=protocol, trials=2, show_progress=False
    )
    assert [label for label, _ in summary.failed] == ["S01/T01"]
    assert [result.label for result in summary.written] == ["S01/T02"]
    reason = summary.failed[0][1]
    assert "S01/T01" in reason and "Input/output error" in reason and "\n" not in reason
    # no partial trial folder, no temporary leftovers
    assert sorted(p.name for p in (out / "S01").iterdir()) == ["T02", "schedule.csv"]
    # a full disk is no trial's failure: every later trial would meet it, so the run stops
    shutil.rmtree(out)
    error[0] = OSError(28, "No space left on device")
    with pytest.raises(StorageError, match=r"^no space left on .*/raw/S01/T01: .* free$"):
        simulate(out, subjects=1, seed=1, protocol_path=protocol, trials=2, show_progress=False)
    assert sorted(p.name for p in (out / "S01").iterdir()) == ["schedule.csv"]


def test_killed_run_leaves_no_partial_trial_and_resumes(tmp_path: Path) -> None:
    out = tmp_path / "raw"
    protocol = write_short_protocol(tmp_path)
    # One worker: T02 starts only after T01 is complete (with two, both run at once).
    args = ["--subjects", "1", "--trials", "2", "--seed", "2", "--jobs", "1", "--out", str(out)]
    command = [
        sys.executable,
        "-m",
        "walkit_data.cli",
        "simulate",
        *args,
        "--protocol",
        str(protocol),
    ]
    process = subprocess.Popen(command, stdout=subprocess.DEVNULL, stderr=subprocess.DEVNULL)
    try:
        deadline = time.monotonic() + 120
        while not (out / "S01" / "T01" / "truth.json").exists():
            assert process.poll() is None and time.monotonic() < deadline
            time.sleep(0.02)
    finally:
        os.kill(process.pid, signal.SIGKILL)
        process.wait()
    folders = [p for p in (out / "S01").iterdir() if p.is_dir() and not p.name.startswith(".")]
    assert [p.name for p in folders] == ["T01"]  # killed while T02 was being written
    truth = json.loads((folders[0] / "truth.json").read_text())
    assert trial_is_complete(folders[0], truth["options_hash"], SimulateOptions())
    first = (out / "S01" / "T01" / "truth.json").stat().st_mtime_ns
    summary = simulate(
        out, subjects=1, seed=2, protocol_path=protocol, trials=2, show_progress=False
    )
    assert summary.ok and [r.label for r in summary.skipped] == ["S01/T01"]
    assert [r.label for r in summary.written] == ["S01/T02"]
    assert (out / "S01" / "T01" / "truth.json").stat().st_mtime_ns == first
    assert not list((out / "S01").glob(".*"))  # the killed run's temporary folder is gone
    # the same trial made with other options is not complete: a rerun would redo it
    assert not trial_is_complete(folders[0], truth["options_hash"], SimulateOptions(format="mcap"))
    # a later run with another seed and fewer trials names the older run's leftovers
    other = simulate(out, subjects=1, seed=3, protocol_path=protocol, trials=1, show_progress=False)
    assert other.stale == ["S01/T02"]


def test_cli_usage_errors_exit_2(tmp_path: Path, monkeypatch, capsys) -> None:  # type: ignore[no-untyped-def]
    from walkit_data.acquisition.simulate import SimulationError
    from walkit_data.cli import main

    argv = ["walkit-data", "simulate", "--subjects", "0", "--out", str(tmp_path / "raw")]
    monkeypatch.setattr(sys, "argv", argv)
    with pytest.raises(SystemExit) as exit_info:
        main()
    assert exit_info.value.code == 2  # a usage error, in click's words
    err = capsys.readouterr().err
    assert "Traceback" not in err
    assert "Invalid value for '--subjects'" in err and "greater than or equal to 1" in err
    assert not (tmp_path / "raw").exists()
    with pytest.raises(SimulationError, match="--subjects must be positive, got 0"):
        simulate(tmp_path / "raw", subjects=0, show_progress=False)  # the API checks too


def test_options_hash_depends_on_what_makes_the_trial(tmp_path: Path) -> None:
    from walkit_data.acquisition.gait import draw_subjects
    from walkit_data.acquisition.scenario_builder import draw_setup
    from walkit_data.acquisition.simulate import TrialJob

    protocol = load_protocol()
    spec = schedule_for_subject(protocol, 1, 0)[0]
    job = TrialJob(
        out=tmp_path, protocol=protocol, subject=draw_subjects(1, 0)[0], subject_number=1,
        spec=spec, position=0, setup=draw_setup(0), seed=0, options=SimulateOptions(),
    )  # fmt: skip
    same = TrialJob(**{**job.__dict__})
    assert options_hash(job) == options_hash(same)
    for change in (
        {"seed": 1},
        {"options": SimulateOptions(rgb="rgb8")},
        {"options": SimulateOptions(faults=True)},
        {"position": 1},
    ):
        assert options_hash(TrialJob(**{**job.__dict__, **change})) != options_hash(job)


def test_trial_camera_rebuilds_the_recorded_frames(two_subjects) -> None:  # type: ignore[no-untyped-def]
    import cv2

    from walkit_data.acquisition.gait import draw_subjects
    from walkit_data.acquisition.scenario_builder import draw_setup
    from walkit_data.acquisition.simulate import TrialJob, trial_camera

    out, _ = two_subjects
    protocol = load_protocol()
    spec = read_schedule(out / "S02" / "schedule.csv")[0]
    job = TrialJob(
        out=out, protocol=protocol, subject=draw_subjects(2, 11)[1], subject_number=2,
        spec=spec, position=0, setup=draw_setup(11), seed=11, options=SimulateOptions(),
    )  # fmt: skip
    truth = json.loads((job.folder / "truth.json").read_text())
    _, camera = trial_camera(job)
    depth_topic = SimulateOptions().bag_options().topics()["depth"]
    with AnyReader([job.folder / "walker.bag"], default_typestore=ROS1) as reader:
        connections = [c for c in reader.connections if c.topic == depth_topic]
        for number, (connection, _, raw) in enumerate(reader.messages(connections=connections)):
            if number == 200:
                message = reader.deserialize(raw, connection.msgtype)
                break
    stamp = message.header.stamp.sec * NS_PER_S + message.header.stamp.nanosec
    camera_truth = truth["camera"]
    index = round((stamp - camera_truth["first_capture_ns"]) / camera_truth["period_ns"])
    capture = camera_truth["capture_ns"][index]
    assert abs(capture - stamp) < 10 * NS_PER_MS
    recorded = cv2.imdecode(np.frombuffer(bytes(message.data)[12:], np.uint8), -1)
    assert np.array_equal(recorded, camera.render(capture).depth)
