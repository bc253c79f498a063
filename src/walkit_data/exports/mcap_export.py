"""`export mcap`: one MCAP file per synced trial that Foxglove opens as it stands.

Messages are JSON with JSON-schema schemas named as Foxglove documents them (foxglove.*), in
zstd-compressed chunks; times are the walker clock (log time = publish time = `t_ns`):

| topic | schema | rate |
|---|---|---|
| /camera_lower/color/compressed | foxglove.CompressedImage (jpeg) | each camera frame |
| /camera_lower/depth/raw | foxglove.RawImage (16UC1, mm, little endian) | each camera frame |
| /camera_lower/calibration | foxglove.CameraCalibration (pinhole from --hfov-deg) | each frame |
| /tf | foxglove.FrameTransform: odom -> base_link (odometry), base_link -> camera | each frame |
| /labels/final, /labels/joy, /labels/vel, /labels/xsens | walkit.Label {label, name} | each frame |
| /transitions | walkit.Transition (stream, from/to label and name, origin) | each label change |
| /events | foxglove.Log (INFO): one line per final transition | each final label change |
| /walker/velocity | walkit.Velocity {v_ref, w_ref, v_odom, w_odom} | each frame |
| /xsens/contacts | walkit.FootContacts {lh, lt, rh, rt} (1/0, -1 unknown) | Xsens, 60 Hz |
| /qc | foxglove.Log: label-qc's findings (with --reports) | at the first frame |

A metadata record `walkit-data` holds the trial, the tool version and the digest of the synced
files it was made from; a rerun skips a trial whose file has the same digest.
"""

from __future__ import annotations

import base64
import json
import math
import time
from dataclasses import dataclass, field
from pathlib import Path
from typing import Any

import cv2
import numpy as np
import pandas as pd

from walkit_data import __version__
from walkit_data.atomic import atomic_path, write_json
from walkit_data.contracts import CLASS_NAMES, CONTACT_COLUMNS, NO_LABEL, SCHEMA_VERSION
from walkit_data.errors import InputMissingError
from walkit_data.exports.common import (
    EXPORT_EXTRA,
    EXPORT_MISSING_LINE,
    ExportFailedError,
    LabelledTrial,
    labelled_frames,
    named_error,
    read_labelled_trial,
    source_digest,
)
from walkit_data.extras import require
from walkit_data.formats import reports as qc_report
from walkit_data.formats.reports import QcFinding
from walkit_data.ownership import Stage, own_output
from walkit_data.parallel import run_all
from walkit_data.sync.files import ListedTrial, read_synced_index
from walkit_data.sync.frames import FrameReader

TOPIC_RGB = "/camera_lower/color/compressed"
TOPIC_DEPTH = "/camera_lower/depth/raw"
TOPIC_CALIBRATION = "/camera_lower/calibration"
TOPIC_TF = "/tf"
TOPIC_TRANSITIONS = "/transitions"
TOPIC_EVENTS = "/events"
TOPIC_VELOCITY = "/walker/velocity"
TOPIC_CONTACTS = "/xsens/contacts"
TOPIC_QC = "/qc"
LABEL_STREAMS = {"final": "label", "joy": "label_joy", "vel": "label_vel", "xsens": "label_xsens"}
CAMERA_FRAME = "camera_lower_optical_frame"
BASE_FRAME = "base_link"
ODOM_FRAME = "odom"
# The simulated walker's camera (acquisition/camera.py): 0.40 m up, 5 cm behind the axle,
# pitched 45° down, 75° horizontal field of view. Pass a real camera's with --hfov-deg.
CAMERA_POSITION_M = (-0.05, 0.0, 0.40)
CAMERA_PITCH_DEG = 45.0
DEFAULT_HFOV_DEG = 75.0
JPEG_QUALITY = 90
LAYOUT_FILE = "foxglove-layout.json"
METADATA_NAME = "walkit-data"
LOG_LEVELS = {"PASS": 2, "WARN": 3, "FAIL": 4}  # foxglove.Log: 2 INFO, 3 WARNING, 4 ERROR
ENCODINGS = ("json", "ros2")  # Foxglove's JSON schemas; ROS 2 messages in CDR (mcap_ros2.py)


