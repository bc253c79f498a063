"""A corpus of export layouts and trial namings: each is read correctly or refused in one line.

Every case builds its raw/ in code (a WALKit folder export from export_factory, renamed or
edited the way real exports differ), runs the sync stage and checks either what was read
against what was written, or that the refusal is one line naming the file and the reason.
"""

from __future__ import annotations

import json
import re
import shutil
from collections.abc import Callable
from dataclasses import dataclass
from pathlib import Path

import export_factory as ef
import mvnx_factory as mf
import numpy as np
import pandas as pd
import pytest

from walkit_data import contracts
from walkit_data.contracts import NS_PER_S
from walkit_data.errors import WalkitError
from walkit_data.sync import sync_acquisition
from walkit_data.sync.pipeline import SyncSummary

SCHEDULE_HEADER = "trial,circuit,direction,radius_m,speed_mps,repetition,lighting"


def _row(trial: str, circuit: str = "right-wide") -> str:
    direction = "right" if circuit.startswith("right") else "left"
    return f"{trial},{circuit},{direction},1.5,1.0,1,daylight"


def _export(raw: Path, **options: object) -> tuple[Path, dict[str, ef.TrialTruth]]:
    raw.mkdir(parents=True, exist_ok=True)
    return ef.write_export(raw, n_frames=12, **options)  # type: ignore[arg-type]


def _rename(folder: Path, old: str, new: str) -> None:
    (folder / old).rename(folder / new)


def _lab_names(trial: Path, t: int = 1, p: int = 1) -> None:
    """Today's names -> the lab's per-trial names (`gait_rgb_T1_P1.avi`)."""
    _rename(trial, "gait_rgb.avi", f"gait_rgb_T{t}_P{p}.avi")
    _rename(trial, "gait_rgb_time_stamps.txt", f"gait_rgb_time_stamps_T{t}_P{p}.txt")


def _unpad_depth(trial: Path) -> list[int]:
    """Depth names with nsec written as a plain integer; returns the stamps they mean.

    The stamps are moved (all by one offset, order kept) to start 1 ms into a second, so
    that the first frames' nsec have fewer than 9 digits.
    """
    pngs = sorted((trial / "gait_depth_registered").glob("*.png"))
    parsed = [(png, png.stem.split("_")) for png in pngs]
    values = [int(parts[-2]) * NS_PER_S + int(parts[-1]) for _, parts in parsed]
    shift = values[0] % NS_PER_S - 1_000_000
    meant = []
    for (png, parts), value in zip(parsed, values, strict=True):
        sec, nsec = divmod(value - shift, NS_PER_S)
        png.rename(png.with_name("_".join([*parts[:-2], str(sec), str(nsec)]) + ".png"))
        meant.append(value - shift)
    return sorted(meant)


def _workbooks(
    trial: Path, *, fc: bool = True, orientation: ef.OrientationKind = "quat", **kw: object
) -> dict[str, np.ndarray]:
    mvnx = trial / "source.mvnx"
    mf.write_mvnx(mvnx, mf.MvnxSpec(n_frames=24))
    books = ef.write_mvn_workbooks(
        mvnx,
        trial / "Xsens_Trial_1.xlsx",
        trial / "Xsens_Trial_1_FC.xlsx" if fc else None,
        orientation=orientation,
        **kw,  # type: ignore[arg-type]
    )
    mvnx.unlink()
    for old in trial.glob("*.mvnx"):
        old.unlink()
    return books


@dataclass
class Outcome:
    raw: Path
    out: Path
    summary: SyncSummary | None
    error: WalkitError | None

    def reasons(self) -> list[str]:
        assert self.summary is not None
        return [reason for r in self.summary.results for reason in r.reasons]

    def index(self) -> pd.DataFrame:
        return pd.read_parquet(self.out / contracts.INDEX_FILE)

    def sync_json(self, subject: str = "S01", trial: str = "T01") -> dict[str, object]:
        data = json.loads((self.out / subject / trial / contracts.SYNC_FILE).read_text())
        assert isinstance(data, dict)
        return data

    def frames(self, subject: str = "S01", trial: str = "T01") -> pd.DataFrame:
        return pd.read_parquet(self.out / subject / trial / contracts.FRAMES_FILE)


