"""read_mvnx against generated MVNX files of every real-world variant."""

from __future__ import annotations

import io
import zipfile
from pathlib import Path

import mvnx_factory as mf
import numpy as np
import pytest

from walkit_data.contracts import MVNX_CONTACT_NAMES
from walkit_data.sync.errors import (
    ContactsMissingError,
    MvnxError,
    MvnxTruncatedError,
    SyncError,
)
from walkit_data.sync.mvnx import SYNC_CHANNELS, SYNC_SEGMENTS, MvnxRecording, read_mvnx


def _write(tmp_path: Path, name: str = "x.mvnx", **kwargs: object) -> tuple[Path, mf.MvnxTruth]:
    path = tmp_path / name
    return path, mf.write_mvnx(path, mf.MvnxSpec(**kwargs))  # type: ignore[arg-type]


def _assert_matches(rec: MvnxRecording, truth: mf.MvnxTruth) -> None:
    np.testing.assert_array_equal(rec.index, truth.index)
    np.testing.assert_allclose(rec.time_s, truth.time_s, rtol=0, atol=1e-12)
    assert rec.segments == truth.segments
    assert rec.sensors == truth.sensors
    for name in rec.channels:
        np.testing.assert_array_equal(rec.raw_channel(name), truth.channels[name], err_msg=name)
    if truth.contacts is None or truth.spec.configuration == "UpperBody":
        assert rec.foot_contacts is None
    else:
        assert rec.foot_contacts is not None
        assert tuple(rec.foot_contacts.columns) == MVNX_CONTACT_NAMES
        assert all(str(t) == "bool" for t in rec.foot_contacts.dtypes)
        np.testing.assert_array_equal(rec.foot_contacts.to_numpy(), truth.contacts)


def test_full_body_v4_reads_every_channel_exactly(tmp_path: Path) -> None:
    path, truth = _write(tmp_path, n_frames=150)
    rec = read_mvnx(path)
    _assert_matches(rec, truth)
    assert rec.channels == mf.ALL_CHANNELS
    assert rec.version == "4"
    assert rec.configuration == "FullBody"
    assert rec.frame_rate == 60.0
    assert rec.calibration == ("identity", "tpose", "tpose-isb")
    assert rec.rec_date_ms == truth.spec.start_ms
    assert rec.ms is not None
    np.testing.assert_array_equal(rec.ms, truth.ms)
    assert rec.tc is not None and len(rec.tc) == len(rec)
    assert rec.warnings == ()
    assert not rec.truncated
    assert rec.segment_points["Pelvis"]["jPelvisEnd"] == (0.0, 0.1, 0.0)


def test_channel_shapes_follow_what_the_channel_is_per(tmp_path: Path) -> None:
    path, truth = _write(tmp_path, n_frames=40)
    rec = read_mvnx(path)
    assert rec.channel("position").shape == (40, 23, 3)
    assert rec.channel("orientation").shape == (40, 23, 4)
    assert rec.channel("sensorOrientation").shape == (40, 17, 4)
    assert rec.channel("jointAngle").shape == (40, 22, 3)
    assert rec.channel("centerOfMass").shape == (40, 3)
    pelvis = rec.segment_channel("Pelvis", "velocity")
    np.testing.assert_array_equal(pelvis, truth.channels["velocity"][:, 0:3])
    left_foot = mf.FULL_BODY_SEGMENTS.index("LeftFoot")
    np.testing.assert_array_equal(
        rec.segment_channel("LeftFoot", "orientation"),
        truth.channels["orientation"][:, 4 * left_foot : 4 * left_foot + 4],
    )
    with pytest.raises(MvnxError, match="no segment 'Tail'"):
        rec.segment_channel("Tail", "position")
    with pytest.raises(MvnxError, match="not a segment channel"):
        rec.segment_channel("Pelvis", "jointAngle")


@pytest.mark.parametrize("namespace", [True, False])
@pytest.mark.parametrize("crlf", [True, False])
def test_namespace_and_line_endings_do_not_matter(
    tmp_path: Path, namespace: bool, crlf: bool
) -> None:
    path, truth = _write(tmp_path, n_frames=30, namespace=namespace, crlf=crlf)
    assert (b"\r\n" in path.read_bytes()) == crlf
    rec = read_mvnx(path)
    _assert_matches(rec, truth)
    assert rec.channels == mf.ALL_CHANNELS


