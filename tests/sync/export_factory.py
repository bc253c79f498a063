"""Test-side builder of WALKit folder exports (folder or per-participant zip) with known truth."""

from __future__ import annotations

import re
import shutil
import zipfile
from dataclasses import dataclass, field
from pathlib import Path
from typing import Literal

import cv2
import mvnx_factory as mf
import numpy as np

from walkit_data.contracts import NS_PER_S

SHEET_COMPONENTS = {
    "Segment Orientation - Quat": ("orientation", ("q0", "q1", "q2", "q3")),
    "Segment Position": ("position", ("x", "y", "z")),
    "Segment Velocity": ("velocity", ("x", "y", "z")),
    "Segment Angular Velocity": ("angularVelocity", ("x", "y", "z")),
}


def display_name(segment: str) -> str:
    """MVN Excel column label of a segment: RightUpperLeg -> 'Right Upper Leg'."""
    return re.sub(r"(?<=[a-z])(?=[A-Z])", " ", segment)


@dataclass
class TrialTruth:
    """What one written trial holds."""

    trial_id: str
    start_ns: int
    rgb_stamps_ns: np.ndarray  # stamps of the frames that have both a stamp and a frame
    rgb_frames: list[np.ndarray]  # RGB, as written
    depth_stamps_ns: np.ndarray
    depth_frames: list[np.ndarray]
    depth_files: list[str]  # relative to the trial folder
    xsens_kind: str | None
    mvnx: mf.MvnxTruth | None = None
    xlsx: dict[str, np.ndarray] = field(default_factory=dict)  # channel -> (n, width)
    xlsx_frames: np.ndarray | None = None


def _stamp_text(stamp_ns: int, style: str) -> str:
    if style == "ns":
        return str(stamp_ns)
    sec, nsec = divmod(stamp_ns, NS_PER_S)
    return f"{sec}.{nsec:09d}"


def write_xlsx(
    path: Path, n_frames: int, *, rate: int = 60, seed: int = 0
) -> dict[str, np.ndarray]:
    """Write an MVN Excel export (General Information + segment sheets); return the values."""
    import openpyxl

    rng = np.random.default_rng(seed)
    segments = mf.FULL_BODY_SEGMENTS
    workbook = openpyxl.Workbook(write_only=True)
    info = workbook.create_sheet("General Information")
    info.append(["Label", "walkit"])
    info.append(["Frame Rate", rate])
    info.append(["Configuration", "FullBody"])
    values: dict[str, np.ndarray] = {}
    for sheet_name, (channel, components) in SHEET_COMPONENTS.items():
        sheet = workbook.create_sheet(sheet_name)
        sheet.append(["Frame", *[f"{display_name(s)} {c}" for s in segments for c in components]])
        data = rng.integers(-3_000_000, 3_000_000, size=(n_frames, len(segments) * len(components)))
        data = data.astype(np.float64) / 1e6
        for frame in range(n_frames):
            sheet.append([frame, *data[frame].tolist()])
        values[channel] = data
    workbook.create_sheet("Markers").append(["Frame", "Marker"])
    workbook.save(path)
    return values


