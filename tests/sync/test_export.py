"""WALKit folder export reader: folder and zip give the same trials, stamps, frames and Xsens."""

from __future__ import annotations

import io
import zipfile
from pathlib import Path

import cv2
import export_factory as ef
import mvnx_factory as mf
import numpy as np
import pytest

from walkit_data.contracts import NS_PER_S
from walkit_data.sync.errors import ContactsMissingError, ExportError, MvnxTruncatedError
from walkit_data.sync.folder_export import (
    WalkitExport,
    avi_frame_count,
    depth_name_stamp,
    find_exports,
    parse_stamp_text,
    read_export_frames,
    read_mvn_xlsx,
    sync_name_stamp,
)
from walkit_data.sync.mvnx import SYNC_CHANNELS, SYNC_SEGMENTS


def _everything(path: Path) -> dict[str, dict[str, object]]:
    """All a reader gives for every trial of one export, decoded frames included."""
    out: dict[str, dict[str, object]] = {}
    with WalkitExport(path) as export:
        for trial in export.trials:
            camera = trial.camera()
            depth = trial.depth()
            rec = trial.read_xsens() if trial.xsens_file else None
            frames = dict(read_export_frames(trial.location, [*camera.refs, *depth.refs]))
            out[trial.id] = {
                "start": trial.start_ns,
                "stamps": camera.stamps_ns,
                "refs": camera.refs,
                "warnings": camera.warnings,
                "depth_stamps": depth.stamps_ns,
                "depth_refs": depth.refs,
                "xsens": None if rec is None else {c: rec.raw_channel(c) for c in rec.channels},
                "frames": frames,
            }
    return out


@pytest.fixture(scope="module")
def two_layouts(tmp_path_factory: pytest.TempPathFactory) -> tuple[dict, dict, dict]:
    base = tmp_path_factory.mktemp("exports")
    folder, truth = ef.write_export(base / "f", trials=("T01", "T02"), n_frames=8)
    archive, _ = ef.write_export(base / "z", trials=("T01", "T02"), n_frames=8, as_zip=True)
    return _everything(folder), _everything(archive), truth


def test_folder_and_zip_read_the_same(two_layouts: tuple[dict, dict, dict]) -> None:
    from_folder, from_zip, _ = two_layouts
    assert list(from_folder) == list(from_zip) == ["T01", "T02"]
    for trial in from_folder:
        a, b = from_folder[trial], from_zip[trial]
        assert a["start"] == b["start"]
        assert a["refs"] == b["refs"] and a["depth_refs"] == b["depth_refs"]
        np.testing.assert_array_equal(a["stamps"], b["stamps"])
        np.testing.assert_array_equal(a["depth_stamps"], b["depth_stamps"])
        assert a["xsens"].keys() == b["xsens"].keys()
        for channel in a["xsens"]:
            np.testing.assert_array_equal(a["xsens"][channel], b["xsens"][channel])
        assert a["frames"].keys() == b["frames"].keys()
        for ref in a["frames"]:
            np.testing.assert_array_equal(a["frames"][ref], b["frames"][ref])


def test_reader_gives_what_was_written(two_layouts: tuple[dict, dict, dict]) -> None:
    _, from_zip, truth = two_layouts
    for trial, got in from_zip.items():
        expected = truth[trial]
        assert got["start"] == expected.start_ns
        np.testing.assert_array_equal(got["stamps"], expected.rgb_stamps_ns)
        assert got["refs"] == tuple(f"avi:gait_rgb.avi#{n}" for n in range(8))
        assert got["warnings"] == ()
        np.testing.assert_array_equal(got["depth_stamps"], expected.depth_stamps_ns)
        assert got["depth_refs"] == tuple(f"png:{f}" for f in expected.depth_files)
        for n, frame in enumerate(expected.rgb_frames):  # FFV1 is lossless
            decoded = got["frames"][f"avi:gait_rgb.avi#{n}"]
            assert decoded.dtype == np.uint8 and decoded.shape == (24, 32, 3)
            np.testing.assert_array_equal(decoded, frame)
        for name, image in zip(expected.depth_files, expected.depth_frames, strict=True):
            decoded = got["frames"][f"png:{name}"]
            assert decoded.dtype == np.uint16
            np.testing.assert_array_equal(decoded, image)
        for channel, values in expected.mvnx.channels.items():
            np.testing.assert_array_equal(got["xsens"][channel], values)