def _run(raw: Path, layout_file: Path | None = None) -> Outcome:
    out = raw.parent / "synced"
    try:
        summary = sync_acquisition(raw, out, show_progress=False, export_layout=layout_file)
    except WalkitError as exc:
        return Outcome(raw, out, None, exc)
    return Outcome(raw, out, summary, None)


def _refused(outcome: Outcome, pattern: str) -> None:
    """Refused: the run raised, or every trial failed, with one line matching `pattern`."""
    if outcome.error is not None:
        message = outcome.error.one_line()
    else:
        assert outcome.summary is not None and outcome.summary.ok == 0
        (message,) = outcome.reasons()
    assert "\n" not in message and re.search(pattern, message), message


# -- the cases -------------------------------------------------------------------------------


def case_todays_names(tmp: Path) -> None:
    _, truth = _export(tmp / "raw")
    outcome = _run(tmp / "raw")
    assert outcome.frames()["t_ns"].tolist() == truth["T01"].rgb_stamps_ns.tolist()


def case_lab_per_trial_names(tmp: Path) -> None:
    folder, truth = _export(tmp / "raw")
    _lab_names(folder / "T01")
    outcome = _run(tmp / "raw")
    frames = outcome.frames()
    assert frames["t_ns"].tolist() == truth["T01"].rgb_stamps_ns.tolist()
    assert frames["rgb_ref"].iloc[0] == "avi:gait_rgb_T1_P1.avi#0"


def case_unpadded_depth_nsec(tmp: Path) -> None:
    folder, _ = _export(tmp / "raw")
    meant = _unpad_depth(folder / "T01")
    assert any(len(p.stem.rsplit("_", 1)[1]) < 9 for p in folder.rglob("*.png"))
    from walkit_data.sync.folder_export import WalkitExport

    with WalkitExport(folder) as export:
        assert export.trial("T01").depth().stamps_ns.tolist() == meant
    assert _run(tmp / "raw").summary.ok == 1  # type: ignore[union-attr]


def case_unpadded_start_stamp(tmp: Path) -> None:
    folder, truth = _export(tmp / "raw")
    (stamp,) = (folder / "T01").glob("*.stamp")
    start = 1_614_163_462 * NS_PER_S + 1234
    stamp.rename(stamp.with_name("sync_1614163462_1234.stamp"))
    outcome = _run(tmp / "raw")
    assert outcome.sync_json()["xsens_start_ns"] == start
    del truth


def case_two_videos(tmp: Path) -> None:
    folder, _ = _export(tmp / "raw")
    shutil.copy(folder / "T01" / "gait_rgb.avi", folder / "T01" / "gait_rgb_T1_P1.avi")
    _refused(_run(tmp / "raw"), r"2 files match the video pattern .*gait_rgb\.avi, gait_rgb_T1_P1")


def case_two_stamp_files_txt(tmp: Path) -> None:
    folder, _ = _export(tmp / "raw")
    shutil.copy(folder / "T01" / "gait_rgb_time_stamps.txt", folder / "T01" / "gait_old.txt")
    _refused(
        _run(tmp / "raw"), r"video_stamps pattern '\*\*/\*gait\*\.txt': gait_old\.txt, gait_rgb"
    )


def case_depth_nsec_ten_digits(tmp: Path) -> None:
    folder, _ = _export(tmp / "raw")
    (png, *_) = sorted((folder / "T01" / "gait_depth_registered").glob("*.png"))
    png.rename(png.with_name(png.stem + "0.png"))
    _refused(_run(tmp / "raw"), r"\.png: depth file name does not match .*at most 9 digits")


def case_depth_nsec_meant_as_fraction(tmp: Path) -> None:
    # A writer that meant `_5_1` as 5.1 s: the names' order then contradicts their index.
    folder, _ = _export(tmp / "raw")
    for png in sorted((folder / "T01" / "gait_depth_registered").glob("*.png")):
        *head, sec, nsec = png.stem.split("_")
        png.rename(png.with_name("_".join([*head, sec, nsec.rstrip("0") or "0"]) + ".png"))
    outcome = _run(tmp / "raw")
    if outcome.summary is not None and outcome.summary.ok:
        pytest.skip("these random stamps happen to keep their order")  # pragma: no cover
    _refused(outcome, r"run against their frame index")