def write_export(
    root: Path,
    *,
    participant: str = "S01",
    trials: tuple[str, ...] = ("T01",),
    n_frames: int = 10,
    size: tuple[int, int] = (32, 24),
    codec: str = "FFV1",
    xsens: Literal["mvnx", "xlsx"] | None = "mvnx",
    as_zip: bool = False,
    extra_stamps: int = 0,
    missing_stamps: int = 0,
    stamp_style: Literal["seconds", "ns"] = "seconds",
    depth_index: bool = True,
    mvnx_spec: mf.MvnxSpec | None = None,
    seed: int = 0,
) -> tuple[Path, dict[str, TrialTruth]]:
    """Write one participant's export under `root`; return its path (folder or zip) and truth."""
    rng = np.random.default_rng(seed)
    folder = root / participant
    truths: dict[str, TrialTruth] = {}
    width, height = size
    for number, trial in enumerate(trials):
        trial_dir = folder / trial
        depth_dir = trial_dir / "gait_depth_registered"
        depth_dir.mkdir(parents=True)
        start_ns = 1_614_163_462_000_000_000 + number * 120 * NS_PER_S + int(rng.integers(0, 10**9))
        (trial_dir / f"sync_{start_ns // NS_PER_S}_{start_ns % NS_PER_S:09d}.stamp").write_text("")
        period = NS_PER_S / 30.0
        stamps = (
            start_ns
            + 25_000_000
            + np.round(np.arange(n_frames) * period + rng.normal(0, 2e6, n_frames)).astype(np.int64)
        )
        written_stamps = list(stamps[: n_frames - missing_stamps])
        written_stamps += [int(stamps[-1]) + (k + 1) * int(period) for k in range(extra_stamps)]
        (trial_dir / "gait_rgb_time_stamps.txt").write_text(
            "\n".join(_stamp_text(int(s), stamp_style) for s in written_stamps) + "\n"
        )
        writer = cv2.VideoWriter(
            str(trial_dir / "gait_rgb.avi"), cv2.VideoWriter_fourcc(*codec), 30.0, (width, height)
        )
        assert writer.isOpened(), codec
        frames = []
        for _ in range(n_frames):
            frame = rng.integers(0, 256, size=(height, width, 3), dtype=np.uint8)
            writer.write(cv2.cvtColor(frame, cv2.COLOR_RGB2BGR))
            frames.append(frame)
        writer.release()
        depth_frames, depth_files, depth_stamps = [], [], []
        for k in range(n_frames):
            stamp = int(stamps[k]) + int(rng.integers(1_000_000, 3_000_000))
            image = rng.integers(0, 8000, size=(height, width), dtype=np.uint16)
            index = f"{k:05d}_" if depth_index else ""
            name = (
                f"gait_depth_registered_{index}{stamp // NS_PER_S:010d}_{stamp % NS_PER_S:09d}.png"
            )
            assert cv2.imwrite(str(depth_dir / name), image)
            depth_frames.append(image)
            depth_files.append(f"gait_depth_registered/{name}")
            depth_stamps.append(stamp)
        # The upper camera and calibration files are part of real exports; readers ignore them.
        (trial_dir / "posture_rgb_time_stamps.txt").write_text("1.0\n")
        (trial_dir / "camera_info" / "gait_rgb").mkdir(parents=True)
        (trial_dir / "camera_info" / "gait_rgb" / "camera_info.xml").write_text("<opencv_storage/>")
        n_valid = min(n_frames, len(written_stamps))
        truth = TrialTruth(
            trial_id=trial,
            start_ns=start_ns,
            rgb_stamps_ns=np.asarray(written_stamps[:n_valid], dtype=np.int64),
            rgb_frames=frames[:n_valid],
            depth_stamps_ns=np.asarray(depth_stamps, dtype=np.int64),
            depth_frames=depth_frames,
            depth_files=depth_files,
            xsens_kind=xsens,
        )
        if xsens == "mvnx":
            truth.mvnx = mf.write_mvnx(
                trial_dir / f"{participant}-{trial}.mvnx",
                mvnx_spec or mf.MvnxSpec(n_frames=2 * n_frames),
            )
        elif xsens == "xlsx":
            truth.xlsx = write_xlsx(trial_dir / f"{participant}-{trial}.xlsx", 40, seed=seed)
            truth.xlsx_frames = np.arange(40)
        truths[trial] = truth
    if not as_zip:
        return folder, truths
    archive = root / f"{participant}.zip"
    with zipfile.ZipFile(archive, "w", compression=zipfile.ZIP_DEFLATED) as zf:
        for path in sorted(folder.rglob("*")):
            if path.is_file():
                zf.write(path, path.relative_to(root).as_posix())
    shutil.rmtree(folder)
    return archive, truths


# -- the lab's own layout, built from a simulated subject ---------------------------------------

LAB_SEGMENTS = ("Pelvis", "LeftFoot", "RightFoot")
_LAB_SHEETS = {
    "Segment Position": ("position", ("x", "y", "z")),
    "Segment Velocity": ("velocity", ("x", "y", "z")),
    "Segment Angular Velocity": ("angularVelocity", ("x", "y", "z")),
}
ContactsKind = Literal["fc", "none"]
OrientationKind = Literal["quat", "euler"]


def quaternion_to_euler_deg(q: np.ndarray) -> np.ndarray:
    """(n, 4) q0..q3 -> (n, 3) x roll, y pitch, z yaw in degrees (z-y-x), MVN's Euler sheet."""
    w, x, y, z = (q / np.linalg.norm(q, axis=1, keepdims=True)).T
    roll = np.arctan2(2 * (w * x + y * z), 1 - 2 * (x * x + y * y))
    pitch = np.arcsin(np.clip(2 * (w * y - z * x), -1.0, 1.0))
    yaw = np.arctan2(2 * (w * z + x * y), 1 - 2 * (y * y + z * z))
    return np.rad2deg(np.column_stack([roll, pitch, yaw]))