def test_mjpg_video_decodes_alike_from_folder_and_zip(tmp_path: Path) -> None:
    folder, truth = ef.write_export(tmp_path / "f", codec="MJPG", n_frames=6, size=(64, 48))
    archive, _ = ef.write_export(
        tmp_path / "z", codec="MJPG", n_frames=6, size=(64, 48), as_zip=True
    )
    refs = ["avi:gait_rgb.avi#5", "avi:gait_rgb.avi#1", "avi:gait_rgb.avi#1"]
    with WalkitExport(folder) as a, WalkitExport(archive) as b:
        got_a = list(read_export_frames(a.trial("T01").location, refs))
        got_b = list(read_export_frames(b.trial("T01").location, refs))
    assert [r for r, _ in got_a] == ["avi:gait_rgb.avi#1", "avi:gait_rgb.avi#5"]  # video order
    for (ref_a, img_a), (ref_b, img_b) in zip(got_a, got_b, strict=True):
        assert ref_a == ref_b
        np.testing.assert_array_equal(img_a, img_b)
    # MJPG is lossy: close to what was written, and frame 1 is nearer frame 1 than frame 5.
    first = got_a[0][1].astype(float)
    assert (
        np.abs(first - truth["T01"].rgb_frames[1]).mean()
        < np.abs(first - truth["T01"].rgb_frames[5]).mean()
    )


def test_stamps_are_exact_nanoseconds(tmp_path: Path) -> None:
    text = "1614163462.123456789\n1614163462.5 1614163463\n1.614163464e9\n1614163465123456789\n"
    got = parse_stamp_text(text)
    assert got.dtype == np.int64
    assert got.tolist() == [
        1614163462123456789,
        1614163462500000000,
        1614163463000000000,
        1614163464000000000,
        1614163465123456789,
    ]
    with pytest.raises(ExportError, match="line 2: 'x12' is not a timestamp") as info:
        parse_stamp_text("1.0\nx12\n", source="cam.txt", trial="T03")
    assert str(info.value).startswith("T03: cam.txt: ")


def test_stamps_in_nanoseconds_and_depth_names_without_index(tmp_path: Path) -> None:
    folder, truth = ef.write_export(tmp_path, stamp_style="ns", depth_index=False, xsens=None)
    with WalkitExport(folder) as export:
        trial = export.trial("T01")
        np.testing.assert_array_equal(trial.camera().stamps_ns, truth["T01"].rgb_stamps_ns)
        depth = trial.depth()
        np.testing.assert_array_equal(depth.stamps_ns, truth["T01"].depth_stamps_ns)
        assert set(depth.indices.tolist()) == {-1}
        assert trial.xsens_file is None
        with pytest.raises(ExportError, match="no Xsens export"):
            trial.read_xsens()


@pytest.mark.parametrize(("extra", "missing"), [(3, 0), (0, 2)])
def test_video_and_stamps_disagreeing(tmp_path: Path, extra: int, missing: int) -> None:
    folder, truth = ef.write_export(
        tmp_path, n_frames=9, extra_stamps=extra, missing_stamps=missing, xsens=None
    )
    with WalkitExport(folder) as export:
        camera = export.trial("T01").camera()
    assert camera.video_frames == 9
    assert len(camera) == 9 - missing
    np.testing.assert_array_equal(camera.stamps_ns, truth["T01"].rgb_stamps_ns)
    assert camera.refs[-1] == f"avi:gait_rgb.avi#{8 - missing}"
    assert len(camera.warnings) == 1
    assert ("dropped the last 3" if extra else "last 2 frames have no time") in camera.warnings[0]


