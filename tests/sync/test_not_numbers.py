"""Values that are not numbers are not data: a simulated trial's MVNX and bag corrupted with
`nan` and `inf` (lxml, rosbags), then synced and labelled."""

from __future__ import annotations

import json
import math
import shutil
import subprocess
import sys
from dataclasses import replace
from pathlib import Path
from typing import Any

import bag_factory as bf
import mvnx_factory as mf
import numpy as np
import pandas as pd
import pytest
from lxml import etree

from shared_acquisition import Acquisition, writable_copy
from walkit_data.labelling.pipeline import label_qc
from walkit_data.sync import sync_acquisition
from walkit_data.sync.errors import BagError
from walkit_data.sync.mvnx import read_mvnx
from walkit_data.sync.trial import AcquisitionConfig, read_walker

CLI = [sys.executable, "-m", "walkit_data.cli"]
TRIAL = Path("S01/T01")


@pytest.fixture(scope="module")
def clean(one_trial_labelled: Acquisition) -> Path:
    """raw/ of one simulated trial, synced and labelled as it is (the reference): the shared
    one_trial_labelled (read-only)."""
    return one_trial_labelled.root


def _copy_raw(clean: Path, into: Path) -> Path:
    return writable_copy(clean / "raw", into / "raw")


def _frames(root: Any) -> list[Any]:
    ns = root.nsmap.get(None)
    tag = f"{{{ns}}}frame" if ns else "frame"
    return [frame for frame in root.iter(tag) if frame.get("type") == "normal"]


def _child(element: Any, name: str) -> Any:
    ns = element.nsmap.get(None)
    return element.find(f"{{{ns}}}{name}" if ns else name)


def corrupt_mvnx(
    path: Path,
    channel: str,
    item: str,
    frames: range,
    value: str = "nan",
    component: int | None = None,
) -> list[int]:
    """Write `value` into `item`'s values of `channel` (a segment label, or a foot-contact
    label for footContacts) at the given normal frames, with lxml; returns their indices."""
    tree = etree.parse(str(path))
    root = tree.getroot()
    if channel == "footContacts":
        labels = [d.get("label") for d in root.iter() if str(d.tag).endswith("contactDefinition")]
        position, width = labels.index(item), 1
    else:
        segments = [s.get("label") for s in root.iter() if str(s.tag).endswith("}segment")
                    or s.tag == "segment"]  # fmt: skip
        position, width = segments.index(item), 4 if channel == "orientation" else 3
    touched = []
    for frame in [f for k, f in enumerate(_frames(root)) if k in frames]:
        element = _child(frame, channel)
        values = element.text.split()
        columns = range(width) if component is None else [component]
        for j in columns:
            values[position * width + j] = value
        element.text = " ".join(values)
        touched.append(int(frame.get("index")))
    tree.write(str(path), xml_declaration=True, encoding="UTF-8")
    return touched


def _sync_and_label(raw: Path) -> tuple[Path, dict[str, Any], dict[str, dict[str, Any]]]:
    root = raw.parent
    summary = sync_acquisition(raw, root / "synced", show_progress=False)
    assert summary.failed == 0
    label_qc(root / "synced", root / "reports", thumbnails=False, show_progress=False)
    sync = json.loads((root / "synced" / TRIAL / "sync.json").read_text())
    qc = json.loads((root / "reports/qc.json").read_text())
    [record] = [t for t in qc["trials"] if t["trial"] == "T01"]
    return root / "synced" / TRIAL, sync, {f["check"]: f for f in record["findings"]}


def _n_frames(clean: Path) -> int:
    return len(pd.read_parquet(clean / "synced" / TRIAL / "xsens.parquet"))


