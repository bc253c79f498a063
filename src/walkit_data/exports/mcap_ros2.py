"""`export mcap --encoding ros2`: the same trial as ROS 2 messages, CDR-encoded, `ros2msg` schemas.

What `rosbags`, `mcap-ros2-support`, `ros2 bag` and Foxglove read as a ROS 2 recording. Times
are the walker clock (log time = publish time = header stamp = `t_ns`):

| topic | type | rate |
|---|---|---|
| /camera_lower/color/image_raw/compressed | sensor_msgs/msg/CompressedImage (jpeg) | each frame |
| /camera_lower/depth/image_raw/compressedDepth | sensor_msgs/msg/CompressedImage (png) | each |
| /camera_lower/color/camera_info | sensor_msgs/msg/CameraInfo (pinhole, --hfov-deg) | each frame |
| /tf | tf2_msgs/msg/TFMessage: odom -> base_link (odometry) | each frame |
| /tf_static | tf2_msgs/msg/TFMessage: base_link -> camera_lower_optical_frame | once |
| /labels/final, /labels/joy, /labels/vel, /labels/xsens | walkit_msgs/msg/Label | each frame |
| /transitions | walkit_msgs/msg/Transition | each label change |
| /events | rcl_interfaces/msg/Log (INFO): one line per final transition | each final change |
| /walker/velocity | walkit_msgs/msg/Velocity (NaN: no value) | each frame |
| /xsens/contacts | walkit_msgs/msg/FootContacts (1, 0, -1 unknown) | Xsens 60 Hz |
| /qc | rcl_interfaces/msg/Log: label-qc's findings (with --reports) | at the first frame |

The RGB format is compressed_image_transport's `rgb8; jpeg compressed bgr8`; the depth's is
compressed_depth_image_transport's `16UC1; compressedDepth png` with its layout: a ConfigHeader
(int32 format 0, two float32 depth quantisation parameters, 0 for 16UC1) before the PNG.
Skip those 12 bytes and decode the rest as a 16-bit PNG to get the exact millimetres. The
walkit_msgs definitions are `MESSAGE_DEFINITIONS` below; every file carries them in its schemas.
"""

from __future__ import annotations

import math
import struct
from functools import lru_cache
from typing import Any

import cv2
import numpy as np
import pandas as pd

from walkit_data import __version__
from walkit_data.contracts import CONTACT_COLUMNS, NO_LABEL
from walkit_data.exports.common import ExportFailedError, LabelledTrial
from walkit_data.exports.mcap_export import (
    BASE_FRAME,
    CAMERA_FRAME,
    CAMERA_PITCH_DEG,
    CAMERA_POSITION_M,
    JPEG_QUALITY,
    LABEL_STREAMS,
    METADATA_NAME,
    ODOM_FRAME,
    TOPIC_CONTACTS,
    TOPIC_EVENTS,
    TOPIC_QC,
    TOPIC_TF,
    TOPIC_TRANSITIONS,
    TOPIC_VELOCITY,
    McapTask,
    camera_rotation,
    intrinsics,
    label_name,
    odometry_poses,
)
from walkit_data.sync.frames import FrameReader

ROS2_RGB = "/camera_lower/color/image_raw/compressed"
ROS2_DEPTH = "/camera_lower/depth/image_raw/compressedDepth"
ROS2_CALIBRATION = "/camera_lower/color/camera_info"
TOPIC_TF_STATIC = "/tf_static"
RGB_FORMAT = "rgb8; jpeg compressed bgr8"  # compressed_image_transport's format string
DEPTH_FORMAT = "16UC1; compressedDepth png"  # compressed_depth_image_transport's
DEPTH_HEADER = struct.pack("<iff", 0, 0.0, 0.0)  # ConfigHeader: format, depthParam[2]
LOG_INFO = 20  # rcl_interfaces/msg/Log levels: 10 DEBUG, 20 INFO, 30 WARN, 40 ERROR
LOG_LEVELS = {"PASS": 20, "WARN": 30, "FAIL": 40}