def case_depth_folder_without_gait(tmp: Path) -> None:
    folder, _ = _export(tmp / "raw")
    _rename(folder / "T01", "gait_depth_registered", "depth_registered")
    outcome = _run(tmp / "raw")
    assert outcome.frames()["depth_ref"].isna().all()
    (warning,) = [w for w in outcome.sync_json()["warnings"] if "depth" in w]  # type: ignore[attr-defined]
    assert re.match(
        r"no depth frame: no file matches \*\*/\*gait\*/\*\*/\*\.png \(12 other", warning
    )


def case_mvn_and_fc_workbooks(tmp: Path) -> None:
    folder, _ = _export(tmp / "raw", xsens=None)
    books = _workbooks(folder / "T01")
    outcome = _run(tmp / "raw")
    xsens = pd.read_parquet(outcome.out / "S01" / "T01" / contracts.XSENS_FILE)
    written = books["contacts"]
    np.testing.assert_array_equal(xsens[list(contracts.CONTACT_COLUMNS)].to_numpy(), written)
    np.testing.assert_allclose(
        xsens["Pelvis_orientation_q0"].to_numpy(), books["orientation"][:, 0], atol=1e-12
    )
    assert outcome.sync_json()["xsens"]["contacts"] == "Xsens_Trial_1_FC.xlsx"  # type: ignore[index]


def case_mvnx_beside_workbooks(tmp: Path) -> None:
    folder, truth = _export(tmp / "raw")  # S01-T01.mvnx
    mvnx = folder / "T01" / "S01-T01.mvnx"
    shutil.copy(mvnx, tmp / "keep.mvnx")
    _workbooks(folder / "T01")  # removes the .mvnx files
    shutil.copy(tmp / "keep.mvnx", mvnx)
    sync = _run(tmp / "raw").sync_json()
    assert sync["xsens"]["contacts"] == "S01-T01.mvnx"  # type: ignore[index]
    assert sync["xsens"]["frames"] == truth["T01"].mvnx.n_frames  # type: ignore[index, union-attr]
    warnings = [w for w in sync["warnings"] if "not read" in w or "ignored" in w]  # type: ignore[attr-defined]
    assert warnings == [
        "xsens: Xsens_Trial_1.xlsx not read: S01-T01.mvnx is",
        "xsens: Xsens_Trial_1_FC.xlsx ignored: the MVNX carries the foot contacts",
    ]


def case_only_the_fc_workbook(tmp: Path) -> None:
    folder, _ = _export(tmp / "raw", xsens=None)
    _workbooks(folder / "T01")
    (folder / "T01" / "Xsens_Trial_1.xlsx").unlink()
    _refused(
        _run(tmp / "raw"), r"no Xsens export .*; Xsens_Trial_1_FC\.xlsx holds foot contacts only"
    )


def case_fc_other_frames(tmp: Path) -> None:
    folder, _ = _export(tmp / "raw", xsens=None)
    _workbooks(folder / "T01", contacts_frames=slice(0, 12))
    _refused(_run(tmp / "raw"), r"_FC\.xlsx: foot contacts for frames 0\.\.11 \(12\) but .*Trial_1")


def case_fc_missing_a_column(tmp: Path) -> None:
    folder, _ = _export(tmp / "raw", xsens=None)
    _workbooks(folder / "T01", contact_headers=("Left Heel", "Left Toe", "Right Heel", "Right"))
    _refused(_run(tmp / "raw"), r"_FC\.xlsx: no sheet with the four foot-contact columns")


def case_fc_headers_spelled_otherwise(tmp: Path) -> None:
    folder, _ = _export(tmp / "raw", xsens=None)
    books = _workbooks(
        folder / "T01", contact_headers=("Left Heel", "left toe", "RIGHT_FOOT_HEEL", "RightToe")
    )
    xsens = pd.read_parquet(_run(tmp / "raw").out / "S01" / "T01" / contracts.XSENS_FILE)
    np.testing.assert_array_equal(
        xsens[list(contracts.CONTACT_COLUMNS)].to_numpy(), books["contacts"]
    )


def case_euler_only_without_contacts(tmp: Path) -> None:
    folder, _ = _export(tmp / "raw", xsens=None)
    books = _workbooks(folder / "T01", fc=False, orientation="euler")
    outcome = _run(tmp / "raw")
    xsens = pd.read_parquet(outcome.out / "S01" / "T01" / contracts.XSENS_FILE)
    q = xsens[[f"Pelvis_orientation_q{k}" for k in range(4)]].to_numpy()
    written = books["orientation"][:, :4]
    written = written / np.linalg.norm(written, axis=1, keepdims=True)  # the factory's are not
    # the same rotation (q and -q are one): |<q, q'>| = 1
    np.testing.assert_allclose(np.abs(np.sum(q * written, axis=1)), 1.0, atol=1e-9)
    assert (xsens[list(contracts.CONTACT_COLUMNS)] == -1).all().all()
    sync = outcome.sync_json()
    assert sync["xsens"]["contacts"] is None  # type: ignore[index]
    assert any("no foot contacts" in w for w in sync["warnings"])  # type: ignore[attr-defined]