def test_nan_pelvis_positions_become_nulls_and_qc_names_how_many(clean: Path, tmp_path: Path):
    raw = _copy_raw(clean, tmp_path)
    n = _n_frames(clean)
    span = range(n // 3, n // 3 + n // 6)  # a sixth of the trial, as in the report
    touched = corrupt_mvnx(raw / TRIAL / "xsens.mvnx", "position", "Pelvis", span)
    trial, sync, findings = _sync_and_label(raw)

    xsens = pd.read_parquet(trial / "xsens.parquet").set_index("frame")
    position = [f"Pelvis_position_{c}" for c in "xyz"]
    nulls = xsens[position].isna()
    assert nulls.all(axis=1).sum() == len(touched) and nulls.any(axis=1).sum() == len(touched)
    assert nulls.loc[touched].all().all()
    assert not xsens.drop(columns=position).loc[touched].isna().any().any()  # the rest kept
    assert not np.isinf(xsens.select_dtypes("float").to_numpy()).any()
    [record] = sync["missing_values"]
    assert record == {
        "stream": "xsens", "channel": "Pelvis position", "count": len(touched), "of": n,
        "unit": "frames", "pct": round(100 * len(touched) / n, 3), "first": touched[0],
        "seconds": round(len(touched) / 60.0, 3),
    }  # fmt: skip
    assert any(w.startswith("xsens: Pelvis position: not a number in") for w in sync["warnings"])

    missing = findings["missing_values"]
    assert missing["verdict"] == "FAIL"  # 16.7 % of the track, beyond the 10 % limit
    assert missing["message"].startswith(
        f"Pelvis position missing in {len(touched)} of {n} Xsens frames (16."
    )
    assert findings["truncated_inputs"]["message"] != "inputs complete"
    assert "missing_values" in findings["truncated_inputs"]["message"]
    # The clean trial's QC still says so.
    clean_qc = json.loads((clean / "reports/qc.json").read_text())["trials"][0]["findings"]
    clean_findings = {f["check"]: f for f in clean_qc}
    assert clean_findings["missing_values"]["verdict"] == "PASS"
    assert clean_findings["truncated_inputs"]["message"] == "inputs complete"


def test_nan_foot_contacts_are_unknown_never_no_contact(clean: Path, tmp_path: Path):
    raw = _copy_raw(clean, tmp_path)
    n = _n_frames(clean)
    clean_trial = clean / "synced" / TRIAL
    reference = pd.read_parquet(clean_trial / "xsens.parquet").set_index("frame")
    # 2 s of the left heel while the person walks: contact changes happen inside.
    walking = reference.index[(reference["lh"].diff().abs() > 0).to_numpy()]
    first = int(np.searchsorted(reference.index, walking[2]))
    span = range(first, first + 120)
    touched = corrupt_mvnx(raw / TRIAL / "xsens.mvnx", "footContacts", "LeftFoot_Heel", span)
    trial, sync, findings = _sync_and_label(raw)

    xsens = pd.read_parquet(trial / "xsens.parquet").set_index("frame")
    assert (xsens.loc[touched, "lh"] == -1).all()  # unknown, never 0
    assert (xsens["lh"] == -1).sum() == len(touched)
    others = ["lt", "rh", "rt"]
    pd.testing.assert_frame_equal(xsens[others], reference[others])
    assert (reference.loc[touched, "lh"] == 1).any() and (reference.loc[touched, "lh"] == 0).any()

    # No gait event of that heel is invented from the unknown stretch, none is lost beside it.
    t_lo, t_hi = xsens.loc[touched[0], "t_ns"], xsens.loc[touched[-1], "t_ns"]
    events = pd.read_parquet(trial / "events.parquet")
    heel = events[(events["source"] == "gait") & (events["kind"] == "lh")]
    assert not heel["t_ns"].between(t_lo, t_hi).any()
    frames = pd.read_parquet(trial / "frames.parquet")
    inside = frames["t_ns"].between(t_lo + 20_000_000, t_hi - 20_000_000)
    assert (frames.loc[inside, "lh"] == -1).all() and inside.sum() > 50

    [record] = sync["missing_values"]
    assert (record["channel"], record["count"], record["of"]) == ("foot contacts", 120, n)
    dropouts = findings["xsens_dropouts"]
    assert dropouts["message"] != "contacts usable throughout"
    assert "unknown contacts" in dropouts["message"]
    spans = [d for d in dropouts["measurements"]["dropouts"] if d["kind"] == "missing"]
    assert len(spans) == 1 and spans[0]["start_ns"] == t_lo  # labelling sees a dropout there
    expected = "FAIL" if record["pct"] > 10.0 else "WARN"  # the [missing_values_pct] limits
    assert findings["missing_values"]["verdict"] == expected
    assert (
        f"foot contacts missing in 120 of {n} Xsens frames" in findings["missing_values"]["message"]
    )


def test_inf_in_an_orientation_nulls_the_whole_quaternion(clean: Path, tmp_path: Path):
    raw = _copy_raw(clean, tmp_path)
    touched = corrupt_mvnx(
        raw / TRIAL / "xsens.mvnx", "orientation", "LeftFoot", range(100, 110), "inf", component=2
    )
    trial, sync, findings = _sync_and_label(raw)
    xsens = pd.read_parquet(trial / "xsens.parquet").set_index("frame")
    quaternion = [f"LeftFoot_orientation_q{j}" for j in range(4)]
    assert xsens.loc[touched, quaternion].isna().all().all()
    assert xsens[quaternion].isna().any(axis=1).sum() == 10
    assert [r["channel"] for r in sync["missing_values"]] == ["LeftFoot orientation"]
    assert findings["missing_values"]["verdict"] == "WARN"


def test_a_mostly_nan_channel_refuses_the_trial_in_one_line(clean: Path, tmp_path: Path):
    raw = _copy_raw(clean, tmp_path)
    n = _n_frames(clean)
    corrupt_mvnx(raw / TRIAL / "xsens.mvnx", "velocity", "RightFoot", range(0, n * 2 // 3))
    result = subprocess.run(
        [*CLI, "sync", str(raw), "--out", str(tmp_path / "synced"), "-q", "-j", "1"],
        capture_output=True,
        text=True,
        check=False,
    )
    assert result.returncode == 1, result.stdout + result.stderr
    assert "Traceback" not in result.stdout + result.stderr
    index = pd.read_parquet(tmp_path / "synced" / "index.parquet")
    [row] = index[index["trial"] == "T01"].to_dict("records")
    line = row["reasons"]  # the one line the summary shows
    assert row["status"] == "failed" and (index["status"] != "ok").all()
    assert "\n" not in line and "xsens.mvnx" in line and "S01/T01" in line
    assert f"RightFoot velocity: not a number in {n * 2 // 3} of {n} frames" in line
    assert line.endswith("more than 50% missing, refused (re-export the recording)")


def test_nan_velocity_commands_are_dropped_and_named(clean: Path, tmp_path: Path):
    raw = _copy_raw(clean, tmp_path)
    bag = raw / TRIAL / "walker.bag"
    seen = {"n": 0}

    def nan_some(rx: int, message: Any) -> list[tuple[int, Any]]:
        seen["n"] += 1
        if seen["n"] % 10 == 0:  # every tenth reference
            linear = replace(message.linear, x=math.nan)
            return [(rx, replace(message, linear=linear))]
        return [(rx, message)]

    bf.rewrite_ros1(bag, tmp_path / "walker.bag", "/walker/cmd_vel", nan_some)
    shutil.move(tmp_path / "walker.bag", bag)
    trial, sync, findings = _sync_and_label(raw)
    [record] = sync["missing_values"]
    assert (record["stream"], record["channel"], record["unit"]) == (
        "walker", "/walker/cmd_vel", "messages",
    )  # fmt: skip
    assert record["count"] == seen["n"] // 10 and record["of"] == seen["n"]
    frames = pd.read_parquet(trial / "frames.parquet")
    reference = pd.read_parquet(clean / "synced" / TRIAL / "frames.parquet")
    # The reference before each dropped message stays in force: no new null, no NaN.
    pd.testing.assert_series_equal(frames["v_ref"].isna(), reference["v_ref"].isna())
    events = pd.read_parquet(trial / "events.parquet")
    assert events.loc[events["source"] == "vel", "value"].notna().all()
    assert any("/walker/cmd_vel: not a number in" in w for w in sync["warnings"])
    assert findings["missing_values"]["verdict"] == "WARN"  # 10 %: not above the fail limit
    assert "/walker/cmd_vel missing in" in findings["missing_values"]["message"]


def test_nan_odometry_is_dropped_and_mostly_nan_refused(tmp_path: Path):
    recording = bf.walker_recording(n_frames=60)
    odom = [m for m in recording.messages if m.topic == "/walker/odom"]

    def with_nan(share: float) -> list[bf.Msg]:
        bad = {id(m) for m in odom[: int(len(odom) * share)]}
        return [
            replace(m, msg=bf.odom_msg(m.rx_ns, math.nan, 0.0)) if id(m) in bad else m
            for m in recording.messages
        ]

    path = bf.write_ros1(tmp_path / "some.bag", with_nan(0.2))
    walker = read_walker(path, AcquisitionConfig(), trial="S01/T01")
    assert walker.odom_v.size == len(odom) - int(len(odom) * 0.2)
    assert np.isfinite(walker.odom_v).all() and np.isfinite(walker.odom_w).all()
    [record] = walker.missing
    assert record.count == int(len(odom) * 0.2) and record.total == len(odom)
    assert any("dropped (odometry interpolated across them)" in w for w in walker.warnings)

    mostly = bf.write_ros1(tmp_path / "mostly.bag", with_nan(0.6))
    with pytest.raises(BagError, match=r"/walker/odom: not a number in \d+ of \d+ messages"):
        read_walker(mostly, AcquisitionConfig(), trial="S01/T01")


def test_read_mvnx_marks_nan_contacts_unknown(tmp_path: Path):
    path = tmp_path / "x.mvnx"
    truth = mf.write_mvnx(path, mf.MvnxSpec())
    corrupt_mvnx(path, "footContacts", "RightFoot_Toe", range(5, 9))
    recording = read_mvnx(path)
    assert recording.contact_unknown is not None
    assert recording.contact_unknown.sum() == 4 and recording.contact_unknown[5:9, 3].all()
    assert recording.contact_states is not None and not recording.contact_states[5:9, 3].any()
    contacts = recording.foot_contacts
    assert contacts is not None and contacts["RightFoot_Toe"].isna().sum() == 4
    np.testing.assert_array_equal(
        contacts[["LeftFoot_Heel", "LeftFoot_Toe", "RightFoot_Heel"]].to_numpy(bool),
        truth.contacts[:, :3],
    )
    clean = tmp_path / "clean.mvnx"
    mf.write_mvnx(clean, mf.MvnxSpec())
    again = read_mvnx(clean)
    assert again.contact_unknown is None and again.foot_contacts is not None
    assert all(str(t) == "bool" for t in again.foot_contacts.dtypes)


def test_empty_and_nan_cells_of_an_mvn_workbook_become_nulls(tmp_path: Path):
    import export_factory as ef
    import openpyxl

    from walkit_data.sync.folder_export import read_mvn_xlsx
    from walkit_data.sync.trial import xsens_from_recording

    path = tmp_path / "S01-T01.xlsx"
    ef.write_xlsx(path, 40)
    book = openpyxl.load_workbook(path)
    sheet = book["Segment Position"]
    header = [cell.value for cell in sheet[1]]
    column = header.index(f"{ef.display_name('Pelvis')} y") + 1
    for row in (5, 6, 7):  # frames 3, 4, 5 (row 1 is the header)
        sheet.cell(row=row, column=column).value = None  # an empty cell
    sheet.cell(row=20, column=column).value = "nan"  # MVN writes nan as text
    book.save(path)
    recording = read_mvn_xlsx(path, segments=("Pelvis", "LeftFoot", "RightFoot"))
    streams = xsens_from_recording(recording, path)
    bad = np.isnan(streams.channels["Pelvis_position_x"])
    assert np.flatnonzero(bad).tolist() == [3, 4, 5, 18]  # the whole vector at those frames
    assert np.isnan(streams.channels["Pelvis_position_z"])[bad].all()
    assert not np.isnan(streams.channels["Pelvis_velocity_x"]).any()
    [record] = streams.missing
    assert (record.channel, record.count, record.total, record.first) == (
        "Pelvis position",
        4,
        40,
        3,
    )
    assert any(
        w.startswith("Pelvis position: not a number in 4 of 40 frames") for w in streams.warnings
    )