MESSAGE_DEFINITIONS: dict[str, str] = {
    "walkit_msgs/msg/Label": """\
std_msgs/Header header
int8 label  # 0 STOP, 1 WALK, 2 TR, 3 TL, -1 no label
string name  # STOP, WALK, TR, TL or none
""",
    "walkit_msgs/msg/Transition": """\
std_msgs/Header header
string stream  # final, joy, vel or xsens
int32 index
int8 from_label
int8 to_label
string from_name
string to_name
string origin  # how the change was placed (empty when not recorded)
int64 t_lo_ns  # the change's 95 % interval on the walker clock; -1 when not recorded
int64 t_hi_ns
float64 confidence  # NaN when not recorded
""",
    "walkit_msgs/msg/Velocity": """\
std_msgs/Header header
float64 v_ref  # m/s, the reference in force; NaN before the first command
float64 w_ref  # rad/s
float64 v_odom  # m/s, measured; NaN without odometry
float64 w_odom  # rad/s
""",
    "walkit_msgs/msg/FootContacts": """\
std_msgs/Header header
int8 lh  # left heel: 1 contact, 0 none, -1 unknown
int8 lt  # left toe
int8 rh  # right heel
int8 rt  # right toe
""",
}

TOPICS: dict[str, str] = {
    ROS2_RGB: "sensor_msgs/msg/CompressedImage",
    ROS2_DEPTH: "sensor_msgs/msg/CompressedImage",
    ROS2_CALIBRATION: "sensor_msgs/msg/CameraInfo",
    TOPIC_TF: "tf2_msgs/msg/TFMessage",
    TOPIC_TF_STATIC: "tf2_msgs/msg/TFMessage",
    **{f"/labels/{stream}": "walkit_msgs/msg/Label" for stream in LABEL_STREAMS},
    TOPIC_TRANSITIONS: "walkit_msgs/msg/Transition",
    TOPIC_EVENTS: "rcl_interfaces/msg/Log",
    TOPIC_VELOCITY: "walkit_msgs/msg/Velocity",
    TOPIC_CONTACTS: "walkit_msgs/msg/FootContacts",
    TOPIC_QC: "rcl_interfaces/msg/Log",
}


@lru_cache(maxsize=1)
def typestore() -> Any:
    """ROS 2 Humble's standard messages (rosbags' own store) plus the walkit_msgs types."""
    from rosbags.typesys import Stores, get_types_from_msg, get_typestore

    store = get_typestore(Stores.ROS2_HUMBLE)
    for name, text in MESSAGE_DEFINITIONS.items():
        store.register(get_types_from_msg(text, name))
    return store