def test_avi_header_count_matches_opencv(tmp_path: Path) -> None:
    for codec in ("MJPG", "FFV1"):
        folder, _ = ef.write_export(tmp_path / codec, codec=codec, n_frames=13, xsens=None)
        video = folder / "T01" / "gait_rgb.avi"
        capture = cv2.VideoCapture(str(video))
        expected = int(capture.get(cv2.CAP_PROP_FRAME_COUNT))
        capture.release()
        with video.open("rb") as handle:
            assert avi_frame_count(handle) == expected == 13
    assert avi_frame_count(io.BytesIO(b"not a video at all")) is None


def test_xlsx_export_reads_like_an_mvnx_without_contacts(tmp_path: Path) -> None:
    folder, truth = ef.write_export(tmp_path / "f", xsens="xlsx")
    archive, _ = ef.write_export(tmp_path / "z", xsens="xlsx", as_zip=True)
    recordings = []
    for path in (folder, archive):
        with WalkitExport(path) as export:
            trial = export.trial("T01")
            assert trial.xsens_file == "S01-T01.xlsx"
            recordings.append(trial.read_xsens(channels=SYNC_CHANNELS))
            with pytest.raises(ContactsMissingError, match="Excel exports carry no foot contacts"):
                trial.read_xsens(contacts_required=True)
    a, b = recordings
    assert a.frame_rate == 60.0 and a.configuration == "FullBody"
    assert a.foot_contacts is None
    assert a.segments == mf.FULL_BODY_SEGMENTS  # "Right Upper Leg" -> RightUpperLeg
    np.testing.assert_array_equal(a.index, truth["T01"].xlsx_frames)
    np.testing.assert_allclose(a.time_s[1], 1 / 60)
    assert set(a.channels) == {"orientation", "position", "velocity", "angularVelocity"}
    for channel, values in truth["T01"].xlsx.items():
        np.testing.assert_array_equal(a.raw_channel(channel), values)
        np.testing.assert_array_equal(b.raw_channel(channel), values)
    pelvis = a.segment_channel("Pelvis", "orientation")
    np.testing.assert_array_equal(pelvis, truth["T01"].xlsx["orientation"][:, :4])


def test_xlsx_segment_subset(tmp_path: Path) -> None:
    folder, truth = ef.write_export(tmp_path, xsens="xlsx")
    xlsx = folder / "T01" / "S01-T01.xlsx"
    rec = read_mvn_xlsx(xlsx, channels=("position",), segments=SYNC_SEGMENTS)
    assert rec.segments == ("Pelvis", "RightFoot", "LeftFoot")
    at = mf.FULL_BODY_SEGMENTS.index("LeftFoot")
    np.testing.assert_array_equal(
        rec.segment_channel("LeftFoot", "position"),
        truth["T01"].xlsx["position"][:, 3 * at : 3 * at + 3],
    )


def test_truncated_mvnx_in_a_zip_names_the_member(tmp_path: Path) -> None:
    spec = mf.MvnxSpec(n_frames=60, truncate_after_frame=29)
    archive, _ = ef.write_export(tmp_path, as_zip=True, mvnx_spec=spec)
    with WalkitExport(archive) as export:
        trial = export.trial("T01")
        with pytest.raises(MvnxTruncatedError, match="last complete frame index 29") as info:
            trial.read_xsens(contacts_required=True)
        message = str(info.value)
        assert message.startswith("T01: ") and "S01.zip!/S01/T01/S01-T01.mvnx" in message
        rec = trial.read_xsens(allow_truncated=True)
    assert len(rec) == 30 and rec.truncated


