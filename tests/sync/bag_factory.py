"""Write real walker bags (ROS 1, rosbag2 MCAP/sqlite3) in tests, including the broken kinds."""

from __future__ import annotations

import re
import sqlite3
import struct
from collections.abc import Callable, Iterable, Sequence
from dataclasses import dataclass, field
from pathlib import Path
from typing import Any

import cv2
import numpy as np
from rosbags.rosbag1 import Writer as Writer1
from rosbags.rosbag2 import StoragePlugin
from rosbags.rosbag2 import Writer as Writer2
from rosbags.typesys import Stores, get_typestore

from walkit_data import contracts

TS1 = get_typestore(Stores.ROS1_NOETIC)
TS2 = get_typestore(Stores.ROS2_HUMBLE)
MS = 1_000_000
PERIOD_NS = 33_333_333


@dataclass(frozen=True)
class Msg:
    """One message to write: topic, type, bag receive time and the message object."""

    topic: str
    msgtype: str
    rx_ns: int
    msg: Any


def _ts(ros2: bool) -> Any:
    return TS2 if ros2 else TS1


def _time(ts: Any, t_ns: int) -> Any:
    cls = ts.types["builtin_interfaces/msg/Time"]
    return cls(sec=t_ns // 1_000_000_000, nanosec=t_ns % 1_000_000_000)


def header(t_ns: int, frame_id: str = "", *, ros2: bool = False, seq: int = 0) -> Any:
    ts = _ts(ros2)
    cls = ts.types["std_msgs/msg/Header"]
    if ros2:
        return cls(stamp=_time(ts, t_ns), frame_id=frame_id)
    return cls(seq=seq, stamp=_time(ts, t_ns), frame_id=frame_id)


def image_msg(
    t_ns: int,
    pixels: np.ndarray,
    encoding: str,
    *,
    ros2: bool = False,
    pad: int = 0,
    bigendian: bool = False,
) -> Any:
    """sensor_msgs/Image from an array (rows padded by `pad` bytes, 16-bit optionally BE)."""
    array = np.ascontiguousarray(pixels)
    if array.dtype == np.uint16:
        array = array.astype(">u2" if bigendian else "<u2")
    height, width = array.shape[:2]
    row = array.reshape(height, -1).view(np.uint8)
    if pad:
        row = np.concatenate([row, np.full((height, pad), 0xAB, np.uint8)], axis=1)
    cls = _ts(ros2).types["sensor_msgs/msg/Image"]
    return cls(
        header=header(t_ns, "camera", ros2=ros2),
        height=height,
        width=width,
        encoding=encoding,
        is_bigendian=int(bigendian),
        step=row.shape[1],
        data=np.ascontiguousarray(row).reshape(-1),
    )


def compressed_msg(t_ns: int, payload: bytes, fmt: str, *, ros2: bool = False) -> Any:
    cls = _ts(ros2).types["sensor_msgs/msg/CompressedImage"]
    return cls(
        header=header(t_ns, "camera", ros2=ros2),
        format=fmt,
        data=np.frombuffer(payload, np.uint8).copy(),
    )


def jpeg_bytes(rgb: np.ndarray, quality: int = 95) -> bytes:
    ok, buf = cv2.imencode(
        ".jpg", cv2.cvtColor(rgb, cv2.COLOR_RGB2BGR), [cv2.IMWRITE_JPEG_QUALITY, quality]
    )
    assert ok
    return bytes(buf)


def png_bytes(image: np.ndarray) -> bytes:
    ok, buf = cv2.imencode(".png", image)
    assert ok
    return bytes(buf)


def compressed_depth_bytes(depth_mm: np.ndarray) -> bytes:
    """compressed_depth_image_transport's layout: 12-byte ConfigHeader, then a 16-bit PNG."""
    return struct.pack("<iff", 0, 0.0, 0.0) + png_bytes(depth_mm.astype(np.uint16))


def joy_msg(t_ns: int, pressed: bool, *, ros2: bool = False) -> Any:
    cls = _ts(ros2).types["sensor_msgs/msg/Joy"]
    return cls(
        header=header(t_ns, ros2=ros2),
        axes=np.zeros(2, np.float32),
        buttons=np.array([int(pressed), 0], np.int32),
    )


def twist_msg(v: float, w: float, *, ros2: bool = False) -> Any:
    ts = _ts(ros2)
    vec = ts.types["geometry_msgs/msg/Vector3"]
    return ts.types["geometry_msgs/msg/Twist"](linear=vec(x=v, y=0.0, z=0.0), angular=vec(0, 0, w))


def odom_msg(t_ns: int, v: float, w: float, *, ros2: bool = False) -> Any:
    ts = _ts(ros2)
    t = ts.types
    pose = t["geometry_msgs/msg/Pose"](
        position=t["geometry_msgs/msg/Point"](x=0.0, y=0.0, z=0.0),
        orientation=t["geometry_msgs/msg/Quaternion"](x=0.0, y=0.0, z=0.0, w=1.0),
    )
    return t["nav_msgs/msg/Odometry"](
        header=header(t_ns, "odom", ros2=ros2),
        child_frame_id="base_link",
        pose=t["geometry_msgs/msg/PoseWithCovariance"](pose=pose, covariance=np.zeros(36)),
        twist=t["geometry_msgs/msg/TwistWithCovariance"](
            twist=twist_msg(v, w, ros2=ros2), covariance=np.zeros(36)
        ),
    )


def trigger_msg(t_ns: int, edge: str, *, ros2: bool = False) -> Any:
    return header(t_ns, edge, ros2=ros2)


def wheel_msg(left: float, right: float, *, ros2: bool = False) -> Any:
    t = _ts(ros2).types
    layout = t["std_msgs/msg/MultiArrayLayout"](dim=[], data_offset=0)
    return t["std_msgs/msg/Float64MultiArray"](layout=layout, data=np.array([left, right]))


@dataclass
class WalkerRecording:
    """A synthetic walker recording: what was written, for assertions."""

    messages: list[Msg]
    camera_stamps: list[int]
    dropped_after: list[int] = field(default_factory=list)  # indices (in stamps) after a gap
    duplicated: list[int] = field(default_factory=list)  # indices that repeat the previous


def camera_stamps(
    start_ns: int,
    n: int,
    *,
    drop: Iterable[int] = (),
    seed: int = 0,
    jitter_ms: float = 2.0,
) -> list[int]:
    """30 Hz stamps with jitter; nominal frames listed in `drop` are left out."""
    rng = np.random.default_rng(seed)
    dropped = set(drop)
    stamps = []
    for k in range(n):
        if k in dropped:
            continue
        stamps.append(start_ns + k * PERIOD_NS + int(rng.normal(0.0, jitter_ms * MS)))
    return stamps


def walker_recording(
    *,
    start_ns: int = 1_700_000_000 * 1_000_000_000,
    n_frames: int = 90,
    drop: Sequence[int] = (),
    duplicate: Sequence[int] = (),
    ros2: bool = False,
    rgb: str = "jpeg",
    depth: str = "16UC1",
    size: tuple[int, int] = (24, 32),
    seed: int = 0,
) -> WalkerRecording:
    """A short walker recording on the default topics: camera, joy, cmd_vel, odom, trigger.

    Args:
        start_ns: walker time of the first nominal camera frame.
        n_frames: nominal camera frames (before drops).
        drop: nominal frame numbers that are never recorded.
        duplicate: positions (after drops) whose message is written twice (same stamp, bytes).
        ros2: build ROS 2 message objects.
        rgb: "jpeg" (CompressedImage) or "rgb8" (Image).
        depth: "16UC1" (Image) or "compressedDepth".
        size: image height, width.
        seed: noise seed.
    """
    rng = np.random.default_rng(seed)
    stamps = camera_stamps(start_ns, n_frames, drop=drop, seed=seed)
    topics = contracts.DEFAULT_TOPICS
    rgb_topic = topics["rgb"] if rgb == "jpeg" else contracts.TOPIC_RGB_RAW
    depth_topic = topics["depth"] if depth == "16UC1" else contracts.TOPIC_DEPTH_COMPRESSED
    messages: list[Msg] = []
    height, width = size
    duplicated: list[int] = []
    dropped_after = [
        i for i in range(1, len(stamps)) if stamps[i] - stamps[i - 1] > 1.5 * PERIOD_NS
    ]
    for i, stamp in enumerate(stamps):
        rx = stamp + int(rng.uniform(15, 35) * MS)
        pixels = rng.integers(0, 255, (height, width, 3), dtype=np.uint8)
        depth_mm = rng.integers(300, 5000, (height, width), dtype=np.uint16)
        if rgb == "jpeg":
            rgb_msg = compressed_msg(stamp, jpeg_bytes(pixels), "jpeg", ros2=ros2)
            rgb_type = "sensor_msgs/msg/CompressedImage"
        else:
            rgb_msg = image_msg(stamp, pixels, "rgb8", ros2=ros2)
            rgb_type = "sensor_msgs/msg/Image"
        if depth == "16UC1":
            d_msg = image_msg(stamp, depth_mm, "16UC1", ros2=ros2)
            d_type = "sensor_msgs/msg/Image"
        else:
            d_msg = compressed_msg(
                stamp, compressed_depth_bytes(depth_mm), "16UC1; compressedDepth", ros2=ros2
            )
            d_type = "sensor_msgs/msg/CompressedImage"
        repeats = 2 if i in duplicate else 1
        if repeats == 2:
            duplicated.append(i)
        for r in range(repeats):
            messages.append(Msg(rgb_topic, rgb_type, rx + r * 3 * MS, rgb_msg))
            messages.append(Msg(depth_topic, d_type, rx + 1 * MS + r * 3 * MS, d_msg))
    end_ns = start_ns + n_frames * PERIOD_NS
    trigger_ns = start_ns - 500 * MS
    messages.append(
        Msg(
            topics["trigger"],
            "std_msgs/msg/Header",
            trigger_ns,
            trigger_msg(trigger_ns, "start", ros2=ros2),
        )
    )
    for k, t in enumerate(range(start_ns, end_ns, 20 * MS)):
        v = 0.5 if k > 20 else 0.0
        messages.append(
            Msg(topics["cmd_vel"], "geometry_msgs/msg/Twist", t, twist_msg(v, 0.0, ros2=ros2))
        )
        messages.append(
            Msg(
                topics["odom"],
                "nav_msgs/msg/Odometry",
                t + MS,
                odom_msg(t + MS, v * 0.9, 0.0, ros2=ros2),
            )
        )
    press = start_ns + 700 * MS
    messages.append(
        Msg(topics["joy"], "sensor_msgs/msg/Joy", press, joy_msg(press, True, ros2=ros2))
    )
    release = press + 100 * MS
    messages.append(
        Msg(topics["joy"], "sensor_msgs/msg/Joy", release, joy_msg(release, False, ros2=ros2))
    )
    messages.sort(key=lambda m: m.rx_ns)
    return WalkerRecording(messages, stamps, dropped_after, duplicated)


def write_ros1(path: Path, messages: Sequence[Msg], *, chunk_threshold: int | None = None) -> Path:
    """A ROS 1 bag (the name need not end in .bag: the writer does not care)."""
    writer = Writer1(path)
    if chunk_threshold is not None:
        writer.chunk_threshold = chunk_threshold
    writer.open()
    connections: dict[str, Any] = {}
    for m in messages:
        if m.topic not in connections:
            connections[m.topic] = writer.add_connection(m.topic, m.msgtype, typestore=TS1)
        writer.write(connections[m.topic], m.rx_ns, TS1.serialize_ros1(m.msg, m.msgtype))
    writer.close()
    return path


def write_ros1_killed(path: Path, messages: Sequence[Msg]) -> Path:
    """A ROS 1 bag whose recorder was killed: chunks on disk, no index, index_pos 0."""
    writer = Writer1(path)
    writer.chunk_threshold = 4096
    writer.open()
    connections: dict[str, Any] = {}
    for m in messages:
        if m.topic not in connections:
            connections[m.topic] = writer.add_connection(m.topic, m.msgtype, typestore=TS1)
        writer.write(connections[m.topic], m.rx_ns, TS1.serialize_ros1(m.msg, m.msgtype))
    assert writer.bio is not None
    writer.bio.flush()
    writer.bio.close()  # no close(): no index, header still says index_pos=0
    return path


def write_ros2(
    path: Path, messages: Sequence[Msg], *, storage: str = "mcap", version: int = 9
) -> Path:
    """A rosbag2 directory with MCAP or sqlite3 storage."""
    plugin = StoragePlugin.MCAP if storage == "mcap" else StoragePlugin.SQLITE3
    writer = Writer2(path, version=version, storage_plugin=plugin)  # type: ignore[arg-type]
    writer.open()
    connections: dict[str, Any] = {}
    for m in messages:
        if m.topic not in connections:
            connections[m.topic] = writer.add_connection(m.topic, m.msgtype, typestore=TS2)
        writer.write(connections[m.topic], m.rx_ns, TS2.serialize_cdr(m.msg, m.msgtype))
    writer.close()
    return path


def storage_file(bag_dir: Path) -> Path:
    (found,) = [p for p in bag_dir.iterdir() if p.suffix in (".mcap", ".db3")]
    return found


def break_metadata_qos(bag_dir: Path) -> None:
    """Make metadata.yaml's QoS differ from the storage file's (as on rosbag2's fixtures)."""
    meta = bag_dir / "metadata.yaml"
    text = meta.read_text()
    qos = (
        "offered_qos_profiles:\n"
        "          - history: keep_last\n"
        "            depth: 7\n"
        "            reliability: best_effort\n"
        "            durability: transient_local\n"
        "            deadline:\n              sec: 0\n              nsec: 0\n"
        "            lifespan:\n              sec: 0\n              nsec: 0\n"
        "            liveliness: automatic\n"
        "            liveliness_lease_duration:\n              sec: 0\n              nsec: 0\n"
        "            avoid_ros_namespace_conventions: false"
    )
    new, n = re.subn(r"offered_qos_profiles: *(\[\]|''|\"\")", qos, text)
    assert n > 0, text
    meta.write_text(new)


def make_pre_v8(bag_dir: Path) -> None:
    """Turn a version-9 sqlite3 rosbag2 into an old (version 5) one without type definitions."""
    db = storage_file(bag_dir)
    assert db.suffix == ".db3"
    con = sqlite3.connect(db)
    con.execute("DROP TABLE message_definitions")
    con.execute("UPDATE schema SET schema_version = 3")
    con.commit()
    con.close()
    meta = bag_dir / "metadata.yaml"
    text = meta.read_text()
    text = re.sub(r"version: \d+", "version: 5", text, count=1)
    text = re.sub(r"\n *type_description_hash: [^\n]*", "", text)
    text = re.sub(r"\n *ros_distro: [^\n]*", "", text)
    meta.write_text(text)


def truncate(path: Path, fraction: float = 0.6) -> Path:
    data = path.read_bytes()
    path.write_bytes(data[: int(len(data) * fraction)])
    return path


def rewrite_ros1(
    src: Path,
    dst: Path,
    topic: str,
    convert: Callable[[int, Any], list[tuple[int, Any]]],
    *,
    msgtype: str | None = None,
) -> Path:
    """Copy a ROS 1 bag, passing one topic's messages through `convert`.

    Args:
        src: the bag to copy.
        dst: the bag to write.
        topic: the topic whose messages are converted (the others are copied byte for byte).
        convert: (receive time, deserialised message) -> the (receive time, message) pairs to
            write instead: none drops the message, several add some.
        msgtype: the topic's new message type (default: unchanged).
    """
    from rosbags.rosbag1 import Reader as Reader1

    writer = Writer1(dst)
    writer.open()
    connections: dict[str, Any] = {}
    with Reader1(src) as reader:
        for connection, rx_ns, data in reader.messages():
            name = connection.topic
            if name != topic:
                if name not in connections:
                    connections[name] = writer.add_connection(
                        name, connection.msgtype, typestore=TS1
                    )
                writer.write(connections[name], rx_ns, data)
                continue
            new_type = msgtype or connection.msgtype
            if name not in connections:
                connections[name] = writer.add_connection(name, new_type, typestore=TS1)
            message = TS1.deserialize_ros1(data, connection.msgtype)
            for t_ns, replacement in convert(rx_ns, message):
                writer.write(connections[name], t_ns, TS1.serialize_ros1(replacement, new_type))
    writer.close()
    return dst


def blank_msg(msgtype: str, **fields: Any) -> Any:
    """A ROS 1 message of any type with zero / empty fields, except those given.

    Builds the wrong-typed messages of the guard tests (CameraInfo on a camera topic, String
    on the trigger) without a constructor per type.
    """
    _, definitions = TS1.fielddefs[msgtype]
    values: dict[str, Any] = {}
    for name, (nodetype, detail) in definitions:
        if name in fields:
            values[name] = fields[name]
        else:
            values[name] = _blank_field(int(nodetype), detail)
    return TS1.types[msgtype](**values)


_NUMPY_TYPES = {
    "bool": np.bool_, "int8": np.int8, "uint8": np.uint8, "byte": np.uint8, "char": np.uint8,
    "int16": np.int16, "uint16": np.uint16, "int32": np.int32, "uint32": np.uint32,
    "int64": np.int64, "uint64": np.uint64, "float32": np.float32, "float64": np.float64,
}  # fmt: skip


def _blank_field(nodetype: int, detail: Any) -> Any:
    if nodetype == 1:  # base type
        kind = detail[0]
        return "" if kind == "string" else False if kind == "bool" else 0
    if nodetype == 2:  # nested message
        return blank_msg(detail)
    (sub_type, sub_detail), length = detail  # array (3, fixed length) or sequence (4)
    count = length if nodetype == 3 else 0
    if int(sub_type) == 1 and sub_detail[0] in _NUMPY_TYPES:
        return np.zeros(count, dtype=_NUMPY_TYPES[sub_detail[0]])
    return [_blank_field(int(sub_type), sub_detail) for _ in range(count)]