def test_mvnx3_has_no_contacts_and_pos_s_points(tmp_path: Path) -> None:
    path, truth = _write(tmp_path, version=3, n_frames=50)
    rec = read_mvnx(path)
    _assert_matches(rec, truth)
    assert rec.version == "3"
    assert "footContacts" not in rec.channels
    assert rec.foot_contacts is None
    assert rec.rec_date_ms is None  # v3 subjects have no recDateMSecsSinceEpoch
    assert rec.segment_points["LeftFoot"]["jLeftFootEnd"] == (0.0, 0.1, 0.0)
    with pytest.raises(ContactsMissingError, match="no footContacts channel") as info:
        read_mvnx(path, contacts_required=True)
    assert str(path) in str(info.value)
    assert isinstance(info.value, SyncError)


@pytest.mark.parametrize("calibration_index", ["missing", "empty", "negative"])
@pytest.mark.parametrize("type_attribute", [True, False])
def test_calibration_frames_never_mix_with_data(
    tmp_path: Path, calibration_index: str, type_attribute: bool
) -> None:
    kinds = ("identity", "tpose", "tpose-isb", "npose")
    path, truth = _write(
        tmp_path,
        n_frames=25,
        calibration=kinds,
        calibration_index=calibration_index,
        type_attribute=type_attribute,
    )
    rec = read_mvnx(path)
    _assert_matches(rec, truth)
    assert len(rec) == 25
    assert rec.calibration == (kinds if type_attribute else ("calibration",) * 4)


def test_ms_zero_keeps_time_from_index_and_drops_the_anchor(tmp_path: Path) -> None:
    path, truth = _write(tmp_path, n_frames=60, ms_zero=True, rec_date_ms=False)
    rec = read_mvnx(path)
    _assert_matches(rec, truth)
    assert rec.ms is None
    assert rec.rec_date_ms is None
    assert rec.time_s[-1] == pytest.approx(59 / 60)


@pytest.mark.parametrize("rate", [30, 60, 100, 120, 240])
def test_frame_rates(tmp_path: Path, rate: int) -> None:
    path, truth = _write(tmp_path, n_frames=rate, frame_rate=rate, first_index=7)
    rec = read_mvnx(path, channels=("position",))
    assert rec.frame_rate == rate
    assert rec.index[0] == 7 and rec.time_s[0] == 0.0
    np.testing.assert_allclose(np.diff(rec.time_s), 1.0 / rate, rtol=1e-12)
    _assert_matches(rec, truth)


def test_missing_indices_shift_time_and_warn(tmp_path: Path) -> None:
    path, truth = _write(tmp_path, n_frames=30, index_gaps=(9, 19))
    rec = read_mvnx(path)
    _assert_matches(rec, truth)
    assert rec.time_s[10] == pytest.approx(11 / 60)
    assert any("2 frame index(es) missing" in w for w in rec.warnings)


def test_lower_body_has_no_sensors(tmp_path: Path) -> None:
    path, truth = _write(tmp_path, n_frames=40, configuration="LowerBody")
    assert b"<sensors>" not in path.read_bytes()
    rec = read_mvnx(path, contacts_required=True)
    _assert_matches(rec, truth)
    assert rec.sensors == ()
    assert rec.segments == mf.LOWER_BODY_SEGMENTS
    assert "sensorOrientation" not in rec.channels
    assert rec.channel("position").shape == (40, 9, 3)


def test_upper_body_contacts_are_reported_absent(tmp_path: Path) -> None:
    path, truth = _write(tmp_path, n_frames=40, configuration="UpperBody")
    assert "<footContacts>1 1 1 1</footContacts>" in path.read_text()
    rec = read_mvnx(path)
    _assert_matches(rec, truth)
    assert rec.foot_contacts is None
    assert "footContacts" in rec.channels  # the raw channel stays available
    assert any("UpperBody" in w for w in rec.warnings)
    with pytest.raises(ContactsMissingError, match="UpperBody configuration tracks no feet"):
        read_mvnx(path, contacts_required=True)


