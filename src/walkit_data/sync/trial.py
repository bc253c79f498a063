"""One raw trial read in a single streaming pass: walker streams from the bag, Xsens from MVNX."""

from __future__ import annotations

import struct
import tomllib
import zlib
from dataclasses import dataclass, field
from pathlib import Path
from typing import Any

import numpy as np
import numpy.typing as npt
import pandas as pd

from walkit_data import contracts
from walkit_data.sync.bags import BagReader, RawMessage, odometry_values, twist_values
from walkit_data.sync.camera import CameraStream
from walkit_data.sync.errors import SyncError

IntArray = npt.NDArray[np.int64]
FloatArray = npt.NDArray[np.float64]

# Xsens channels kept in xsens.parquet (internals.md), per segment.
XSENS_SEGMENTS = ("Pelvis", "LeftFoot", "RightFoot")
XSENS_CHANNELS = ("position", "velocity", "orientation")
XSENS_OPTIONAL = ("angularVelocity",)
_COMPONENTS = {"position": "xyz", "velocity": "xyz", "angularVelocity": "xyz"}
_QUATERNION = ("q0", "q1", "q2", "q3")


@dataclass(frozen=True)
class AcquisitionConfig:
    """What sync needs from raw/acquisition.toml (defaults when a key is absent)."""

    camera_rate_hz: float = contracts.CAMERA_RATE_HZ
    xsens_rate_hz: float = contracts.XSENS_RATE_HZ
    topics: dict[str, str] = field(default_factory=lambda: dict(contracts.DEFAULT_TOPICS))
    storage: str = "rosbag1"
    source: str = "defaults"

    @classmethod
    def load(cls, raw: Path) -> AcquisitionConfig:
        """Read raw/acquisition.toml; a missing file gives the defaults.

        Raises:
            SyncError: the file exists but is not valid TOML or has mistyped fields.
        """
        path = raw / contracts.ACQUISITION_FILE
        if not path.exists():
            return cls()
        try:
            data = tomllib.loads(path.read_text(encoding="utf-8"))
        except (OSError, tomllib.TOMLDecodeError, UnicodeDecodeError) as exc:
            raise SyncError(f"cannot read acquisition file: {exc}", path=path) from exc
        try:
            topics = dict(contracts.DEFAULT_TOPICS)
            topics.update({str(k): str(v) for k, v in dict(data.get("topics", {})).items()})
            camera = dict(data.get("camera", {}))
            xsens = dict(data.get("xsens", {}))
            protocol_xsens = dict(dict(data.get("protocol", {})).get("xsens", {}))
            return cls(
                camera_rate_hz=float(camera.get("rate_hz", contracts.CAMERA_RATE_HZ)),
                xsens_rate_hz=float(
                    xsens.get("rate_hz", protocol_xsens.get("rate_hz", contracts.XSENS_RATE_HZ))
                ),
                topics=topics,
                storage=str(dict(data.get("storage", {})).get("format", "rosbag1")),
                source=str(path),
            )
        except (TypeError, ValueError) as exc:
            raise SyncError(f"invalid acquisition file: {exc}", path=path) from exc


@dataclass
class WalkerStreams:
    """Everything sync keeps from one walker bag (no image is decoded)."""

    bag_path: Path
    bag_format: str
    cameras: dict[str, CameraStream]  # "rgb" / "depth"
    camera_msgtypes: dict[str, str]
    joy_t: IntArray
    joy_buttons: list[npt.NDArray[np.int32]]
    cmd_t: IntArray
    cmd_v: FloatArray
    cmd_w: FloatArray
    odom_t: IntArray
    odom_v: FloatArray
    odom_w: FloatArray
    trigger_t: IntArray
    trigger_edges: list[str]
    counts: dict[str, int]
    warnings: list[str]
    camera_refs: dict[str, list[str]] | None = None  # per message; None: bag references

    @classmethod
    def camera_only(
        cls,
        source: Path,
        cameras: dict[str, CameraStream],
        refs: dict[str, list[str]],
        start_ns: int,
        warnings: list[str],
    ) -> WalkerStreams:
        """Streams of a recording without walker topics (a WALKit folder export)."""
        empty_i = np.empty(0, dtype=np.int64)
        empty_f = np.empty(0, dtype=np.float64)
        return cls(
            bag_path=source,
            bag_format="walkit-export",
            cameras=cameras,
            camera_msgtypes={key: "export" for key in cameras},
            joy_t=empty_i,
            joy_buttons=[],
            cmd_t=empty_i,
            cmd_v=empty_f,
            cmd_w=empty_f,
            odom_t=empty_i,
            odom_v=empty_f,
            odom_w=empty_f,
            trigger_t=np.asarray([start_ns], dtype=np.int64),
            trigger_edges=["start"],
            counts={key: len(stream) for key, stream in cameras.items()},
            warnings=warnings,
            camera_refs=refs,
        )


