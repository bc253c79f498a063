"""sync.json as records (walkit_data.formats.synced): one load, one dump, the bytes sync writes."""

from __future__ import annotations

import json
from pathlib import Path

import pytest

from walkit_data.formats import synced
from walkit_data.formats.json_fields import Fields
from walkit_data.formats.synced import (
    CameraHealth,
    CameraStreamHealth,
    ClockEvidence,
    ClockUncertainty,
    ConsistencyCheck,
    DroppedFrames,
    DuplicatedFrames,
    DurationCheck,
    ExactDuplicate,
    GuardsRecord,
    MissingValuesRecord,
    MotionFit,
    PooledClockRecord,
    RawNames,
    ScheduleRow,
    StartResiduals,
    SyncRecord,
    TextFileFormat,
    WalkerBag,
    XsensRecording,
)


def _stream() -> CameraStreamHealth:
    return CameraStreamHealth(
        nominal_rate_hz=30.0,
        effective_rate_hz=29.9,
        camera_clock_rate_hz=30.0001,
        frames=880,
        dropped_frames=(DroppedFrames(frame_index=40, missing=3),),
        dropped_total=3,
        duplicated_frames=DuplicatedFrames(
            exact_removed=(ExactDuplicate(index=12, t_ns=1_700_000_000_400_000_000),),
            kept_flagged=(77,),
        ),
        non_monotonic=(13,),
    )


def _record(*, missing: bool) -> SyncRecord:
    stream = _stream()
    return SyncRecord(
        schema_version=1,
        subject="S01",
        trial="T01",
        raw_trial="../../../raw/S01/T01",
        source=RawNames("P07", "walk 1"),
        inputs={"version": "sync-5", "files": {"a.bag": {"size": 1, "mtime_ns": 2}}},
        pooled_digest="0fa8348f1cb24741",
        xsens_start_ns=1_700_000_000_204_684_536,
        xsens_clock_ppm=0.5227028517279814,
        method="trigger+pooled-latency+motion",
        uncertainty=ClockUncertainty(start_sd_ms=1.128, ppm_sd=28.7),
        evidence=ClockEvidence(
            trigger_start_ns=1_700_000_000_187_500_000,
            trigger_stop_ns=None,
            rec_date_ms=1_700_000_000_264,
            anchor_used=False,
            trigger_based_start_ns=1_700_000_000_204_722_688,
            motion_based_start_ns=None,
            motion=MotionFit(1.7e18, 22.1, 6.78e6, 0.99, 0.98, (20.0, 24.5), 270),
            follow_lag_ms=100.0,
            residuals_ms=StartResiduals(59.8, -1.35, None),
            ppm_from_motion=61.1,
            ppm_stop_bounds=(-172.4, 622.0),
            start_sd_ms=1.128,
            ppm_sd=28.7,
            pooled=PooledClockRecord(17.2, "motion", 0.55, False, {"S01": 95.0}, 100.0, ("n",)),
            notes=(),
        ),
        camera=CameraHealth.of_streams({"rgb": stream}, {"rgb": "/rgb"}, {"rgb": "Image"}),
        xsens=XsensRecording(frames=1713, rate_hz=60.0, truncated=False, contacts=None),
        bag=WalkerBag(path="walker.bag", format="rosbag1"),
        message_counts={"/joy": 8, "/walker/odom": 1470},
        warnings=("n",),
        guards=GuardsRecord(
            200.0,
            False,
            0.52,
            False,
            DurationCheck(28.55, "trigger span", 28.5, 0.01, 1.0, False, True, False),
        ),
        schedule=ScheduleRow("T01", "left-tight", "left", 0.7, 0.7, 1, "dim"),
        consistency={
            "odometry": ConsistencyCheck(
                "pass", None, None, {"span_s": [-0.18, 29.1]}, {"speed_ratio": [0.5, 1.5]}
            )
        },
        text_formats={"schedule": TextFileFormat("S01/schedule.csv", "UTF-8, LF")},
        missing_values=(
            MissingValuesRecord("xsens", "Pelvis position", 300, 1713, "frames", 17.5, 600, 5.0),
            MissingValuesRecord("walker", "/walker/odom", 2, 1470, "messages", 0.136, 9, None),
        )
        if missing
        else None,
    )