@dataclass(frozen=True)
class McapTask:
    """One trial to write (picklable for the worker processes)."""

    trial: ListedTrial
    target: Path
    findings: tuple[QcFinding, ...] | None  # label-qc's findings, when --reports is given
    qc_digest: str
    hfov_deg: float
    force: bool
    encoding: str = "json"  # ENCODINGS


@dataclass
class McapSummary:
    """What `export_mcap` did."""

    out: Path
    written: int = 0
    reused: int = 0
    skipped: int = 0
    failed: int = 0
    errors: list[str] = field(default_factory=list)
    files: list[Path] = field(default_factory=list)
    seconds: float = 0.0

    @property
    def exit_code(self) -> int:
        return 1 if self.failed or not self.files else 0


# --- schemas -------------------------------------------------------------------------------------

_TIME = {
    "type": "object",
    "title": "time",
    "properties": {
        "sec": {"type": "integer", "minimum": 0},
        "nsec": {"type": "integer", "minimum": 0, "maximum": 999999999},
    },
}
_BYTES = {"type": "string", "contentEncoding": "base64"}
_VECTOR3 = {
    "type": "object",
    "properties": {axis: {"type": "number"} for axis in "xyz"},
}
_QUATERNION = {"type": "object", "properties": {axis: {"type": "number"} for axis in "xyzw"}}


def _object(title: str, properties: dict[str, Any]) -> dict[str, Any]:
    return {"title": title, "type": "object", "properties": properties}


SCHEMAS: dict[str, dict[str, Any]] = {
    "foxglove.CompressedImage": _object(
        "foxglove.CompressedImage",
        {
            "timestamp": _TIME,
            "frame_id": {"type": "string"},
            "data": _BYTES,
            "format": {"type": "string"},
        },
    ),
    "foxglove.RawImage": _object(
        "foxglove.RawImage",
        {
            "timestamp": _TIME,
            "frame_id": {"type": "string"},
            "width": {"type": "integer", "minimum": 0},
            "height": {"type": "integer", "minimum": 0},
            "encoding": {"type": "string"},
            "step": {"type": "integer", "minimum": 0},
            "data": _BYTES,
        },
    ),
    "foxglove.CameraCalibration": _object(
        "foxglove.CameraCalibration",
        {
            "timestamp": _TIME,
            "frame_id": {"type": "string"},
            "width": {"type": "integer", "minimum": 0},
            "height": {"type": "integer", "minimum": 0},
            "distortion_model": {"type": "string"},
            "D": {"type": "array", "items": {"type": "number"}},
            "K": {"type": "array", "items": {"type": "number"}, "minItems": 9, "maxItems": 9},
            "R": {"type": "array", "items": {"type": "number"}, "minItems": 9, "maxItems": 9},
            "P": {"type": "array", "items": {"type": "number"}, "minItems": 12, "maxItems": 12},
        },
    ),
    "foxglove.FrameTransform": _object(
        "foxglove.FrameTransform",
        {
            "timestamp": _TIME,
            "parent_frame_id": {"type": "string"},
            "child_frame_id": {"type": "string"},
            "translation": _VECTOR3,
            "rotation": _QUATERNION,
        },
    ),
    "foxglove.Log": _object(
        "foxglove.Log",
        {
            "timestamp": _TIME,
            "level": {"type": "integer", "enum": [0, 1, 2, 3, 4, 5]},
            "message": {"type": "string"},
            "name": {"type": "string"},
            "file": {"type": "string"},
            "line": {"type": "integer", "minimum": 0},
        },
    ),
    "walkit.Label": _object(
        "walkit.Label",
        {
            "label": {"type": "integer", "description": "0 STOP, 1 WALK, 2 TR, 3 TL, -1 none"},
            "name": {"type": "string"},
        },
    ),
    "walkit.Transition": _object(
        "walkit.Transition",
        {
            "stream": {"type": "string"},
            "index": {"type": "integer"},
            "from_label": {"type": "integer"},
            "to_label": {"type": "integer"},
            "from_name": {"type": "string"},
            "to_name": {"type": "string"},
            "origin": {"type": "string"},
            "t_lo_ns": {"type": ["integer", "null"]},
            "t_hi_ns": {"type": ["integer", "null"]},
            "confidence": {"type": ["number", "null"]},
        },
    ),
    "walkit.Velocity": _object(
        "walkit.Velocity",
        {key: {"type": ["number", "null"]} for key in ("v_ref", "w_ref", "v_odom", "w_odom")},
    ),
    "walkit.FootContacts": _object(
        "walkit.FootContacts",
        {
            key: {"type": "integer", "description": "1 contact, 0 none, -1 unknown"}
            for key in CONTACT_COLUMNS
        },
    ),
}