def write_mvn_workbooks(
    mvnx: Path,
    workbook: Path,
    contacts_workbook: Path | None,
    *,
    orientation: OrientationKind = "quat",
    frame_rate_in_info: bool = True,
    contact_headers: tuple[str, str, str, str] = (
        "LeftFoot_Heel",
        "LeftFoot_Toe",
        "RightFoot_Heel",
        "RightFoot_Toe",
    ),
    contacts_frames: slice | None = None,
    title_rows: tuple[tuple[object, ...], ...] = (),
    mvn_title_rows: tuple[tuple[object, ...], ...] = (),
) -> dict[str, np.ndarray]:
    """The lab's two workbooks from an MVNX: the MVN export and the "FC" one (contacts).

    `title_rows` go above the FC sheet's header, `mvn_title_rows` above each MVN data sheet's
    (a title, a blank row: `(("Participant 1 - Trial 1",), ())`).

    Returns the written arrays: "frames", "orientation" (quaternions, n x 12), "contacts" (n x 4).
    """
    import openpyxl

    from walkit_data.sync.mvnx import read_mvnx

    rec = read_mvnx(
        mvnx,
        channels=("position", "velocity", "orientation", "angularVelocity", "footContacts"),
        segments=LAB_SEGMENTS,
    )
    frames = np.asarray(rec.index, dtype=np.int64)
    book = openpyxl.Workbook(write_only=True)
    info = book.create_sheet("General Information")
    info.append(["MVN version", "2019.2.1"])
    if frame_rate_in_info:
        info.append(["Frame Rate", rec.frame_rate])
    info.append(["Configuration", rec.configuration or "FullBody"])
    quats = np.hstack([rec.segment_channel(s, "orientation") for s in LAB_SEGMENTS])
    sheets = dict(_LAB_SHEETS)
    if orientation == "quat":
        sheets = {"Segment Orientation - Quat": ("orientation", ("q0", "q1", "q2", "q3")), **sheets}
    else:
        sheets = {"Segment Orientation - Euler": ("euler", ("x", "y", "z"))}
    for sheet_name, (channel, components) in sheets.items():
        sheet = book.create_sheet(sheet_name)
        for title in mvn_title_rows:
            sheet.append(list(title))
        sheet.append(
            ["Frame", *[f"{display_name(s)} {c}" for s in LAB_SEGMENTS for c in components]]
        )
        if channel == "euler":
            data = np.hstack(
                [
                    quaternion_to_euler_deg(rec.segment_channel(s, "orientation"))
                    for s in LAB_SEGMENTS
                ]
            )
        else:
            data = np.hstack([rec.segment_channel(s, channel) for s in LAB_SEGMENTS])
        for frame, row in zip(frames.tolist(), data.tolist(), strict=True):
            sheet.append([frame, *row])
    book.create_sheet("Markers").append(["Frame", "Marker"])
    book.save(workbook)
    assert rec.contact_states is not None
    states = rec.contact_states.astype(np.int64)
    if contacts_workbook is not None:
        fc = openpyxl.Workbook(write_only=True)
        sheet = fc.create_sheet("Foot Contacts")
        for title in title_rows:
            sheet.append(list(title))
        sheet.append(["Frame", *contact_headers])
        keep = contacts_frames or slice(None)
        for frame, row in zip(frames[keep].tolist(), states[keep].tolist(), strict=True):
            sheet.append([frame, *row])
        fc.save(contacts_workbook)
    return {"frames": frames, "orientation": quats, "contacts": states}


@dataclass
class LabTrial:
    """One trial of a lab-layout participant and what it was made from."""

    source: str  # Participant_1/Trial_1
    sim_trial: str  # T01 of the simulated subject
    start_ns: int
    rgb_stamps_ns: np.ndarray
    depth_stamps_ns: np.ndarray
    workbooks: dict[str, np.ndarray]