def case_workbook_without_frame_rate(tmp: Path) -> None:
    folder, _ = _export(tmp / "raw", xsens=None)
    _workbooks(folder / "T01", frame_rate_in_info=False)
    sync = _run(tmp / "raw").sync_json()
    assert sync["xsens"]["rate_hz"] == 60.0  # type: ignore[index]
    assert any("assumed 60 Hz" in w for w in sync["warnings"])  # type: ignore[attr-defined]


def case_layout_in_acquisition_toml(tmp: Path) -> None:
    folder, truth = _export(tmp / "raw")
    trial = folder / "T01"
    (trial / "cam").mkdir()
    _rename(trial, "gait_rgb.avi", "cam/lower.avi")
    _rename(trial, "gait_rgb_time_stamps.txt", "cam/lower.stamps")
    (tmp / "raw" / contracts.ACQUISITION_FILE).write_text(
        '[export]\nvideo = "cam/*.avi"\nvideo_stamps = ["cam/*.stamps"]\n'
    )
    frames = _run(tmp / "raw").frames()
    assert frames["t_ns"].tolist() == truth["T01"].rgb_stamps_ns.tolist()
    assert frames["rgb_ref"].iloc[3] == "avi:cam/lower.avi#3"


def case_unknown_export_key(tmp: Path) -> None:
    _export(tmp / "raw")
    (tmp / "raw" / contracts.ACQUISITION_FILE).write_text('[export]\nvdeo = "*.avi"\n')
    _refused(_run(tmp / "raw"), r"acquisition\.toml: unknown key 'vdeo' in \[export\] .*'video'")


def case_export_value_not_a_pattern(tmp: Path) -> None:
    _export(tmp / "raw")
    (tmp / "raw" / contracts.ACQUISITION_FILE).write_text("[export]\nvideo = 3\n")
    _refused(_run(tmp / "raw"), r"\[export\] video must be a pattern or a list of them")


def case_depth_name_without_nsec(tmp: Path) -> None:
    _export(tmp / "raw")
    layout = tmp / "layout.toml"
    layout.write_text('[export]\ndepth_name = "*_<sec>.png"\n')
    _refused(_run(tmp / "raw", layout), r"depth_name must be one file-name pattern holding <sec>")


def case_export_layout_file(tmp: Path) -> None:
    folder, truth = _export(tmp / "raw")
    trial = folder / "T01"
    for png in (trial / "gait_depth_registered").glob("*.png"):
        *_, sec, nsec = png.stem.split("_")
        png.rename(png.with_name(f"depth-{sec}.{nsec}.png"))
    _rename(trial, "gait_depth_registered", "depth")
    layout = tmp / "layout.toml"
    layout.write_text('depth = "depth/*.png"\ndepth_name = "depth-<sec>.<nsec>.png"\n')
    frames = _run(tmp / "raw", layout).frames()
    assert frames["depth_ref"].notna().all()
    assert frames["depth_ref"].iloc[0].startswith("png:depth/depth-")
    del truth


def case_participant_and_trial_names(tmp: Path) -> None:
    _export(tmp / "raw", participant="Participant_1", trials=("Trial_1", "Trial_2"))
    outcome = _run(tmp / "raw")
    index = outcome.index()
    assert index[["subject", "trial", "source_subject", "source_trial"]].values.tolist() == [
        ["S01", "T01", "Participant_1", "Trial_1"],
        ["S01", "T02", "Participant_1", "Trial_2"],
    ]
    assert index["path"].tolist() == ["S01/T01", "S01/T02"]
    assert index["source_path"].tolist() == ["Participant_1/Trial_1", "Participant_1/Trial_2"]
    assert outcome.sync_json("S01", "T02")["source"] == {
        "subject": "Participant_1",
        "trial": "Trial_2",
    }