def test_contacts_follow_the_definition_not_the_position(tmp_path: Path) -> None:
    order = (3, 0, 2, 1)  # the file stores RightFoot_Toe first, and so on
    path, truth = _write(tmp_path, n_frames=200, contact_order=order)
    rec = read_mvnx(path)
    assert rec.contact_labels == tuple(mf.CONTACT_LABELS[i] for i in order)
    assert rec.foot_contacts is not None
    np.testing.assert_array_equal(rec.foot_contacts.to_numpy(), truth.contacts)
    # Reading by position would swap feet: the data must distinguish the two.
    assert not np.array_equal(rec.raw_channel("footContacts") > 0.5, truth.contacts)


def test_contacts_without_definition_assume_the_standard_order_and_warn(tmp_path: Path) -> None:
    path, truth = _write(tmp_path, n_frames=80, contact_definition=False)
    rec = read_mvnx(path)
    _assert_matches(rec, truth)
    assert any("no footContactDefinition" in w for w in rec.warnings)


def test_definition_without_channel_means_no_contacts(tmp_path: Path) -> None:
    channels = tuple(c for c in mf.ALL_CHANNELS if c != "footContacts")
    path, _ = _write(tmp_path, n_frames=30, channels=channels, contact_definition=True)
    assert b"footContactDefinition" in path.read_bytes()
    rec = read_mvnx(path)
    assert rec.foot_contacts is None
    assert any("declared but no footContacts channel" in w for w in rec.warnings)
    with pytest.raises(ContactsMissingError, match="footContactDefinition is declared but no"):
        read_mvnx(path, contacts_required=True)


def test_channels_not_exported_and_not_requested(tmp_path: Path) -> None:
    exported = ("orientation", "position", "footContacts")
    path, truth = _write(tmp_path, n_frames=30, channels=exported)
    rec = read_mvnx(path)
    _assert_matches(rec, truth)
    assert rec.channels == ("orientation", "position", "footContacts")
    with pytest.raises(MvnxError, match="'velocity' is not exported"):
        rec.channel("velocity")
    path2, truth2 = _write(tmp_path, "y.mvnx", n_frames=30)
    rec2 = read_mvnx(path2, channels=("velocity",))
    assert rec2.channels == ("velocity", "footContacts")  # contacts always come along
    assert rec2.available_channels == mf.ALL_CHANNELS
    _assert_matches(rec2, truth2)
    with pytest.raises(MvnxError, match="'position' was not requested"):
        rec2.raw_channel("position")


def test_sync_channels_equal_a_full_read(tmp_path: Path) -> None:
    path, truth = _write(tmp_path, n_frames=4500)  # more than two conversion chunks of frames
    full = read_mvnx(path)
    _assert_matches(full, truth)
    part = read_mvnx(path, channels=SYNC_CHANNELS)
    assert set(part.channels) == set(SYNC_CHANNELS)
    for name in SYNC_CHANNELS:
        assert len(part.raw_channel(name)) == len(truth.index)
        np.testing.assert_array_equal(part.raw_channel(name), full.raw_channel(name))


@pytest.mark.parametrize("trailing_nuls", [0, 4096])
def test_truncated_file_names_the_last_complete_frame(tmp_path: Path, trailing_nuls: int) -> None:
    path, truth = _write(
        tmp_path, n_frames=100, truncate_after_frame=41, trailing_nuls=trailing_nuls
    )
    with pytest.raises(MvnxTruncatedError, match="last complete frame index 41") as info:
        read_mvnx(path)
    assert str(path) in str(info.value)
    rec = read_mvnx(path, allow_truncated=True)
    assert rec.truncated
    assert len(rec) == 42
    _assert_matches(rec, truth)
    assert any("truncated" in w for w in rec.warnings)


def test_nuls_after_a_complete_file_are_ignored(tmp_path: Path) -> None:
    path, truth = _write(tmp_path, n_frames=20)
    with path.open("ab") as handle:
        handle.write(b"\0" * 100)
    rec = read_mvnx(path)
    _assert_matches(rec, truth)
    assert not rec.truncated
    assert any("follows </frames>" in w for w in rec.warnings)