def write_lab_participant(
    sim_raw: Path,
    dest: Path,
    *,
    sim_subject: str = "S01",
    participant: int = 1,
    contacts: ContactsKind = "fc",
    orientation: OrientationKind = "quat",
    as_zip: bool = True,
    size: tuple[int, int] = (64, 48),
    walker_bag: bool = True,
    only: tuple[str, ...] | None = None,
) -> tuple[Path, list[LabTrial]]:
    """A participant laid out as the lab's scripts read it, from a simulated subject.

    `Participant_<p>/Trial_<t>/` (unpadded), `gait_rgb_T<t>_P<p>.avi` +
    `gait_rgb_time_stamps_T<t>_P<p>.txt`,
    `gait_depth_registered/…_<index>_<sec>_<nsec>.png` with nsec NOT zero-padded,
    `sync_<sec>_<nsec>.stamp`, `Xsens_Trial_<t>.xlsx` (MVN export) and `Xsens_Trial_<t>_FC.xlsx`
    (foot contacts), no MVNX; with `walker_bag`, the walker's recording beside them
    (`walker_T<t>_P<p>.bag`, for its joystick, velocity and trigger topics). The schedule is
    `dest/Participant_<p>/schedule.csv`, keyed `Trial_<t>`. Camera stamps, the start and the
    Xsens frames are the simulated trial's.
    """
    from walkit_data.sync.trial import AcquisitionConfig, read_walker

    config = AcquisitionConfig.load(sim_raw)
    name = f"Participant_{participant}"
    root = dest / name
    trials: list[LabTrial] = []
    width, height = size
    schedule_lines = (sim_raw / sim_subject / "schedule.csv").read_text().splitlines()
    kept_rows = [schedule_lines[0]]
    for trial_dir in sorted((sim_raw / sim_subject).glob("T??")):
        if only is not None and trial_dir.name not in only:
            continue
        number = int(trial_dir.name[1:])
        walker = read_walker(trial_dir / "walker.bag", config, trial=trial_dir.name)
        starts = [
            t for t, e in zip(walker.trigger_t, walker.trigger_edges, strict=True) if e == "start"
        ]
        start_ns = int(starts[0])
        folder = root / f"Trial_{number}"
        depth_dir = folder / "gait_depth_registered"
        depth_dir.mkdir(parents=True)
        sec, nsec = divmod(start_ns, NS_PER_S)
        (folder / f"sync_{sec}_{nsec}.stamp").write_text("")
        rgb = walker.cameras["rgb"].stamp_ns
        (folder / f"gait_rgb_time_stamps_T{number}_P{participant}.txt").write_text(
            "\n".join(_stamp_text(int(s), "seconds") for s in rgb) + "\n"
        )
        writer = cv2.VideoWriter(
            str(folder / f"gait_rgb_T{number}_P{participant}.avi"),
            cv2.VideoWriter_fourcc(*"FFV1"), 30.0, (width, height),
        )  # fmt: skip
        ramp = np.linspace(0, 255, width, dtype=np.uint8)[None, :, None]
        for k in range(rgb.size):
            writer.write(np.broadcast_to(ramp, (height, width, 3)) // 2 + (k % 64))
        writer.release()
        depth = walker.cameras["depth"].stamp_ns
        image = np.full((height, width), 1500, dtype=np.uint16)
        for k, stamp in enumerate(depth.tolist()):
            s, ns = divmod(int(stamp), NS_PER_S)
            assert cv2.imwrite(
                str(depth_dir / f"gait_depth_registered_{k:05d}_{s}_{ns}.png"), image
            )
        (folder / "posture_rgb_time_stamps.txt").write_text("1.0\n")
        if walker_bag:
            shutil.copy(trial_dir / "walker.bag", folder / f"walker_T{number}_P{participant}.bag")
        books = write_mvn_workbooks(
            trial_dir / "xsens.mvnx",
            folder / f"Xsens_Trial_{number}.xlsx",
            folder / f"Xsens_Trial_{number}_FC.xlsx" if contacts == "fc" else None,
            orientation=orientation,
        )
        trials.append(
            LabTrial(f"{name}/Trial_{number}", trial_dir.name, start_ns, rgb, depth, books)
        )
        row = next(line for line in schedule_lines[1:] if line.startswith(f"{trial_dir.name},"))
        kept_rows.append(f"Trial_{number}," + row.split(",", 1)[1])
    schedule_dir = dest / name
    if not as_zip:
        (schedule_dir / "schedule.csv").write_text("\n".join(kept_rows) + "\n")
        return root, trials
    archive = dest / f"{name}.zip"
    with zipfile.ZipFile(archive, "w", compression=zipfile.ZIP_DEFLATED) as zf:
        for path in sorted(root.rglob("*")):
            if path.is_file():
                stored = path.suffix in (".bag", ".avi", ".png")  # compressed already, or big
                zf.write(
                    path,
                    path.relative_to(dest).as_posix(),
                    compress_type=zipfile.ZIP_STORED if stored else zipfile.ZIP_DEFLATED,
                )
    shutil.rmtree(root)
    schedule_dir.mkdir()
    (schedule_dir / "schedule.csv").write_text("\n".join(kept_rows) + "\n")
    return archive, trials