def case_p01_and_subject3_zip(tmp: Path) -> None:
    _export(tmp / "raw", participant="P01", trials=("1",))
    _export(tmp / "raw", participant="subject3", trials=("trial03",), as_zip=True)
    index = _run(tmp / "raw").index()
    assert index[["subject", "trial", "status"]].values.tolist() == [
        ["S01", "T01", "ok"],
        ["S03", "T03", "ok"],
    ]
    assert index["source_path"].tolist() == ["P01/1", "subject3.zip!/subject3/trial03"]


def case_two_trials_one_name(tmp: Path) -> None:
    _export(tmp / "raw", participant="Participant_1", trials=("Trial_1", "T01"))
    _refused(_run(tmp / "raw"), r"trial folders 'T01' and 'Trial_1' both map to T01")


def case_two_subjects_one_name(tmp: Path) -> None:
    _export(tmp / "raw", participant="S01")
    _export(tmp / "raw", participant="Participant_1", as_zip=True)
    _refused(
        _run(tmp / "raw"),
        r"subjects '(Participant_1|S01)' and '(S01|Participant_1)' both map to S01",
    )


def case_trial_without_number(tmp: Path) -> None:
    _export(tmp / "raw", participant="S01", trials=("Trial_A",))
    _refused(_run(tmp / "raw"), r"trial folder 'Trial_A' holds no single trial number")


def case_trial_with_two_numbers(tmp: Path) -> None:
    _export(tmp / "raw", participant="S01", trials=("Trial_1_v2",))
    _refused(_run(tmp / "raw"), r"trial folder 'Trial_1_v2' holds no single trial number")


def schedule_keyed(tmp: Path, key: str) -> None:
    folder, _ = _export(tmp / "raw", participant="Participant_1", trials=("Trial_1",))
    (folder / "schedule.csv").write_text(f"{SCHEDULE_HEADER}\n{_row(key, 'left-tight')}\n")
    index = _run(tmp / "raw").index()
    assert index[["trial", "circuit", "direction", "status"]].values.tolist() == [
        ["T01", "left-tight", "left", "ok"]
    ]


def case_schedule_keyed_t01(tmp: Path) -> None:
    schedule_keyed(tmp, "T01")


def case_schedule_keyed_trial_n(tmp: Path) -> None:
    schedule_keyed(tmp, "Trial_1")


def case_schedule_keyed_number(tmp: Path) -> None:
    schedule_keyed(tmp, "1")


def case_schedule_row_without_trial(tmp: Path) -> None:
    # Issue 25: the reason and the index name the row as the lab wrote it (`Trial_2`) and the
    # lab's folder, not a made-up `Participant_1/T02`.
    folder, _ = _export(tmp / "raw", participant="Participant_1", trials=("Trial_1",))
    (folder / "schedule.csv").write_text(
        f"{SCHEDULE_HEADER}\n{_row('Trial_1')}\n{_row('Trial_2')}\n"
    )
    outcome = _run(tmp / "raw")
    index = outcome.index().set_index("trial")
    assert index.loc["T01", "status"] == "ok" and index.loc["T02", "status"] == "failed"
    reason = index.loc["T02", "reasons"]
    assert re.fullmatch(
        rf"row 'Trial_2' \(line 3\) of {re.escape(str(folder))}/schedule\.csv matches no trial "
        rf"folder of {re.escape(str(folder))} \(trials: Trial_1\)",
        reason,
    ), reason
    assert "T02" not in reason
    assert index.loc["T02", ["source_subject", "source_trial", "source_path"]].tolist() == [
        "Participant_1", "Trial_2", "Participant_1/Trial_2",
    ]  # fmt: skip
    assert outcome.summary is not None and not outcome.summary.all_ok


def case_trial_without_schedule_row(tmp: Path) -> None:
    folder, _ = _export(tmp / "raw", participant="Participant_1", trials=("Trial_1", "Trial_2"))
    (folder / "schedule.csv").write_text(f"{SCHEDULE_HEADER}\n{_row('Trial_1')}\n")
    index = _run(tmp / "raw").index().set_index("trial")
    assert index.loc["T01", "status"] == "ok"
    assert index.loc["T02", "status"] == "failed"
    assert re.search(r"no row of .*schedule\.csv matches trial 'Trial_2' \(T02; rows: Trial_1\)",
                     index.loc["T02", "reasons"])  # fmt: skip
    assert np.isnan(index.loc["T02", "speed_mps"])