def test_broken_inputs_name_the_file_and_trial(tmp_path: Path) -> None:
    folder, _ = ef.write_export(tmp_path / "a", xsens=None, n_frames=4)
    (folder / "T01" / "gait_rgb.avi").unlink()
    missing = r"missing video: no file matches \*\*/\*gait\*\.avi"
    with WalkitExport(folder) as export, pytest.raises(ExportError, match=missing):
        export.trial("T01").camera()

    folder, _ = ef.write_export(tmp_path / "b", xsens=None, n_frames=4)
    (folder / "T01" / "gait_depth_registered" / "gait_depth_registered_latest.png").write_bytes(b"")
    with (
        WalkitExport(folder) as export,
        pytest.raises(ExportError, match=r"does not match \*_<sec>_<nsec>\.png"),
    ):
        export.trial("T01").depth()

    folder, _ = ef.write_export(tmp_path / "c", xsens=None, n_frames=4)
    eight_bit = folder / "T01" / "gait_depth_registered" / "gait_depth_registered_1_1_000000001.png"
    cv2.imwrite(str(eight_bit), np.zeros((4, 4), dtype=np.uint8))
    with WalkitExport(folder) as export:
        location = export.trial("T01").location
    with pytest.raises(ExportError, match="16-bit single channel, got uint8"):
        list(read_export_frames(location, [f"png:{eight_bit.parent.name}/{eight_bit.name}"]))
    with pytest.raises(ExportError, match="video ends before frame 4"):
        list(read_export_frames(location, ["avi:gait_rgb.avi#4"]))
    with pytest.raises(ExportError, match="not of a folder export"):
        list(read_export_frames(location, ["bag:walker.bag:/camera#3"]))

    with pytest.raises(ExportError, match=r"neither a folder nor a \.zip"):
        WalkitExport(tmp_path / "nothing").__enter__()
    bad_zip = tmp_path / "S09.zip"
    bad_zip.write_bytes(b"PK not really")
    with pytest.raises(ExportError, match="not a readable zip"):
        WalkitExport(bad_zip).__enter__()
    with pytest.raises(ExportError, match="outside its `with` block"):
        _ = WalkitExport(folder).trials


def test_two_sync_files_in_one_trial_are_refused(tmp_path: Path) -> None:
    folder, _ = ef.write_export(tmp_path, xsens=None, n_frames=3)
    (folder / "T01" / "sync_1614163000_000000000.stamp").write_text("")
    with (
        WalkitExport(folder) as export,
        pytest.raises(ExportError, match="several start stamp files"),
    ):
        _ = export.trials


def test_name_parsers() -> None:
    assert sync_name_stamp("sync_1614163462_000000123.stamp") == 1614163462000000123
    assert sync_name_stamp("sync_1614163462.stamp") is None
    assert sync_name_stamp("other_1_2.stamp") == NS_PER_S + 2  # any prefix, as the lab's scripts
    assert sync_name_stamp("sync_1_1234567890.stamp") is None  # 10 digits are no nanosecond count
    assert depth_name_stamp("gait_depth_registered_00012_1614163462_123456789.png") == (
        1614163462123456789,
        12,
    )
    assert depth_name_stamp("d_1614163462_123456789.png") == (1614163462123456789, -1)
    # unpadded nsec is the nanosecond count (ASBGO TrialDataParameters: nsec_length = 9)
    assert depth_name_stamp("d_1614163462_12345.png") == (1614163462000012345, -1)


def test_find_exports(tmp_path: Path) -> None:
    ef.write_export(tmp_path, participant="S01", xsens=None, n_frames=2)
    ef.write_export(tmp_path, participant="S02", xsens=None, n_frames=2, as_zip=True)
    (tmp_path / "S03").mkdir()  # a bag acquisition folder, not an export
    assert [p.name for p in find_exports(tmp_path)] == ["S01", "S02.zip"]
    with zipfile.ZipFile(tmp_path / "S02.zip") as zf:
        assert all(name.startswith("S02/T01/") for name in zf.namelist())


def test_nested_trial_folders_keep_their_own_files(tmp_path: Path) -> None:
    folder, _ = ef.write_export(tmp_path, trials=("T01",), xsens=None, n_frames=3)
    # A stray copy of a trial inside another trial: its files must not leak into T01.
    ef.write_export(folder / "T01", participant="old", trials=("T09",), xsens="xlsx", n_frames=3)
    with WalkitExport(folder) as export:
        assert [t.id for t in export.trials] == ["T01", "T01/old/T09"]
        outer, inner = export.trials
        assert not any(rel.startswith("old/") for rel in outer.files)
        assert outer.xsens_file is None
        assert inner.xsens_file == "old-T09.xlsx"
        assert len(inner.camera()) == 3
