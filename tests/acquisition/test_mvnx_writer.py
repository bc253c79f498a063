"""The MVNX v4 writer, checked with the independent PyPI `mvnx` parser and lxml."""

from __future__ import annotations

from pathlib import Path

import numpy as np
import pytest
from lxml import etree
from scenario_fixture import synthetic_scenario

import mvnx
from walkit_data.acquisition.mvnx import (
    frame_times,
    jitter_transitions,
    plan_recording,
    write_mvnx,
)
from walkit_data.contracts import MVNX_CONTACT_NAMES, NS_PER_S

NS = "{http://www.xsens.com/mvn/mvnx}"


@pytest.fixture(scope="module")
def written(tmp_path_factory):  # type: ignore[no-untyped-def]
    scenario = synthetic_scenario()
    recording = plan_recording(
        scenario,
        np.random.default_rng(3),
        rate_hz=60.0,
        end_ns=scenario.trigger_stop_ns,
        dropout_probability=0.0,
    )
    path = tmp_path_factory.mktemp("mvnx") / "xsens.mvnx"
    info = write_mvnx(path, scenario, recording, label="S01-T01", chunk_frames=100)
    return scenario, recording, path, info


def test_independent_parser_reads_it(written) -> None:  # type: ignore[no-untyped-def]
    _scenario, recording, path, info = written
    parsed = mvnx.MVNX(str(path))
    assert parsed.frameRate == "60"
    assert parsed.configuration == "FullBody"
    assert parsed.version == "2021.0.1"
    assert parsed.footContacts.shape == (recording.n_frames, 4)
    assert parsed.orientation.shape == (recording.n_frames, 23 * 4)
    for channel in ("position", "velocity", "acceleration", "angularVelocity"):
        assert getattr(parsed, channel).shape == (recording.n_frames, 23 * 3)
    assert parsed.angularAcceleration.shape == (recording.n_frames, 23 * 3)
    assert len(parsed.segments) == 23 and parsed.segments["1"] == "Pelvis"
    assert len(parsed.sensors) == 17 and len(parsed.joints) == 22
    assert [int(i) for i in parsed.parse_index()] == list(range(recording.n_frames))
    assert np.array_equal(parsed.footContacts.astype(np.int8), recording.contacts)
    assert info.bytes_written == path.stat().st_size


def test_layout_is_the_mvn_one(written) -> None:  # type: ignore[no-untyped-def]
    _, recording, path, _ = written
    root = etree.parse(str(path)).getroot()
    assert root.tag == f"{NS}mvnx" and root.get("version") == "4"
    assert [child.tag for child in root] == [
        f"{NS}{name}" for name in ("mvn", "comment", "subject", "securityCode")
    ]
    subject = root.find(f"{NS}subject")
    assert subject is not None
    assert [child.tag for child in subject] == [
        f"{NS}{name}"
        for name in (
            "comment",
            "segments",
            "sensors",
            "joints",
            "ergonomicJointAngles",
            "footContactDefinition",
            "frames",
        )
    ]
    contacts = subject.find(f"{NS}footContactDefinition")
    assert contacts is not None
    assert [(c.get("label"), c.get("index")) for c in contacts] == [
        (name, str(i)) for i, name in enumerate(MVNX_CONTACT_NAMES)
    ]
    frames = subject.find(f"{NS}frames")
    assert frames is not None
    assert (frames.get("segmentCount"), frames.get("sensorCount"), frames.get("jointCount")) == (
        "23",
        "17",
        "22",
    )
    kinds = [frame.get("type") for frame in frames]
    assert kinds[:3] == ["identity", "tpose", "tpose-isb"]
    assert set(kinds[3:]) == {"normal"} and len(kinds) == 3 + recording.n_frames
    assert all(frame.get("index") == "" for frame in list(frames)[:3])
    channels = [child.tag.removeprefix(NS) for child in frames[3]]
    assert channels == [
        "orientation",
        "position",
        "velocity",
        "acceleration",
        "angularVelocity",
        "angularAcceleration",
        "footContacts",
    ]
    rec_ms = int(subject.get("recDateMSecsSinceEpoch"))
    assert rec_ms == recording.start_ns // 1_000_000
    normal = list(frames)[3:]
    times = np.array([int(f.get("time")) for f in normal])
    assert np.array_equal(np.array([int(f.get("ms")) for f in normal]), rec_ms + times)
    assert np.all(np.abs(times - np.arange(len(normal)) * 1000 / 60) < 1.0)