def case_schedule_unknown_circuit(tmp: Path) -> None:
    folder, _ = _export(tmp / "raw")
    (folder / "schedule.csv").write_text(f"{SCHEDULE_HEADER}\n{_row('T01', 'figure-eight')}\n")
    _refused(_run(tmp / "raw"), r"schedule\.csv: line 2: unknown circuit 'figure-eight'")


def case_schedule_without_rows(tmp: Path) -> None:
    folder, _ = _export(tmp / "raw")
    (folder / "schedule.csv").write_text(f"{SCHEDULE_HEADER}\n")
    _refused(_run(tmp / "raw"), r"schedule\.csv: schedule has no rows")


def case_schedule_two_rows_one_trial(tmp: Path) -> None:
    folder, _ = _export(tmp / "raw")
    (folder / "schedule.csv").write_text(f"{SCHEDULE_HEADER}\n{_row('T01')}\n{_row('Trial_1')}\n")
    _refused(_run(tmp / "raw"), r"line 3: trial 'Trial_1' is trial 'T01' again")


def case_schedule_beside_a_zip(tmp: Path) -> None:
    _export(tmp / "raw", participant="Participant_1", as_zip=True)
    (tmp / "raw" / "S01").mkdir()
    (tmp / "raw" / "S01" / "schedule.csv").write_text(f"{SCHEDULE_HEADER}\n{_row('1')}\n")
    index = _run(tmp / "raw").index()
    assert index[["subject", "trial", "circuit", "status"]].values.tolist() == [
        ["S01", "T01", "right-wide", "ok"]
    ]


# -- issue 25: lab files as labs keep them ----------------------------------------------------


def case_files_in_subfolders(tmp: Path) -> None:
    # The lab's scripts find a trial's files at any depth; so does the default layout.
    folder, truth = _export(tmp / "raw")
    trial = folder / "T01"
    (trial / "Xsens" / "exports").mkdir(parents=True)
    (trial / "rgb").mkdir()
    _rename(trial, "S01-T01.mvnx", "Xsens/exports/S01-T01.mvnx")
    _rename(trial, "gait_rgb.avi", "rgb/gait_rgb.avi")
    _rename(trial, "gait_rgb_time_stamps.txt", "rgb/gait_rgb_time_stamps.txt")
    outcome = _run(tmp / "raw")
    frames = outcome.frames()
    assert frames["t_ns"].tolist() == truth["T01"].rgb_stamps_ns.tolist()
    assert frames["rgb_ref"].iloc[0] == "avi:rgb/gait_rgb.avi#0"
    sync = outcome.sync_json()
    assert sync["xsens"]["frames"] == truth["T01"].mvnx.n_frames  # type: ignore[index, union-attr]
    assert sync["xsens"]["contacts"] == "Xsens/exports/S01-T01.mvnx"  # type: ignore[index]


def case_two_files_for_one_role_at_different_depths(tmp: Path) -> None:
    folder, _ = _export(tmp / "raw")
    trial = folder / "T01"
    (trial / "backup").mkdir()
    shutil.copy(trial / "S01-T01.mvnx", trial / "backup" / "S01-T01.mvnx")
    _refused(
        _run(tmp / "raw"),
        r"2 files match the xsens pattern '\*\*/\*\.mvnx': S01-T01\.mvnx, backup/S01-T01\.mvnx",
    )


def case_mixed_case_names(tmp: Path) -> None:
    # Patterns match case-insensitively: `Gait RGB T1 P1.AVI` is `*gait*.avi`.
    folder, truth = _export(tmp / "raw")
    trial = folder / "T01"
    _rename(trial, "gait_rgb.avi", "Gait RGB T1 P1.AVI")
    _rename(trial, "gait_rgb_time_stamps.txt", "Gait_RGB_Time_Stamps.TXT")
    _rename(trial, "S01-T01.mvnx", "S01-T01.MVNX")
    _rename(trial, "gait_depth_registered", "Gait_Depth_Registered")
    for png in (trial / "Gait_Depth_Registered").glob("*.png"):
        png.rename(png.with_suffix(".PNG"))
    (stamp,) = trial.glob("*.stamp")
    stamp.rename(stamp.with_name(stamp.name.upper()))
    outcome = _run(tmp / "raw")
    frames = outcome.frames()
    assert frames["t_ns"].tolist() == truth["T01"].rgb_stamps_ns.tolist()
    assert frames["rgb_ref"].iloc[0] == "avi:Gait RGB T1 P1.AVI#0"
    assert frames["depth_ref"].notna().all()
    assert outcome.sync_json()["xsens"]["contacts"] == "S01-T01.MVNX"  # type: ignore[index]