@pytest.mark.parametrize("missing", [False, True])
def test_dump_writes_what_sync_writes_and_load_gives_the_record_back(
    tmp_path: Path, missing: bool
) -> None:
    record = _record(missing=missing)
    synced.dump(record, tmp_path)
    text = (tmp_path / "sync.json").read_text()
    assert text == json.dumps(record.to_json(), indent=2) + "\n"
    data = json.loads(text)
    assert list(data)[:4] == ["schema_version", "subject", "trial", "raw_trial"]
    assert ("missing_values" in data) is missing
    if missing:  # `seconds` is written only where the channel has a rate
        assert "seconds" in data["missing_values"][0]
        assert "seconds" not in data["missing_values"][1]
    assert data["camera"]["dropped_frames"] == [{"frame_index": 40, "missing": 3}]
    assert data["camera"]["streams"]["rgb"]["duplicated_frames"]["kept_flagged"] == [77]
    assert synced.load(tmp_path) == record
    synced.dump(synced.load(tmp_path), tmp_path)
    assert (tmp_path / "sync.json").read_text() == text  # load then dump: the same bytes


def test_a_trial_without_a_camera_stream_keeps_its_empty_duplicates(tmp_path: Path) -> None:
    camera = CameraHealth.of_streams({}, {}, {})
    assert camera.to_json()["duplicated_frames"] == {}
    record = SyncRecord.read(Fields({"camera": camera.to_json()}))
    assert record.camera is not None and record.camera.duplicated_frames is None


def test_an_older_or_smaller_sync_json_loads_with_what_it_has(tmp_path: Path) -> None:
    (tmp_path / "sync.json").write_text(
        json.dumps({"schedule": {"circuit": "right-wide", "speed_mps": 1}, "warnings": []})
    )
    record = synced.load(tmp_path)
    assert record.schedule is not None and record.schedule.circuit == "right-wide"
    assert record.schedule.speed_mps == 1 and isinstance(record.schedule.speed_mps, int)
    assert record.evidence is None and record.pooled_notes == ()
    assert record.missing_values is None and record.consistency == {}


@pytest.mark.parametrize(
    ("text", "reason"),
    [
        ("[1, 2]", "not a JSON object"),
        ("{torn", "unreadable JSON: "),
        ('{"warnings": "one"}', "warnings: expected an array, got 'one'"),
        ('{"evidence": {"pooled": {"notes": [1]}}}',
         "evidence.pooled.notes: expected an array of strings"),
        ('{"camera": {"dropped_frames": [{"frame_index": 1}]}}',
         "camera.dropped_frames[0].missing: missing"),
        ('{"xsens_start_ns": 1.5}', "xsens_start_ns: expected an integer, got 1.5"),
        ('{"consistency": {"turn": 3}}', "consistency.turn: expected an object, got 3"),
    ],
)  # fmt: skip
def test_an_invalid_sync_json_is_refused_in_one_line_naming_the_file(
    tmp_path: Path, text: str, reason: str
) -> None:
    trial = tmp_path / "S01" / "T02"
    trial.mkdir(parents=True)
    (trial / "sync.json").write_text(text)
    with pytest.raises(synced.FormatError) as error:
        synced.load(trial)
    line = error.value.one_line()
    assert line.startswith(f"S01/T02: {trial / 'sync.json'}: {reason}")
    assert "\n" not in line


def test_a_missing_sync_json_names_the_command_that_writes_it(tmp_path: Path) -> None:
    with pytest.raises(synced.FormatError, match=r"sync\.json: missing \(run `walkit-data sync`\)"):
        synced.load(tmp_path)