def test_frames_run_on_the_suits_drifting_clock() -> None:
    start = 1_700_000_000 * NS_PER_S
    times = frame_times(start, 50.0, 60.0, start + 20 * NS_PER_S)
    period = NS_PER_S / (60.0 * (1 + 50e-6))
    assert times[0] == start
    assert abs((times[-1] - start) / (len(times) - 1) - period) < 1.0
    assert len(times) == int(20 * NS_PER_S // period) + 1


def test_positions_follow_the_scenario(written) -> None:  # type: ignore[no-untyped-def]
    scenario, recording, path, _ = written
    position = mvnx.MVNX(str(path)).position.reshape(-1, 23, 3)
    t = recording.frame_times_ns.astype(np.float64)
    source = scenario.t_ns.astype(np.float64)
    origin = scenario.pelvis_xyz[0, :2]
    for axis in (0, 1):
        truth = np.interp(t, source, scenario.pelvis_xyz[:, axis]) - origin[axis]
        assert np.max(np.abs(position[:, 0, axis] - truth)) < 1e-4
    left_foot = np.interp(t, source, scenario.left_foot[:, 0]) - origin[0]
    assert np.max(np.abs(position[:, 21, 0] - left_foot)) < 1e-4  # LeftFoot is segment 22


def test_contacts_change_within_one_sample_of_the_true_events(written) -> None:  # type: ignore[no-untyped-def]
    scenario, recording, _, _ = written
    period_ns = NS_PER_S / 60.0
    heel_strikes = [e.t_ns for e in scenario.gait_events if e.foot == "L" and e.event == "HS"]
    onsets = recording.frame_times_ns[np.flatnonzero(np.diff(recording.contacts[:, 0]) == 1) + 1]
    assert len(onsets) == len(heel_strikes) > 0
    errors = np.abs(onsets - np.array(heel_strikes))
    # one sample of detection jitter plus less than one sample of frame quantisation
    assert np.all(errors < 2 * period_ns)


def test_jitter_moves_each_change_by_at_most_one_sample() -> None:
    rng = np.random.default_rng(0)
    states = np.zeros(400, dtype=bool)
    for start in range(10, 390, 23):
        states[start : start + 11] = True
    moved = jitter_transitions(states, rng)
    before = np.flatnonzero(np.diff(states.astype(int)))
    after = np.flatnonzero(np.diff(moved.astype(int)))
    assert len(before) == len(after)
    assert np.max(np.abs(before - after)) == 1  # some moved, none by more than one sample


def test_dropouts_are_runs_of_zeros_recorded_for_truth() -> None:
    scenario = synthetic_scenario()
    recording = plan_recording(
        scenario,
        np.random.default_rng(11),
        rate_hz=60.0,
        end_ns=scenario.trigger_stop_ns,
        dropout_probability=1.0,
        extra_dropouts=1,
    )
    assert [d.source for d in recording.dropouts] == ["default", "faults"]
    for dropout in recording.dropouts:
        length = dropout.last_frame - dropout.first_frame + 1
        assert 30 <= length <= 180  # 0.5-3 s at 60 Hz
        assert not recording.contacts[dropout.first_frame : dropout.last_frame + 1].any()
        crosses = any(
            dropout.start_ns <= i.start_ns <= dropout.end_ns for i in scenario.intervals[1:]
        )
        assert dropout.across_transition == crosses


def test_truncation_cuts_inside_a_frame(tmp_path: Path) -> None:
    scenario = synthetic_scenario()
    recording = plan_recording(
        scenario, np.random.default_rng(1), rate_hz=60.0, end_ns=scenario.end_ns
    )
    path = tmp_path / "xsens.mvnx"
    info = write_mvnx(path, scenario, recording, label="S01-T01", truncate_fraction=0.7)
    assert info.truncated_in_frame == round(0.7 * recording.n_frames)
    assert path.stat().st_size == info.truncated_at_byte
    text = path.read_text(encoding="utf-8")
    assert not text.rstrip().endswith("</mvnx>")
    assert text.count('type="normal"') == info.truncated_in_frame + 1
    with pytest.raises(etree.XMLSyntaxError):
        etree.parse(str(path))


def test_one_trial_in_ten_has_a_contact_dropout_by_default() -> None:
    scenario = synthetic_scenario()
    draws = 300
    with_dropout = sum(
        bool(
            plan_recording(
                scenario, np.random.default_rng(seed), rate_hz=60.0, end_ns=scenario.end_ns
            ).dropouts
        )
        for seed in range(draws)
    )
    expected = 0.1 * draws
    assert abs(with_dropout - expected) < 4 * np.sqrt(draws * 0.1 * 0.9)  # binomial, 4 sd