def case_character_classes(tmp: Path) -> None:
    # `[...]` in a layout file: `[0-9]` picks the numbered take, not the `_x` copy beside it.
    folder, truth = _export(tmp / "raw")
    trial = folder / "T01"
    _rename(trial, "gait_rgb.avi", "Gait_rgb_1.avi")
    shutil.copy(trial / "Gait_rgb_1.avi", trial / "gait_rgb_x.avi")
    _refused(_run(tmp / "raw"), r"2 files match the video pattern '\*\*/\*gait\*\.avi'")
    layout = tmp / "layout.toml"
    layout.write_text('video = "[Gg]ait_rgb_[0-9].avi"\n')
    frames = _run(tmp / "raw", layout).frames()
    assert frames["rgb_ref"].iloc[0] == "avi:Gait_rgb_1.avi#0"
    assert frames["t_ns"].tolist() == truth["T01"].rgb_stamps_ns.tolist()
    layout.write_text('video = "[!Gg]ait_rgb_?.avi"\n')  # a negated class excludes
    shutil.rmtree(tmp / "synced")
    _refused(_run(tmp / "raw", layout), r"missing video: no file matches \[!Gg\]ait_rgb_\?\.avi")


def case_layout_file_with_bom(tmp: Path) -> None:
    folder, truth = _export(tmp / "raw")
    _rename(folder / "T01", "gait_rgb.avi", "lower.avi")
    layout = tmp / "layout.toml"
    layout.write_bytes(b"\xef\xbb\xbf" + b'video = "lower.avi"\r\n')  # Notepad's UTF-8
    frames = _run(tmp / "raw", layout).frames()
    assert frames["t_ns"].tolist() == truth["T01"].rgb_stamps_ns.tolist()


def _schedule_format(outcome: Outcome) -> str:
    formats = outcome.sync_json()["text_formats"]
    assert isinstance(formats, dict)
    return str(formats["schedule"]["format"])


def case_schedule_excel_csv_utf8(tmp: Path) -> None:
    # Excel's "CSV UTF-8": a byte order mark and CRLF line ends.
    folder, _ = _export(tmp / "raw", participant="Participant_1", trials=("Trial_1",))
    text = f"{SCHEDULE_HEADER}\r\n{_row('Trial_1', 'left-tight')}\r\n"
    (folder / "schedule.csv").write_bytes(b"\xef\xbb\xbf" + text.encode())
    outcome = _run(tmp / "raw")
    index = outcome.index()
    assert index[["trial", "circuit", "status"]].values.tolist() == [["T01", "left-tight", "ok"]]
    assert _schedule_format(outcome) == "UTF-8 with BOM, CRLF, ','-separated, decimal point"
    assert outcome.sync_json()["text_formats"]["schedule"]["file"] == "Participant_1/schedule.csv"  # type: ignore[index]


def case_schedule_semicolons_and_decimal_commas(tmp: Path) -> None:
    # Saved in a Portuguese locale: `;` between cells, decimal commas, in Windows-1252.
    folder, _ = _export(tmp / "raw", participant="Participant_1", trials=("Trial_1",))
    text = (
        "Trial;Circuit;Direction;Radius_m;Speed_mps;Repetition;Lighting\r\n"
        "Trial_1;left-wide;left;1,5;0,7;1;iluminação\r\n"
    )
    (folder / "schedule.csv").write_bytes(text.encode("cp1252"))
    outcome = _run(tmp / "raw")
    index = outcome.index()
    assert index[["trial", "circuit", "speed_mps", "status"]].values.tolist() == [
        ["T01", "left-wide", 0.7, "ok"]
    ]
    schedule = outcome.sync_json()["schedule"]
    assert schedule["radius_m"] == 1.5 and schedule["lighting"] == "iluminação"  # type: ignore[index]
    assert _schedule_format(outcome) == "Windows-1252, CRLF, ';'-separated, decimal comma"


def case_schedule_tab_separated(tmp: Path) -> None:
    folder, _ = _export(tmp / "raw", participant="Participant_1", trials=("Trial_1",))
    rows = [SCHEDULE_HEADER, _row("1", "right-tight")]
    (folder / "schedule.csv").write_text("\n".join(r.replace(",", "\t") for r in rows) + "\n")
    outcome = _run(tmp / "raw")
    assert outcome.index()["circuit"].tolist() == ["right-tight"]
    assert _schedule_format(outcome) == "UTF-8, LF, tab-separated, decimal point"