TOPICS: dict[str, str] = {
    TOPIC_RGB: "foxglove.CompressedImage",
    TOPIC_DEPTH: "foxglove.RawImage",
    TOPIC_CALIBRATION: "foxglove.CameraCalibration",
    TOPIC_TF: "foxglove.FrameTransform",
    **{f"/labels/{stream}": "walkit.Label" for stream in LABEL_STREAMS},
    TOPIC_TRANSITIONS: "walkit.Transition",
    TOPIC_EVENTS: "foxglove.Log",
    TOPIC_VELOCITY: "walkit.Velocity",
    TOPIC_CONTACTS: "walkit.FootContacts",
    TOPIC_QC: "foxglove.Log",
}


def label_name(label: int) -> str:
    """STOP/WALK/TR/TL, or "none" for -1."""
    return CLASS_NAMES[label] if 0 <= label < len(CLASS_NAMES) else "none"


def _stamp(t_ns: int) -> dict[str, int]:
    return {"sec": t_ns // 1_000_000_000, "nsec": t_ns % 1_000_000_000}


def _number(value: Any) -> float | None:
    if value is None or pd.isna(value):
        return None  # JSON has no NaN: a missing value is null
    return float(value)


def camera_rotation(pitch_deg: float) -> tuple[float, float, float, float]:
    """Quaternion (x, y, z, w) of the optical frame in base_link, pitched down by `pitch_deg`."""
    pitch = math.radians(pitch_deg)
    forward = np.array([math.cos(pitch), 0.0, -math.sin(pitch)])  # optical z
    right = np.array([0.0, -1.0, 0.0])  # optical x
    down = np.cross(forward, right)  # optical y
    matrix = np.column_stack([right, down, forward])
    w = math.sqrt(max(0.0, 1.0 + matrix[0, 0] + matrix[1, 1] + matrix[2, 2])) / 2.0
    x = (matrix[2, 1] - matrix[1, 2]) / (4.0 * w)
    y = (matrix[0, 2] - matrix[2, 0]) / (4.0 * w)
    z = (matrix[1, 0] - matrix[0, 1]) / (4.0 * w)
    return (x, y, z, w)


def intrinsics(width: int, height: int, hfov_deg: float) -> list[float]:
    """The pinhole K (row-major 3x3) of an undistorted camera with this horizontal FOV."""
    focal = (width / 2.0) / math.tan(math.radians(hfov_deg) / 2.0)
    return [focal, 0.0, (width - 1) / 2.0, 0.0, focal, (height - 1) / 2.0, 0.0, 0.0, 1.0]


# --- the command ---------------------------------------------------------------------------------


def read_findings(reports: Path) -> tuple[dict[str, tuple[QcFinding, ...]], str]:
    """label-qc's findings per trial ("S01/T01") from reports/qc.json, and the file's digest.

    Raises:
        InputMissingError: reports/qc.json does not exist.
        ExportFailedError: it is unreadable or not label-qc's shape.
    """
    path = Path(reports) / qc_report.QC_FILE
    if not path.is_file():
        raise InputMissingError("qc.json not found: run `walkit-data label-qc` first", path=path)
    try:
        report, digest = qc_report.load_with_digest(Path(reports))
    except qc_report.FormatError as exc:
        raise ExportFailedError(f"not label-qc's report ({exc.reason})", path=path) from exc
    return {trial.name: trial.findings for trial in report.trials}, digest


def export_mcap(
    synced: Path,
    out: Path,
    *,
    reports: Path | None = None,
    hfov_deg: float = DEFAULT_HFOV_DEG,
    encoding: str = "json",
    jobs: int = 1,
    force: bool = False,
    show_progress: bool = True,
) -> McapSummary:
    """Write `out/S01_T01.mcap` for every synced and labelled trial, and the Foxglove layout.

    Args:
        synced: the synced/ folder (labelled by `walkit-data label-qc`).
        out: the folder to write (claimed for `export-mcap`).
        reports: label-qc's report folder; its findings become /qc log messages.
        hfov_deg: the camera's horizontal field of view (for camera_info).
        encoding: "json" (Foxglove's schemas) or "ros2" (ROS 2 messages, CDR; mcap_ros2.py).
        jobs: worker processes.
        force: rewrite every trial, and take over a folder exported from another synced/.
        show_progress: draw the progress bar.

    Raises:
        InputMissingError: synced/ (or reports/qc.json) does not exist.
        MissingExtraError: the mcap package is not installed.
        OutputRefusedError: `out` may not be written.
    """
    require("mcap", EXPORT_EXTRA, line=EXPORT_MISSING_LINE)
    if encoding not in ENCODINGS:
        raise ValueError(f"encoding must be one of {', '.join(ENCODINGS)}, not {encoding!r}")
    started = time.monotonic()
    listed = read_synced_index(synced)
    findings, qc_digest = read_findings(reports) if reports is not None else (None, "")
    summary = McapSummary(out=out)
    inputs = [synced] if reports is None else [synced, reports]
    with own_output(out, Stage.EXPORT_MCAP, inputs=inputs, force=force) as claim:
        tasks = []
        for trial in listed:
            problem = trial.problem()
            if trial.status != "ok":
                summary.skipped += 1
            elif problem is not None:
                summary.failed += 1
                summary.errors.append(f"{trial.name}: {problem}")
            elif findings is not None and trial.name not in findings:
                summary.failed += 1
                summary.errors.append(
                    f"{trial.name}: {Path(str(reports)) / 'qc.json'}: no findings for this "
                    "trial; rerun `walkit-data label-qc`"
                )
            else:
                target = out / f"{trial.subject}_{trial.trial}.mcap"
                trial_findings = findings[trial.name] if findings is not None else None
                tasks.append(
                    McapTask(trial, target, trial_findings, qc_digest, hfov_deg, force, encoding)
                )
        claim.note_written([task.target.name for task in tasks] + [LAYOUT_FILE])
        outcomes = run_all(
            write_trial_mcap,
            tasks,
            jobs=jobs,
            description="export mcap",
            label=lambda task: task.trial.name,
            show_progress=show_progress,
        )
        for outcome in outcomes:
            if outcome.ok:
                summary.files.append(outcome.item.target)
                if outcome.value:
                    summary.written += 1
                else:
                    summary.reused += 1
            else:
                summary.failed += 1
                summary.errors.append(named_error(outcome.item.trial, outcome.error))
        write_json(out / LAYOUT_FILE, foxglove_layout(encoding))
        # MCAPs of an earlier run whose trial is no longer exportable (gone from synced/, or
        # failed before its worker ran) would pass for exports of the current synced/.
        current = {task.target.name for task in tasks}
        for name in sorted(claim.files - current - {LAYOUT_FILE}):
            if name.endswith(".mcap"):
                (out / name).unlink(missing_ok=True)
        claim.settle(current | {LAYOUT_FILE})
    summary.seconds = time.monotonic() - started
    return summary


def _digest(task: McapTask) -> str:
    encoding = "" if task.encoding == "json" else f":{task.encoding}"  # json: as before
    return f"{source_digest(task.trial.path)}:{task.qc_digest}:{task.hfov_deg}{encoding}"


def _recorded_digest(path: Path) -> str | None:
    from mcap.reader import make_reader

    try:
        with path.open("rb") as stream:
            for record in make_reader(stream).iter_metadata():
                if record.name == METADATA_NAME:
                    return record.metadata.get("source_digest")
    except Exception:  # an unreadable file is written again
        return None
    return None


def write_trial_mcap(task: McapTask) -> bool:
    """Write one trial's MCAP (atomically); False when an up-to-date one was already there.

    Raises:
        ExportFailedError: a synced file is missing or inconsistent.
        SyncError: a camera frame cannot be read from the raw files.
    """
    digest = _digest(task)
    if not task.force and task.target.is_file() and _recorded_digest(task.target) == digest:
        return False
    # The file there (if any) was made from other synced files: it goes, so that a trial that
    # fails now leaves no outdated MCAP that would pass for its export.
    task.target.unlink(missing_ok=True)
    trial = read_labelled_trial(task.trial)
    frames = labelled_frames(trial)
    with atomic_path(task.target) as tmp, tmp.open("wb") as stream:
        if task.encoding == "ros2":
            from walkit_data.exports.mcap_ros2 import write_ros2

            write_ros2(stream, trial, frames, task, digest)
        else:
            _write(stream, trial, frames, task, digest)
    return True


class _Channels:
    """The writer's channels, registered with their schemas on first use."""

    def __init__(self, writer: Any) -> None:
        self.writer = writer
        self.schemas: dict[str, int] = {}
        self.channels: dict[str, int] = {}

    def publish(self, topic: str, t_ns: int, message: dict[str, Any]) -> None:
        if topic not in self.channels:
            name = TOPICS[topic]
            if name not in self.schemas:
                self.schemas[name] = self.writer.register_schema(
                    name=name, encoding="jsonschema", data=json.dumps(SCHEMAS[name]).encode()
                )
            self.channels[topic] = self.writer.register_channel(
                topic=topic, message_encoding="json", schema_id=self.schemas[name]
            )
        data = json.dumps(message, separators=(",", ":")).encode()
        self.writer.add_message(self.channels[topic], log_time=t_ns, data=data, publish_time=t_ns)


def odometry_poses(frames: pd.DataFrame) -> list[tuple[float, float, float]]:
    """base_link in odom at each frame, (x, y, yaw), integrated from v_odom and w_odom (a frame
    without odometry adds no motion)."""
    poses: list[tuple[float, float, float]] = []
    x = y = yaw = 0.0
    previous_ns = int(frames["t_ns"].iloc[0])
    for t_ns, v, w in zip(frames["t_ns"], frames["v_odom"], frames["w_odom"], strict=True):
        v_odom, w_odom = _number(v) or 0.0, _number(w) or 0.0
        dt = (int(t_ns) - previous_ns) / 1e9
        x += v_odom * math.cos(yaw) * dt
        y += v_odom * math.sin(yaw) * dt
        yaw += w_odom * dt
        previous_ns = int(t_ns)
        poses.append((x, y, yaw))
    return poses


def _write(
    stream: Any, trial: LabelledTrial, frames: pd.DataFrame, task: McapTask, digest: str
) -> None:
    from mcap.writer import CompressionType, Writer

    writer: Any = Writer(stream, compression=CompressionType.ZSTD)
    writer.start(profile="", library=f"walkit-data {__version__}")
    channels = _Channels(writer)
    start_ns = int(frames["t_ns"].iloc[0])
    rotation = camera_rotation(CAMERA_PITCH_DEG)
    for row, (x, y, yaw) in zip(frames.to_dict("records"), odometry_poses(frames), strict=True):
        t_ns = int(row["t_ns"])
        stamp = _stamp(t_ns)
        channels.publish(
            TOPIC_TF,
            t_ns,
            {
                "timestamp": stamp,
                "parent_frame_id": ODOM_FRAME,
                "child_frame_id": BASE_FRAME,
                "translation": {"x": x, "y": y, "z": 0.0},
                "rotation": {"x": 0.0, "y": 0.0, "z": math.sin(yaw / 2), "w": math.cos(yaw / 2)},
            },
        )
        channels.publish(
            TOPIC_TF,
            t_ns,
            {
                "timestamp": stamp,
                "parent_frame_id": BASE_FRAME,
                "child_frame_id": CAMERA_FRAME,
                "translation": dict(zip("xyz", CAMERA_POSITION_M, strict=True)),
                "rotation": dict(zip("xyzw", rotation, strict=True)),
            },
        )
        for stream_name, column in LABEL_STREAMS.items():
            value = row[column]
            label = NO_LABEL if pd.isna(value) else int(value)
            channels.publish(
                f"/labels/{stream_name}", t_ns, {"label": label, "name": label_name(label)}
            )
        channels.publish(
            TOPIC_VELOCITY,
            t_ns,
            {key: _number(row[key]) for key in ("v_ref", "w_ref", "v_odom", "w_odom")},
        )
    _write_images(channels, trial, frames, task.hfov_deg)
    _write_contacts(channels, trial, frames)
    _write_transitions(channels, trial)
    if task.findings is not None:
        for finding in task.findings:
            channels.publish(
                TOPIC_QC,
                start_ns,
                {
                    "timestamp": _stamp(start_ns),
                    "level": LOG_LEVELS.get(finding.verdict, 0),
                    "message": f"{finding.verdict} {finding.check}: {finding.message}",
                    "name": "label-qc",
                    "file": "qc.json",
                    "line": 0,
                },
            )
    writer.add_metadata(
        METADATA_NAME,
        {
            "subject": trial.synced.subject,
            "trial": trial.synced.trial,
            "version": __version__,
            "source_digest": digest,
        },
    )
    writer.finish()


def _write_images(
    channels: _Channels, trial: LabelledTrial, frames: pd.DataFrame, hfov_deg: float
) -> None:
    """RGB (jpeg), depth (16UC1) and the calibration at each frame, streaming the raw files.

    MCAP readers order messages by log time, so images are written in the raw files' order.
    """
    wanted: dict[str, list[tuple[str, int]]] = {}
    for column in ("rgb_ref", "depth_ref"):
        for ref, t_ns in zip(frames[column], frames["t_ns"], strict=True):
            if isinstance(ref, str):
                wanted.setdefault(ref, []).append((column, int(t_ns)))
    if not wanted:
        return
    with FrameReader(trial.synced.path) as reader:
        for ref, image in reader.read(list(wanted)):
            for column, t_ns in wanted[ref]:
                stamp = _stamp(t_ns)
                if column == "rgb_ref":
                    _publish_rgb(channels, ref, image, t_ns, trial.name)
                    height, width = int(image.shape[0]), int(image.shape[1])
                    k = intrinsics(width, height, hfov_deg)
                    channels.publish(
                        TOPIC_CALIBRATION,
                        t_ns,
                        {
                            "timestamp": stamp,
                            "frame_id": CAMERA_FRAME,
                            "width": width,
                            "height": height,
                            "distortion_model": "plumb_bob",
                            "D": [0.0] * 5,
                            "K": k,
                            "R": [1.0, 0.0, 0.0, 0.0, 1.0, 0.0, 0.0, 0.0, 1.0],
                            "P": [k[0], 0.0, k[2], 0.0, 0.0, k[4], k[5], 0.0, 0.0, 0.0, 1.0, 0.0],
                        },
                    )
                else:
                    plane = (image if image.ndim == 2 else image[..., 0]).astype("<u2")
                    channels.publish(
                        TOPIC_DEPTH,
                        t_ns,
                        {
                            "timestamp": stamp,
                            "frame_id": CAMERA_FRAME,
                            "width": plane.shape[1],
                            "height": plane.shape[0],
                            "encoding": "16UC1",
                            "step": plane.shape[1] * 2,
                            "data": base64.b64encode(plane.tobytes()).decode(),
                        },
                    )


def _publish_rgb(channels: _Channels, ref: str, image: Any, t_ns: int, trial: str) -> None:
    bgr = np.ascontiguousarray(image[..., ::-1])
    ok, jpeg = cv2.imencode(".jpg", bgr, [cv2.IMWRITE_JPEG_QUALITY, JPEG_QUALITY])
    if not ok:
        raise ExportFailedError(f"frame {ref}: JPEG encoding failed", trial=trial)
    channels.publish(
        TOPIC_RGB,
        t_ns,
        {
            "timestamp": _stamp(t_ns),
            "frame_id": CAMERA_FRAME,
            "data": base64.b64encode(jpeg.tobytes()).decode(),
            "format": "jpeg",
        },
    )


def _write_contacts(channels: _Channels, trial: LabelledTrial, frames: pd.DataFrame) -> None:
    """Foot contacts at the Xsens rate when the trial has Xsens, else at each camera frame."""
    source = trial.synced.xsens if trial.synced.xsens is not None else frames
    contacts = source[["t_ns", *CONTACT_COLUMNS]].to_numpy()
    for t_ns, *values in contacts:
        channels.publish(
            TOPIC_CONTACTS,
            int(t_ns),
            {
                key: -1 if pd.isna(v) else int(v)
                for key, v in zip(CONTACT_COLUMNS, values, strict=True)
            },
        )


def _optional_int(value: Any) -> int | None:
    return None if value is None or pd.isna(value) else int(value)


def _write_transitions(channels: _Channels, trial: LabelledTrial) -> None:
    for row in trial.transitions.to_dict("records"):
        t_ns = int(row["t_ns"])
        from_label, to_label = int(row["from_label"]), int(row["to_label"])
        stream = str(row["stream"])
        origin = "" if pd.isna(row.get("origin")) else str(row.get("origin"))
        confidence = row.get("confidence")
        channels.publish(
            TOPIC_TRANSITIONS,
            t_ns,
            {
                "stream": stream,
                "index": int(row["index"]),
                "from_label": from_label,
                "to_label": to_label,
                "from_name": label_name(from_label),
                "to_name": label_name(to_label),
                "origin": origin,
                "t_lo_ns": _optional_int(row.get("t_lo_ns")),
                "t_hi_ns": _optional_int(row.get("t_hi_ns")),
                "confidence": None
                if confidence is None or pd.isna(confidence)
                else float(confidence),
            },
        )
        if stream == "final":
            channels.publish(
                TOPIC_EVENTS,
                t_ns,
                {
                    "timestamp": _stamp(t_ns),
                    "level": 2,
                    "message": f"{label_name(from_label)} -> {label_name(to_label)} ({origin})",
                    "name": "transition",
                    "file": "transitions.parquet",
                    "line": int(row["index"]),
                },
            )


def foxglove_layout(encoding: str = "json") -> dict[str, Any]:
    """A Foxglove layout: camera and depth, the 3D scene (the walker's frames), the label
    streams' state transitions, a plot of the velocities and contacts, the transition events
    and the QC log; the image topics are those of `encoding`'s files."""
    if encoding == "ros2":
        from walkit_data.exports.mcap_ros2 import ROS2_CALIBRATION, ROS2_DEPTH, ROS2_RGB

        rgb, depth, calibration = ROS2_RGB, ROS2_DEPTH, ROS2_CALIBRATION
    else:
        rgb, depth, calibration = TOPIC_RGB, TOPIC_DEPTH, TOPIC_CALIBRATION
    label_paths = [
        {"value": f"/labels/{stream}.name", "timestampMethod": "receiveTime", "label": stream}
        for stream in LABEL_STREAMS
    ]
    return {
        "schema_version": SCHEMA_VERSION,
        "configById": {
            "Image!rgb": {"imageMode": {"imageTopic": rgb, "calibrationTopic": calibration}},
            "Image!depth": {"imageMode": {"imageTopic": depth, "calibrationTopic": calibration}},
            "StateTransitions!labels": {"paths": label_paths, "isSynced": True},
            "Plot!walker": {
                "paths": [
                    {
                        "value": f"{TOPIC_VELOCITY}.{key}",
                        "enabled": True,
                        "timestampMethod": "receiveTime",
                    }
                    for key in ("v_ref", "w_ref", "v_odom", "w_odom")
                ]
                + [
                    {
                        "value": f"{TOPIC_CONTACTS}.{key}",
                        "enabled": True,
                        "timestampMethod": "receiveTime",
                    }
                    for key in CONTACT_COLUMNS
                ],
                "isSynced": True,
            },
            "Log!events": {"topicToRender": TOPIC_EVENTS},
            "Log!qc": {"topicToRender": TOPIC_QC},
            "3D!scene": {
                "followMode": "follow-pose",
                "followTf": BASE_FRAME,
                "layers": {"grid": {"layerId": "foxglove.Grid", "visible": True, "size": 10}},
            },
        },
        "globalVariables": {},
        "userNodes": {},
        "playbackConfig": {"speed": 1},
        "layout": {
            "direction": "row",
            "first": {
                "direction": "column",
                "first": "Image!rgb",
                "second": {"direction": "row", "first": "Image!depth", "second": "3D!scene"},
            },
            "second": {
                "direction": "column",
                "first": "StateTransitions!labels",
                "second": {
                    "direction": "row",
                    "first": "Plot!walker",
                    "second": {"direction": "column", "first": "Log!events", "second": "Log!qc"},
                },
                "splitPercentage": 40,
            },
            "splitPercentage": 45,
        },
    }