def test_a_ragged_frame_is_named(tmp_path: Path) -> None:
    path, _ = _write(tmp_path, n_frames=50, bad_frame=33, first_index=100)
    with pytest.raises(MvnxError, match="frame index 133: channel position has 70 values"):
        read_mvnx(path)


def test_a_frame_missing_a_channel_is_named(tmp_path: Path) -> None:
    path, _ = _write(tmp_path, n_frames=20, namespace=False)
    text = path.read_text()
    marker = '<frame time="200" index="12"'
    head, tail = text.split(marker, 1)
    start = tail.index("<velocity>")
    tail = tail[:start] + tail[tail.index("</velocity>", start) + len("</velocity>") :]
    path.write_text(head + marker + tail)
    with pytest.raises(MvnxError, match="frame index 12: channel\\(s\\) velocity missing"):
        read_mvnx(path)


def test_non_increasing_index_is_refused(tmp_path: Path) -> None:
    path, _ = _write(tmp_path, n_frames=20, namespace=False)
    text = path.read_text().replace('index="12"', 'index="10"')
    path.write_text(text)
    with pytest.raises(MvnxError, match="from 11 to 10"):
        read_mvnx(path)


def test_malformed_middle_is_not_called_truncated(tmp_path: Path) -> None:
    path, _ = _write(tmp_path, n_frames=20, namespace=False)
    path.write_text(path.read_text().replace("</position>", "</positio>", 3))
    with pytest.raises(MvnxError, match="malformed XML at line") as info:
        read_mvnx(path)
    assert not isinstance(info.value, MvnxTruncatedError)


def test_missing_file_wrong_root_and_no_rate(tmp_path: Path) -> None:
    with pytest.raises(MvnxError, match="file not found"):
        read_mvnx(tmp_path / "nope.mvnx", trial="T03")
    other = tmp_path / "other.xml"
    other.write_text("<svg><g/></svg>")
    with pytest.raises(MvnxError, match="not an MVNX file"):
        read_mvnx(other)
    path, _ = _write(tmp_path, n_frames=5)
    path.write_text(path.read_text().replace('frameRate="60"', ""))
    with pytest.raises(MvnxError, match="no valid frameRate") as info:
        read_mvnx(path, trial="S01/T02")
    assert str(info.value).startswith("S01/T02: ")


def test_only_calibration_frames(tmp_path: Path) -> None:
    path, _ = _write(tmp_path, n_frames=0)
    with pytest.raises(MvnxError, match="no normal frames"):
        read_mvnx(path)


def test_reads_from_a_zip_member_stream(tmp_path: Path) -> None:
    path, truth = _write(tmp_path, n_frames=60)
    archive = tmp_path / "S01.zip"
    with zipfile.ZipFile(archive, "w", compression=zipfile.ZIP_DEFLATED) as zf:
        zf.write(path, "T01/xsens.mvnx")
    with zipfile.ZipFile(archive) as zf, zf.open("T01/xsens.mvnx") as member:
        rec = read_mvnx(member, name=f"{archive}:T01/xsens.mvnx")
    _assert_matches(rec, truth)
    assert rec.source.endswith("S01.zip:T01/xsens.mvnx")


def test_truncated_stream_is_detected(tmp_path: Path) -> None:
    path, _ = _write(tmp_path, n_frames=30, truncate_after_frame=9)
    with pytest.raises(MvnxTruncatedError, match="last complete frame index 9"):
        read_mvnx(io.BytesIO(path.read_bytes()), name="mem.mvnx")