def case_schedule_header_missing_a_column(tmp: Path) -> None:
    folder, _ = _export(tmp / "raw")
    header = SCHEDULE_HEADER.replace("speed_mps", "speed")
    (folder / "schedule.csv").write_text(f"{header}\n{_row('T01')}\n")
    _refused(
        _run(tmp / "raw"),
        r"schedule\.csv: the header has no speed_mps column \(read as UTF-8, LF, ','-separated, "
        r"decimal point; columns: trial, circuit, direction, radius_m, speed, repetition",
    )


def case_stamps_txt_with_bom(tmp: Path) -> None:
    folder, truth = _export(tmp / "raw")
    stamps = folder / "T01" / "gait_rgb_time_stamps.txt"
    stamps.write_bytes(b"\xef\xbb\xbf" + stamps.read_text().replace("\n", "\r\n").encode())
    outcome = _run(tmp / "raw")
    assert outcome.frames()["t_ns"].tolist() == truth["T01"].rgb_stamps_ns.tolist()
    assert outcome.sync_json()["text_formats"]["video_stamps"] == {  # type: ignore[index]
        "file": "gait_rgb_time_stamps.txt",
        "format": "UTF-8 with BOM, CRLF, white space-separated, decimal point",
    }


def case_stamps_txt_with_decimal_commas(tmp: Path) -> None:
    folder, truth = _export(tmp / "raw")
    stamps = folder / "T01" / "gait_rgb_time_stamps.txt"
    stamps.write_text(stamps.read_text().replace(".", ","))
    outcome = _run(tmp / "raw")
    assert outcome.frames()["t_ns"].tolist() == truth["T01"].rgb_stamps_ns.tolist()
    formats = outcome.sync_json()["text_formats"]
    assert formats["video_stamps"]["format"] == "UTF-8, LF, white space-separated, decimal comma"  # type: ignore[index]


def case_stamps_txt_semicolon_separated_ns(tmp: Path) -> None:
    folder, truth = _export(tmp / "raw", stamp_style="ns")
    stamps = folder / "T01" / "gait_rgb_time_stamps.txt"
    stamps.write_text(";".join(stamps.read_text().split()) + "\n")
    outcome = _run(tmp / "raw")
    assert outcome.frames()["t_ns"].tolist() == truth["T01"].rgb_stamps_ns.tolist()
    formats = outcome.sync_json()["text_formats"]
    assert formats["video_stamps"]["format"] == "UTF-8, LF, ';'-separated, decimal point"  # type: ignore[index]


def case_contacts_workbook_with_title_rows(tmp: Path) -> None:
    # A title and a blank row above the FC workbook's header, and above each MVN sheet's.
    folder, _ = _export(tmp / "raw", xsens=None)
    titles = (("Participant 1 - Trial 1 - foot contacts",), (), ("exported 2021-02-24",))
    books = _workbooks(folder / "T01", title_rows=titles, mvn_title_rows=titles[:2])
    outcome = _run(tmp / "raw")
    xsens = pd.read_parquet(outcome.out / "S01" / "T01" / contracts.XSENS_FILE)
    np.testing.assert_array_equal(
        xsens[list(contracts.CONTACT_COLUMNS)].to_numpy(), books["contacts"]
    )
    assert outcome.sync_json()["xsens"]["contacts"] == "Xsens_Trial_1_FC.xlsx"  # type: ignore[index]


def case_contacts_header_too_far_down(tmp: Path) -> None:
    folder, _ = _export(tmp / "raw", xsens=None)
    _workbooks(folder / "T01", title_rows=tuple(("note",) for _ in range(25)))
    _refused(
        _run(tmp / "raw"),
        r"Xsens_Trial_1_FC\.xlsx: no sheet with the four foot-contact columns .* in its first "
        r"20 rows",
    )


CASES: dict[str, Callable[[Path], None]] = {
    name.removeprefix("case_"): function
    for name, function in sorted(globals().items())
    if name.startswith("case_") and callable(function)
}


@pytest.mark.parametrize("case", sorted(CASES))
def test_corpus_case(case: str, tmp_path: Path) -> None:
    CASES[case](tmp_path)