def _camera_topic(
    bag: BagReader, key: str, configured: str, alternatives: tuple[str, ...], warnings: list[str]
) -> str | None:
    topics = bag.topics
    if configured in topics and topics[configured].count > 0:
        return configured
    for alternative in alternatives:
        if alternative in topics and topics[alternative].count > 0:
            warnings.append(f"{key} camera: {configured} absent, used {alternative}")
            return alternative
    return None


def read_walker(bag_path: Path, config: AcquisitionConfig, *, trial: str) -> WalkerStreams:
    """Stream a walker bag once, keeping stamps and references of camera frames and the
    deserialised joystick, velocity, odometry and trigger messages.

    Args:
        bag_path: walker.bag, a rosbag2 directory or a single MCAP/db3 file.
        config: topic names and rates.
        trial: "S01/T01", for messages.

    Returns:
        The walker streams.

    Raises:
        BagError: unreadable bag or missing odometry / camera.
    """
    topics = config.topics
    warnings: list[str] = []
    with BagReader(bag_path, trial=trial) as bag:
        rgb = _camera_topic(
            bag,
            "rgb",
            topics["rgb"],
            (contracts.TOPIC_RGB_COMPRESSED, contracts.TOPIC_RGB_RAW),
            warnings,
        )
        depth = _camera_topic(
            bag,
            "depth",
            topics["depth"],
            (contracts.TOPIC_DEPTH, contracts.TOPIC_DEPTH_COMPRESSED),
            warnings,
        )
        if rgb is None and depth is None:
            bag.require_topics([topics["rgb"], topics["depth"]])
        bag.require_topics([topics["odom"]])
        camera_topics = {k: v for k, v in (("rgb", rgb), ("depth", depth)) if v is not None}
        by_topic = {v: k for k, v in camera_topics.items()}
        wanted = {
            *camera_topics.values(),
            topics["joy"],
            topics["cmd_vel"],
            topics["odom"],
            topics["trigger"],
        }
        cam: dict[str, tuple[list[int], list[int], list[int], list[int]]] = {
            key: ([], [], [], []) for key in camera_topics
        }
        joy_t: list[int] = []
        joy_b: list[npt.NDArray[np.int32]] = []
        cmd: list[tuple[int, float, float]] = []
        odom: list[tuple[int, float, float]] = []
        trig: list[tuple[int, str]] = []
        msgtypes: dict[str, str] = {}
        ros2 = bag.is_ros2
        joy_topic, cmd_topic, odom_topic = topics["joy"], topics["cmd_vel"], topics["odom"]
        for message in bag.messages(wanted):
            topic = message.topic
            key = by_topic.get(topic)
            if key is not None:
                stamps, rx, index, digest = cam[key]
                stamps.append(bag.stamp_ns(message))
                rx.append(message.rx_ns)
                index.append(message.index)
                # seq and stamp excluded: a frozen camera repeats bytes under new stamps
                digest.append(zlib.crc32(memoryview(message.data)[12:]))
                msgtypes[key] = message.msgtype
            elif topic == odom_topic:
                odom.append(_odometry(bag, message, ros2))
            elif topic == cmd_topic:
                cmd.append((message.rx_ns, *_twist(bag, message, ros2)))
            elif topic == joy_topic:
                msg = bag.deserialize(message)
                joy_t.append(_stamp(msg, message, ros2))
                joy_b.append(np.asarray(msg.buttons, dtype=np.int32))
            else:
                msg = bag.deserialize(message)
                edge = str(getattr(msg, "frame_id", "")).strip().lower()
                trig.append((_stamp(msg, message, ros2), edge))
        warnings.extend(bag.warnings)
        counts = {name: summary.count for name, summary in bag.topics.items()}
        fmt = bag.format.value
    cameras = {
        key: CameraStream.from_lists(camera_topics[key], *lists) for key, lists in cam.items()
    }
    odom.sort()
    cmd.sort()
    return WalkerStreams(
        bag_path=bag_path,
        bag_format=fmt,
        cameras=cameras,
        camera_msgtypes=msgtypes,
        joy_t=np.asarray(joy_t, dtype=np.int64),
        joy_buttons=joy_b,
        cmd_t=np.asarray([c[0] for c in cmd], dtype=np.int64),
        cmd_v=np.asarray([c[1] for c in cmd], dtype=np.float64),
        cmd_w=np.asarray([c[2] for c in cmd], dtype=np.float64),
        odom_t=np.asarray([o[0] for o in odom], dtype=np.int64),
        odom_v=np.asarray([o[1] for o in odom], dtype=np.float64),
        odom_w=np.asarray([o[2] for o in odom], dtype=np.float64),
        trigger_t=np.asarray([t[0] for t in trig], dtype=np.int64),
        trigger_edges=[t[1] for t in trig],
        counts=counts,
        warnings=warnings,
    )


_ODOMETRY = frozenset({"nav_msgs/msg/Odometry", "nav_msgs/Odometry"})
_TWIST = frozenset({"geometry_msgs/msg/Twist", "geometry_msgs/Twist"})