class _Ros2Channels:
    """The writer's ROS 2 channels: `ros2msg` schemas (full definitions), CDR messages."""

    def __init__(self, writer: Any) -> None:
        self.writer = writer
        self.store = typestore()
        self.schemas: dict[str, int] = {}
        self.channels: dict[str, int] = {}

    def publish(self, topic: str, t_ns: int, message: Any) -> None:
        typename = TOPICS[topic]
        if topic not in self.channels:
            if typename not in self.schemas:
                text, _ = self.store.generate_msgdef(typename, ros_version=2)
                self.schemas[typename] = self.writer.register_schema(
                    name=typename, encoding="ros2msg", data=text.encode()
                )
            self.channels[topic] = self.writer.register_channel(
                topic=topic, message_encoding="cdr", schema_id=self.schemas[typename]
            )
        data = bytes(self.store.serialize_cdr(message, typename))
        self.writer.add_message(self.channels[topic], log_time=t_ns, data=data, publish_time=t_ns)

    def new(self, typename: str, **fields: Any) -> Any:
        return self.store.types[typename](**fields)

    def header(self, t_ns: int, frame_id: str = "") -> Any:
        stamp = self.new("builtin_interfaces/msg/Time", sec=t_ns // 10**9, nanosec=t_ns % 10**9)
        return self.new("std_msgs/msg/Header", stamp=stamp, frame_id=frame_id)

    def transform(
        self,
        t_ns: int,
        parent: str,
        child: str,
        translation: tuple[float, float, float],
        rotation: tuple[float, float, float, float],
    ) -> Any:
        x, y, z = translation
        qx, qy, qz, qw = rotation
        vector = self.new("geometry_msgs/msg/Vector3", x=x, y=y, z=z)
        quaternion = self.new("geometry_msgs/msg/Quaternion", x=qx, y=qy, z=qz, w=qw)
        return self.new(
            "geometry_msgs/msg/TransformStamped",
            header=self.header(t_ns, parent),
            child_frame_id=child,
            transform=self.new(
                "geometry_msgs/msg/Transform", translation=vector, rotation=quaternion
            ),
        )

    def log(self, t_ns: int, level: int, name: str, text: str, file: str, line: int) -> Any:
        stamp = self.new("builtin_interfaces/msg/Time", sec=t_ns // 10**9, nanosec=t_ns % 10**9)
        return self.new(
            "rcl_interfaces/msg/Log",
            stamp=stamp,
            level=level,
            name=name,
            msg=text,
            file=file,
            function="",
            line=line,
        )


def _float(value: Any) -> float:
    return math.nan if value is None or pd.isna(value) else float(value)


def write_ros2(
    stream: Any, trial: LabelledTrial, frames: pd.DataFrame, task: McapTask, digest: str
) -> None:
    """Write one trial's MCAP as ROS 2 messages (the topics of the module's table)."""
    from mcap.writer import CompressionType, Writer

    writer: Any = Writer(stream, compression=CompressionType.ZSTD)
    writer.start(profile="ros2", library=f"walkit-data {__version__}")
    channels = _Ros2Channels(writer)
    start_ns = int(frames["t_ns"].iloc[0])
    static = channels.transform(
        start_ns, BASE_FRAME, CAMERA_FRAME, CAMERA_POSITION_M, camera_rotation(CAMERA_PITCH_DEG)
    )
    channels.publish(
        TOPIC_TF_STATIC, start_ns, channels.new("tf2_msgs/msg/TFMessage", transforms=[static])
    )
    for row, (x, y, yaw) in zip(frames.to_dict("records"), odometry_poses(frames), strict=True):
        t_ns = int(row["t_ns"])
        pose = channels.transform(
            t_ns,
            ODOM_FRAME,
            BASE_FRAME,
            (x, y, 0.0),
            (0.0, 0.0, math.sin(yaw / 2), math.cos(yaw / 2)),
        )
        channels.publish(TOPIC_TF, t_ns, channels.new("tf2_msgs/msg/TFMessage", transforms=[pose]))
        for stream_name, column in LABEL_STREAMS.items():
            value = row[column]
            label = NO_LABEL if pd.isna(value) else int(value)
            message = channels.new(
                "walkit_msgs/msg/Label",
                header=channels.header(t_ns),
                label=label,
                name=label_name(label),
            )
            channels.publish(f"/labels/{stream_name}", t_ns, message)
        velocity = {key: _float(row[key]) for key in ("v_ref", "w_ref", "v_odom", "w_odom")}
        channels.publish(
            TOPIC_VELOCITY,
            t_ns,
            channels.new("walkit_msgs/msg/Velocity", header=channels.header(t_ns), **velocity),
        )
    _write_images(channels, trial, frames, task.hfov_deg)
    _write_contacts(channels, trial, frames)
    _write_transitions(channels, trial)
    for finding in task.findings or ():
        text = f"{finding.verdict} {finding.check}: {finding.message}"
        level = LOG_LEVELS.get(finding.verdict, LOG_INFO)
        channels.publish(
            TOPIC_QC, start_ns, channels.log(start_ns, level, "label-qc", text, "qc.json", 0)
        )
    writer.add_metadata(
        METADATA_NAME,
        {
            "subject": trial.synced.subject,
            "trial": trial.synced.trial,
            "version": __version__,
            "source_digest": digest,
            "encoding": "ros2",
        },
    )
    writer.finish()


def _camera_info(channels: _Ros2Channels, t_ns: int, width: int, height: int, hfov: float) -> Any:
    k = intrinsics(width, height, hfov)
    projection = [k[0], 0.0, k[2], 0.0, 0.0, k[4], k[5], 0.0, 0.0, 0.0, 1.0, 0.0]
    roi = channels.new(
        "sensor_msgs/msg/RegionOfInterest",
        x_offset=0,
        y_offset=0,
        height=0,
        width=0,
        do_rectify=False,
    )
    return channels.new(
        "sensor_msgs/msg/CameraInfo",
        header=channels.header(t_ns, CAMERA_FRAME),
        height=height,
        width=width,
        distortion_model="plumb_bob",
        d=np.zeros(5, dtype=np.float64),
        k=np.array(k, dtype=np.float64),
        r=np.eye(3, dtype=np.float64).reshape(-1),
        p=np.array(projection, dtype=np.float64),
        binning_x=0,
        binning_y=0,
        roi=roi,
    )


def _compressed(channels: _Ros2Channels, t_ns: int, image_format: str, data: bytes) -> Any:
    return channels.new(
        "sensor_msgs/msg/CompressedImage",
        header=channels.header(t_ns, CAMERA_FRAME),
        format=image_format,
        data=np.frombuffer(data, dtype=np.uint8),
    )


def _write_images(
    channels: _Ros2Channels, trial: LabelledTrial, frames: pd.DataFrame, hfov_deg: float
) -> None:
    """RGB (JPEG), depth (16-bit PNG) and camera_info at each frame, in the raw files' order."""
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
                if column == "rgb_ref":
                    bgr = np.ascontiguousarray(image[..., ::-1])
                    ok, jpeg = cv2.imencode(".jpg", bgr, [cv2.IMWRITE_JPEG_QUALITY, JPEG_QUALITY])
                    if not ok:
                        raise ExportFailedError(
                            f"frame {ref}: JPEG encoding failed", trial=trial.name
                        )
                    channels.publish(
                        ROS2_RGB, t_ns, _compressed(channels, t_ns, RGB_FORMAT, jpeg.tobytes())
                    )
                    height, width = int(image.shape[0]), int(image.shape[1])
                    info = _camera_info(channels, t_ns, width, height, hfov_deg)
                    channels.publish(ROS2_CALIBRATION, t_ns, info)
                else:
                    plane = image if image.ndim == 2 else image[..., 0]
                    if plane.dtype != np.uint16:
                        raise ExportFailedError(
                            f"frame {ref} is not 16-bit depth", trial=trial.name
                        )
                    ok, png = cv2.imencode(".png", plane, [cv2.IMWRITE_PNG_COMPRESSION, 1])
                    if not ok:
                        raise ExportFailedError(
                            f"frame {ref}: PNG encoding failed", trial=trial.name
                        )
                    data = DEPTH_HEADER + png.tobytes()
                    channels.publish(
                        ROS2_DEPTH, t_ns, _compressed(channels, t_ns, DEPTH_FORMAT, data)
                    )


def _write_contacts(channels: _Ros2Channels, trial: LabelledTrial, frames: pd.DataFrame) -> None:
    """Foot contacts at the Xsens rate when the trial has Xsens, else at each camera frame."""
    source = trial.synced.xsens if trial.synced.xsens is not None else frames
    for t_ns, *values in source[["t_ns", *CONTACT_COLUMNS]].to_numpy():
        contacts = {
            key: -1 if pd.isna(v) else int(v)
            for key, v in zip(CONTACT_COLUMNS, values, strict=True)
        }
        message = channels.new(
            "walkit_msgs/msg/FootContacts", header=channels.header(int(t_ns)), **contacts
        )
        channels.publish(TOPIC_CONTACTS, int(t_ns), message)


def _optional_ns(value: Any) -> int:
    return -1 if value is None or pd.isna(value) else int(value)


def _write_transitions(channels: _Ros2Channels, trial: LabelledTrial) -> None:
    for row in trial.transitions.to_dict("records"):
        t_ns = int(row["t_ns"])
        from_label, to_label = int(row["from_label"]), int(row["to_label"])
        stream = str(row["stream"])
        origin = "" if pd.isna(row.get("origin")) else str(row.get("origin"))
        message = channels.new(
            "walkit_msgs/msg/Transition",
            header=channels.header(t_ns),
            stream=stream,
            index=int(row["index"]),
            from_label=from_label,
            to_label=to_label,
            from_name=label_name(from_label),
            to_name=label_name(to_label),
            origin=origin,
            t_lo_ns=_optional_ns(row.get("t_lo_ns")),
            t_hi_ns=_optional_ns(row.get("t_hi_ns")),
            confidence=_float(row.get("confidence")),
        )
        channels.publish(TOPIC_TRANSITIONS, t_ns, message)
        if stream == "final":
            text = f"{label_name(from_label)} -> {label_name(to_label)} ({origin})"
            log = channels.log(
                t_ns, LOG_INFO, "transition", text, "transitions.parquet", int(row["index"])
            )
            channels.publish(TOPIC_EVENTS, t_ns, log)