def test_segment_subset_keeps_only_those_columns(tmp_path: Path) -> None:
    path, truth = _write(tmp_path, n_frames=2100)  # more than one conversion chunk
    rec = read_mvnx(path, channels=SYNC_CHANNELS, segments=SYNC_SEGMENTS)
    assert rec.segments == ("Pelvis", "RightFoot", "LeftFoot")  # file order
    assert rec.available_segments == mf.FULL_BODY_SEGMENTS
    assert rec.channel("orientation").shape == (2100, 3, 4)
    for segment in SYNC_SEGMENTS:
        at = mf.FULL_BODY_SEGMENTS.index(segment)
        for name, k in (("position", 3), ("velocity", 3), ("orientation", 4)):
            np.testing.assert_array_equal(
                rec.segment_channel(segment, name), truth.channels[name][:, k * at : k * at + k]
            )
    assert rec.foot_contacts is not None
    np.testing.assert_array_equal(rec.foot_contacts.to_numpy(), truth.contacts)


def test_segment_subset_still_checks_the_value_count(tmp_path: Path) -> None:
    path, _ = _write(tmp_path, n_frames=40, bad_frame=17)
    with pytest.raises(MvnxError, match="frame index 17: channel position has 70 values"):
        read_mvnx(path, channels=("position",), segments=SYNC_SEGMENTS)


def test_segment_subset_of_an_upper_body_export_lacks_the_feet(tmp_path: Path) -> None:
    path, _ = _write(tmp_path, n_frames=20, configuration="UpperBody")
    rec = read_mvnx(path, channels=SYNC_CHANNELS, segments=SYNC_SEGMENTS)
    assert rec.segments == ("Pelvis",)
    with pytest.raises(MvnxError, match="no segment 'LeftFoot' in this UpperBody export"):
        rec.segment_channel("LeftFoot", "position")


def test_recording_is_read_only_and_errors_name_the_trial(tmp_path: Path) -> None:
    path, _ = _write(tmp_path, n_frames=10)
    rec = read_mvnx(path, channels=("position",), segments=("Pelvis",), trial="S02/T07")
    with pytest.raises(ValueError, match="read-only"):
        rec.raw_channel("position")[0, 0] = 1.0
    with pytest.raises(ValueError, match="read-only"):
        rec.index[0] = 5
    with pytest.raises(MvnxError, match="segment 'LeftFoot' was not requested") as info:
        rec.segment_channel("LeftFoot", "position")
    assert str(info.value).startswith(f"S02/T07: {path}: ")


def test_odd_but_valid_number_texts(tmp_path: Path) -> None:
    path, truth = _write(tmp_path, n_frames=12, namespace=False)
    text = path.read_text()
    # Pretty-printed values (newlines, tabs, double spaces), scientific notation, NaN, and
    # contacts written as floats: all valid XML text that a careful reader must accept.
    text = text.replace("<position>", "<position>\n\t  ", 3).replace("</position>", "\n</position>")
    first_velocity = text.index("<velocity>") + len("<velocity>")
    value_end = text.index(" ", first_velocity)
    text = text[:first_velocity] + "nan" + text[value_end:]
    text = text.replace("<footContacts>1 ", "<footContacts>1.000000e+00 ")
    path.write_text(text)
    rec = read_mvnx(path)
    np.testing.assert_array_equal(rec.raw_channel("position"), truth.channels["position"])
    velocity = rec.raw_channel("velocity")
    assert np.isnan(velocity[0, 0])
    np.testing.assert_array_equal(velocity[1:], truth.channels["velocity"][1:])
    assert rec.foot_contacts is not None
    np.testing.assert_array_equal(rec.foot_contacts.to_numpy(), truth.contacts)


def test_anchors_can_be_skipped_without_changing_the_data(tmp_path: Path) -> None:
    path, truth = _write(tmp_path, n_frames=300)
    full = read_mvnx(path, channels=SYNC_CHANNELS, segments=SYNC_SEGMENTS)
    bare = read_mvnx(path, channels=SYNC_CHANNELS, segments=SYNC_SEGMENTS, anchors=False)
    assert full.ms is not None and full.tc is not None
    assert bare.ms is None and bare.time_ms is None and bare.tc is None
    assert bare.rec_date_ms == full.rec_date_ms == truth.spec.start_ms
    np.testing.assert_array_equal(bare.index, full.index)
    for name in full.channels:
        np.testing.assert_array_equal(bare.raw_channel(name), full.raw_channel(name))
    assert bare.contact_states is not None and full.contact_states is not None
    np.testing.assert_array_equal(bare.contact_states, full.contact_states)