def _odometry(bag: BagReader, message: RawMessage, ros2: bool) -> tuple[int, float, float]:
    # Thousands per trial: read the three numbers from the bytes; deserialise if that fails.
    if message.msgtype in _ODOMETRY:
        try:
            stamp, v, w = odometry_values(message.data, ros2=ros2)
            return (stamp if stamp > 0 else message.rx_ns), v, w
        except (struct.error, IndexError):
            pass
    msg = bag.deserialize(message)
    twist = msg.twist.twist
    return _stamp(msg, message, ros2), float(twist.linear.x), float(twist.angular.z)


def _twist(bag: BagReader, message: RawMessage, ros2: bool) -> tuple[float, float]:
    if message.msgtype in _TWIST:
        try:
            return twist_values(message.data, ros2=ros2)
        except (struct.error, IndexError):
            pass
    msg = bag.deserialize(message)
    return float(msg.linear.x), float(msg.angular.z)


def _stamp(msg: Any, message: RawMessage, ros2: bool) -> int:
    # A zero stamp means the publisher did not fill it: the receive time is all there is.
    del ros2
    stamp = getattr(getattr(msg, "header", msg), "stamp", None)
    if stamp is None:
        return message.rx_ns
    value = int(stamp.sec) * contracts.NS_PER_S + int(stamp.nanosec)
    return value if value > 0 else message.rx_ns


@dataclass
class XsensStreams:
    """The Xsens recording as sync keeps it: own-clock times, contacts, selected channels."""

    path: Path
    frame_rate: float
    frame: IntArray
    time_s: FloatArray
    contacts: dict[str, npt.NDArray[np.int8]] | None
    channels: dict[str, FloatArray]
    rec_date_ms: int | None
    truncated: bool
    warnings: list[str]

    @property
    def n_frames(self) -> int:
        return int(self.frame.size)

    def table(self, t_ns: IntArray) -> pd.DataFrame:
        """xsens.parquet for given walker-clock frame times."""
        columns: dict[str, Any] = {"frame": self.frame, "t_ns": t_ns, "time_s": self.time_s}
        for column in contracts.CONTACT_COLUMNS:
            if self.contacts is None:
                columns[column] = np.full(self.n_frames, -1, dtype=np.int8)
            else:
                columns[column] = self.contacts[column]
        columns.update(self.channels)
        return pd.DataFrame(columns)


def read_xsens(path: Path, *, trial: str) -> XsensStreams:
    """Read the channels sync needs from an MVNX file (contacts, pelvis and feet kinematics).

    Args:
        path: the .mvnx file.
        trial: "S01/T01", for messages.

    Returns:
        The Xsens streams.

    Raises:
        MvnxError: unreadable or truncated file.
    """
    from walkit_data.sync.mvnx import read_mvnx

    # A truncated export (suit PC died) still holds good frames up to the cut: keep them.
    recording = read_mvnx(
        path,
        channels=(*XSENS_CHANNELS, *XSENS_OPTIONAL, "footContacts"),
        segments=XSENS_SEGMENTS,
        trial=trial,
        allow_truncated=True,
    )
    return xsens_from_recording(recording, path)


def xsens_from_recording(recording: Any, path: Path) -> XsensStreams:
    """Select and name the channels of a read MVNX recording (internals.md xsens.parquet)."""
    warnings = list(recording.warnings)
    channels: dict[str, FloatArray] = {}
    for segment in XSENS_SEGMENTS:
        if segment not in recording.segments:
            if segment in getattr(recording, "available_segments", ()):
                continue
            warnings.append(f"Xsens export has no {segment} segment")
            continue
        for name in (*XSENS_CHANNELS, *XSENS_OPTIONAL):
            if not recording.has_channel(name):
                continue
            values = recording.segment_channel(segment, name)
            if name == "orientation":
                for j, comp in enumerate(_QUATERNION):
                    channels[f"{segment}_{name}_{comp}"] = values[:, j].astype(np.float64)
            elif name == "angularVelocity":
                channels[f"{segment}_{name}_z"] = values[:, 2].astype(np.float64)
            else:
                for j, comp in enumerate(_COMPONENTS[name]):
                    channels[f"{segment}_{name}_{comp}"] = values[:, j].astype(np.float64)
    contacts: dict[str, npt.NDArray[np.int8]] | None = None
    if recording.foot_contacts is not None:
        frame = recording.foot_contacts
        contacts = {
            column: frame[name].to_numpy().astype(np.int8)
            for column, name in zip(
                contracts.CONTACT_COLUMNS, contracts.MVNX_CONTACT_NAMES, strict=True
            )
        }
    return XsensStreams(
        path=path,
        frame_rate=float(recording.frame_rate),
        frame=np.asarray(recording.index, dtype=np.int64),
        time_s=np.asarray(recording.time_s, dtype=np.float64),
        contacts=contacts,
        channels=channels,
        rec_date_ms=recording.rec_date_ms,
        truncated=bool(recording.truncated),
        warnings=warnings,
    )
