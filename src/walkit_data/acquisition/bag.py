"""The walker's recording of a simulated trial: a ROS 1 bag or a ROS 2 bag with MCAP storage.

Topics (docs/contracts.md, docs/internals.md): the lower camera's RGB (JPEG CompressedImage by
default, raw rgb8 Image with an option) and depth (16UC1 Image or compressedDepth), /joy,
/walker/cmd_vel (Twist), /walker/wheel_cmd (Float64MultiArray [V_left, V_right]), /walker/odom
and /walker/trigger (Header, frame_id "start"/"stop"). Messages are written in receive-time
order by merging lazily generated streams; camera frames are rendered as they are written.

Depth defaults to compressedDepth (12-byte ConfigHeader + lossless 16-bit PNG): at 160 x 160 a
trial takes ~30 MB with it and ~74 MB with raw 16UC1 Images (bench/simulate.py), and the PNG
decodes back to the identical array. `--depth 16UC1` writes the raw Images of docs/contracts.md.
"""

from __future__ import annotations

import heapq
import math
import struct
from collections.abc import Iterator
from dataclasses import dataclass, field
from pathlib import Path
from typing import Any, Literal

import numpy as np
import numpy.typing as npt
from rosbags.rosbag1 import Writer as Ros1Writer
from rosbags.rosbag2 import StoragePlugin
from rosbags.rosbag2 import Writer as Ros2Writer
from rosbags.typesys import Stores, get_typestore

from walkit_data.acquisition.camera import CameraModel, encode_jpeg, encode_png16
from walkit_data.acquisition.faults import FaultPlan
from walkit_data.acquisition.scenario import TrialScenario
from walkit_data.contracts import (
    DEFAULT_TOPICS,
    NS_PER_MS,
    NS_PER_S,
    TOPIC_DEPTH_COMPRESSED,
    TOPIC_RGB_RAW,
)
from walkit_data.errors import WalkitError

BagFormat = Literal["rosbag1", "mcap"]
RgbEncoding = Literal["jpeg", "rgb8"]
DepthEncoding = Literal["16UC1", "compressedDepth"]

CONTROL_RATE_HZ = 50.0
CAMERA_STAMP_SD_NS = 2 * NS_PER_MS
CAMERA_RX_DELAY_NS = (15 * NS_PER_MS, 35 * NS_PER_MS)
JOY_RELEASE_NS = (80 * NS_PER_MS, 120 * NS_PER_MS)
COLOR_FRAME = "camera_lower_color_optical_frame"
DEPTH_FRAME = "camera_lower_depth_optical_frame"
# compressed_depth_image_transport's ConfigHeader: int32 format + float32 depthParam[2].
COMPRESSED_DEPTH_HEADER = struct.pack("<iff", 0, 0.0, 0.0)


class BagWriterError(WalkitError):
    """The walker bag cannot be written."""


@dataclass(frozen=True)
class BagOptions:
    """How the walker's recording is stored."""

    format: BagFormat = "rosbag1"
    rgb: RgbEncoding = "jpeg"
    depth: DepthEncoding = "compressedDepth"
    jpeg_quality: int = 90

    def topics(self) -> dict[str, str]:
        """Topic names by key (contracts.DEFAULT_TOPICS, with the image topics of the options)."""
        topics = dict(DEFAULT_TOPICS)
        if self.rgb == "rgb8":
            topics["rgb"] = TOPIC_RGB_RAW
        if self.depth == "compressedDepth":
            topics["depth"] = TOPIC_DEPTH_COMPRESSED
        return topics


@dataclass
class CameraSchedule:
    """When each nominal camera frame was captured, stamped and received."""

    rate_hz: float
    capture_ns: npt.NDArray[np.int64]  # true capture times (what is rendered)
    stamp_ns: npt.NDArray[np.int64]  # header.stamp (jittered)
    rx_rgb_ns: npt.NDArray[np.int64]
    rx_depth_ns: npt.NDArray[np.int64]
    dropped: set[int] = field(default_factory=set)
    duplicated: set[int] = field(default_factory=set)

    @property
    def n_frames(self) -> int:
        return len(self.capture_ns)


def camera_capture_times(
    scenario: TrialScenario, rate_hz: float, rng: np.random.Generator
) -> npt.NDArray[np.int64]:
    """Nominal capture times: the camera free-runs at `rate_hz` from a random phase."""
    period = NS_PER_S / rate_hz
    first = scenario.start_ns + rng.uniform(0.0, period)
    count = int((scenario.end_ns - 40 * NS_PER_MS - first) // period) + 1
    return np.round(first + np.arange(max(count, 0)) * period).astype(np.int64)


def plan_camera(
    capture_ns: npt.NDArray[np.int64],
    rate_hz: float,
    faults: FaultPlan,
    rng: np.random.Generator,
) -> CameraSchedule:
    """Stamp jitter (sigma 2 ms, bursts from faults) and receive delays (15-35 ms)."""
    n = len(capture_ns)
    sd = np.full(n, float(CAMERA_STAMP_SD_NS))
    for burst in faults.jitter_bursts:
        sd[burst.first_frame : burst.last_frame + 1] = burst.sd_ns
    stamp = capture_ns + np.round(rng.normal(0.0, 1.0, n) * sd).astype(np.int64)
    low, high = CAMERA_RX_DELAY_NS
    rx_rgb = stamp + rng.integers(low, high, n)
    rx_depth = stamp + rng.integers(low, high, n)
    return CameraSchedule(
        rate_hz=rate_hz,
        capture_ns=capture_ns,
        stamp_ns=stamp,
        rx_rgb_ns=rx_rgb,
        rx_depth_ns=rx_depth,
        dropped=set(faults.dropped_frames),
        duplicated=set(faults.duplicated_frames),
    )


@dataclass(frozen=True)
class BagInfo:
    """What was written: the bag path (file or rosbag2 folder), message counts, bytes."""

    path: Path
    messages: dict[str, int]
    bytes_written: int
    truncated_file: Path | None = None
    truncated_from_bytes: int | None = None


class _Messages:
    """Builds and serialises the messages of one ROS distribution's typestore."""

    def __init__(self, ros1: bool) -> None:
        self.ros1 = ros1
        self.store = get_typestore(Stores.ROS1_NOETIC if ros1 else Stores.ROS2_HUMBLE)
        types = self.store.types
        self.Time = types["builtin_interfaces/msg/Time"]
        self.Header = types["std_msgs/msg/Header"]
        self.Image = types["sensor_msgs/msg/Image"]
        self.CompressedImage = types["sensor_msgs/msg/CompressedImage"]
        self.Joy = types["sensor_msgs/msg/Joy"]
        self.Twist = types["geometry_msgs/msg/Twist"]
        self.Vector3 = types["geometry_msgs/msg/Vector3"]
        self.Float64MultiArray = types["std_msgs/msg/Float64MultiArray"]
        self.MultiArrayLayout = types["std_msgs/msg/MultiArrayLayout"]
        self.MultiArrayDimension = types["std_msgs/msg/MultiArrayDimension"]
        self.Odometry = types["nav_msgs/msg/Odometry"]
        self.PoseWithCovariance = types["geometry_msgs/msg/PoseWithCovariance"]
        self.TwistWithCovariance = types["geometry_msgs/msg/TwistWithCovariance"]
        self.Pose = types["geometry_msgs/msg/Pose"]
        self.Point = types["geometry_msgs/msg/Point"]
        self.Quaternion = types["geometry_msgs/msg/Quaternion"]
        self._seq: dict[str, int] = {}

    def serialize(self, message: Any) -> bytes:
        msgtype = message.__msgtype__
        if self.ros1:
            return bytes(self.store.serialize_ros1(message, msgtype))
        return bytes(self.store.serialize_cdr(message, msgtype))

    def header(self, stamp_ns: int, frame_id: str, stream: str) -> Any:
        sec, nanosec = divmod(int(stamp_ns), NS_PER_S)
        stamp = self.Time(sec=sec, nanosec=nanosec)
        if self.ros1:
            seq = self._seq.get(stream, 0)
            self._seq[stream] = seq + 1
            return self.Header(seq=seq, stamp=stamp, frame_id=frame_id)
        return self.Header(stamp=stamp, frame_id=frame_id)


_Item = tuple[int, int, str, bytes]  # receive time, tie-break order, topic key, payload


class _Sink:
    """A bag being written: rosbag1 file or rosbag2 (MCAP) folder."""

    def __init__(self, path: Path, options: BagOptions, messages: _Messages) -> None:
        self.path = path
        self.writer: Ros1Writer | Ros2Writer
        if options.format == "rosbag1":
            self.writer = Ros1Writer(path)
        elif options.format == "mcap":
            self.writer = Ros2Writer(path, version=9, storage_plugin=StoragePlugin.MCAP)
        else:
            raise BagWriterError(f"unknown bag format {options.format!r}", path=path)
        self.writer.open()
        self.messages = messages
        self.connections: dict[str, Any] = {}
        self.counts: dict[str, int] = {}

    def add(self, key: str, topic: str, msgtype: str) -> None:
        self.connections[key] = self.writer.add_connection(
            topic, msgtype, typestore=self.messages.store
        )
        self.counts[topic] = 0

    def write(self, key: str, rx_ns: int, payload: bytes) -> None:
        connection = self.connections[key]
        self.writer.write(connection, int(rx_ns), payload)
        self.counts[connection.topic] += 1

    def close(self) -> None:
        self.writer.close()


def write_walker_bag(
    path: Path,
    scenario: TrialScenario,
    camera: CameraModel,
    schedule: CameraSchedule,
    options: BagOptions,
    rng: np.random.Generator,
    *,
    stop_trigger: bool = True,
    truncate_fraction: float | None = None,
) -> BagInfo:
    """Write the walker's recording of one trial.

    Args:
        path: walker.bag (rosbag1) or the walker/ folder (mcap); must not exist.
        scenario: the trial's truth.
        camera: the trial's camera model.
        schedule: camera capture/stamp/receive times and dropped/duplicated frames.
        options: storage format and image encodings.
        rng: the trial's bag stream (control-message delays, joystick releases).
            The wheel velocities (eq. 3.1) are the planner's, as the scenario holds them.
        stop_trigger: False drops the stop edge (a `--faults` missing stop trigger).
        truncate_fraction: a `--faults` truncation: cut the bag file at this fraction of its size.

    Returns:
        What was written.

    Raises:
        BagWriterError: the bag cannot be written.
    """
    messages = _Messages(ros1=options.format == "rosbag1")
    topics = options.topics()
    try:
        sink = _Sink(path, options, messages)
    except Exception as exc:
        raise BagWriterError(f"cannot create bag: {exc}", path=path) from exc
    try:
        types = {
            "rgb": "sensor_msgs/msg/CompressedImage"
            if options.rgb == "jpeg"
            else "sensor_msgs/msg/Image",
            "depth": "sensor_msgs/msg/CompressedImage"
            if options.depth == "compressedDepth"
            else "sensor_msgs/msg/Image",
            "joy": "sensor_msgs/msg/Joy",
            "cmd_vel": "geometry_msgs/msg/Twist",
            "wheel_cmd": "std_msgs/msg/Float64MultiArray",
            "odom": "nav_msgs/msg/Odometry",
            "trigger": "std_msgs/msg/Header",
        }
        for key in ("rgb", "depth", "joy", "cmd_vel", "wheel_cmd", "odom", "trigger"):
            sink.add(key, topics[key], types[key])
        streams = [
            _camera_stream(camera, schedule, options, messages),
            _control_stream(scenario, messages, rng),
            _odom_stream(scenario, messages, rng),
            _joy_stream(scenario, messages, rng),
            _trigger_stream(scenario, messages, stop_trigger),
        ]
        for rx_ns, _, key, payload in heapq.merge(*streams):
            sink.write(key, rx_ns, payload)
    except WalkitError:
        raise
    except Exception as exc:
        raise BagWriterError(f"cannot write bag: {type(exc).__name__}: {exc}", path=path) from exc
    finally:
        sink.close()
    data_file = path if options.format == "rosbag1" else _mcap_file(path)
    size = data_file.stat().st_size
    if truncate_fraction is not None:
        cut = int(size * truncate_fraction)
        with data_file.open("r+b") as handle:
            handle.truncate(cut)
        return BagInfo(path, dict(sink.counts), cut, data_file, size)
    return BagInfo(path, dict(sink.counts), size)


def _mcap_file(folder: Path) -> Path:
    files = sorted(folder.glob("*.mcap"))
    if not files:
        raise BagWriterError("rosbag2 folder holds no .mcap file", path=folder)
    return files[0]


def _camera_stream(
    camera: CameraModel, schedule: CameraSchedule, options: BagOptions, messages: _Messages
) -> Iterator[_Item]:
    events: list[tuple[int, int, str]] = []  # (rx, frame, key)
    for frame in range(schedule.n_frames):
        if frame in schedule.dropped:
            continue
        copies = 2 if frame in schedule.duplicated else 1
        for copy in range(copies):
            extra = copy * 3 * NS_PER_MS  # a duplicate arrives a few ms after the original
            events.append((int(schedule.rx_rgb_ns[frame]) + extra, frame, "rgb"))
            events.append((int(schedule.rx_depth_ns[frame]) + extra, frame, "depth"))
    events.sort()
    batch = camera.prepare(schedule.capture_ns)
    cache: dict[int, tuple[bytes, bytes]] = {}
    for order, (rx, frame, key) in enumerate(events):
        if frame not in cache:
            cache[frame] = _encode_frame(batch.render(frame), schedule, frame, options, messages)
            for old in [k for k in cache if k < frame - 4]:
                del cache[old]
        rgb, depth = cache[frame]
        yield rx, order, key, rgb if key == "rgb" else depth


def _encode_frame(
    frame: Any, schedule: CameraSchedule, index: int, options: BagOptions, messages: _Messages
) -> tuple[bytes, bytes]:
    stamp = int(schedule.stamp_ns[index])
    height, width = frame.depth.shape
    if options.rgb == "jpeg":
        rgb_msg = messages.CompressedImage(
            header=messages.header(stamp, COLOR_FRAME, "rgb"),
            format="jpeg",
            data=np.frombuffer(encode_jpeg(frame.rgb, options.jpeg_quality), dtype=np.uint8),
        )
    else:
        rgb_msg = messages.Image(
            header=messages.header(stamp, COLOR_FRAME, "rgb"),
            height=height,
            width=width,
            encoding="rgb8",
            is_bigendian=0,
            step=width * 3,
            data=np.ascontiguousarray(frame.rgb).reshape(-1),
        )
    if options.depth == "compressedDepth":
        depth_msg = messages.CompressedImage(
            header=messages.header(stamp, DEPTH_FRAME, "depth"),
            format="16UC1; compressedDepth png",
            data=np.frombuffer(COMPRESSED_DEPTH_HEADER + encode_png16(frame.depth), dtype=np.uint8),
        )
    else:
        depth_msg = messages.Image(
            header=messages.header(stamp, DEPTH_FRAME, "depth"),
            height=height,
            width=width,
            encoding="16UC1",
            is_bigendian=0,
            step=width * 2,
            data=np.ascontiguousarray(frame.depth.astype("<u2")).view(np.uint8).reshape(-1),
        )
    return messages.serialize(rgb_msg), messages.serialize(depth_msg)


def control_times(scenario: TrialScenario) -> npt.NDArray[np.int64]:
    """Times of /walker/cmd_vel and /walker/wheel_cmd: 50 Hz plus every VEL reference change."""
    period = NS_PER_S / CONTROL_RATE_HZ
    grid = scenario.start_ns + np.round(
        np.arange(int((scenario.end_ns - scenario.start_ns) // period) + 1) * period
    ).astype(np.int64)
    changes = np.array([event.t_ns for event in scenario.vel_events], dtype=np.int64)
    return np.unique(np.concatenate([grid, changes]))


def _control_stream(
    scenario: TrialScenario, messages: _Messages, rng: np.random.Generator
) -> Iterator[_Item]:
    times = control_times(scenario)
    index = scenario.sample_index(times)
    # Receive times stay in order even where a reference change falls just after a 50 Hz tick.
    received = np.maximum.accumulate(times + rng.integers(0, NS_PER_MS, len(times)))
    dim = [messages.MultiArrayDimension(label="wheels", size=2, stride=2)]
    layout = messages.MultiArrayLayout(dim=dim, data_offset=0)
    for k in range(len(times)):
        i = int(index[k])
        rx = int(received[k])
        twist = messages.Twist(
            linear=messages.Vector3(x=float(scenario.v_ref[i]), y=0.0, z=0.0),
            angular=messages.Vector3(x=0.0, y=0.0, z=float(scenario.w_ref[i])),
        )
        wheels = messages.Float64MultiArray(
            layout=layout,
            data=np.array(
                [float(scenario.wheel_left[i]), float(scenario.wheel_right[i])], dtype=np.float64
            ),
        )
        yield rx, 2 * k, "cmd_vel", messages.serialize(twist)
        yield rx, 2 * k + 1, "wheel_cmd", messages.serialize(wheels)


def _odom_stream(
    scenario: TrialScenario, messages: _Messages, rng: np.random.Generator
) -> Iterator[_Item]:
    period = NS_PER_S / CONTROL_RATE_HZ
    count = int((scenario.end_ns - scenario.start_ns) // period) + 1
    times = scenario.start_ns + np.round(np.arange(count) * period).astype(np.int64)
    source = scenario.t_ns.astype(np.float64)
    t = times.astype(np.float64)
    x = np.interp(t, source, scenario.walker_xy[:, 0])
    y = np.interp(t, source, scenario.walker_xy[:, 1])
    heading = np.interp(t, source, scenario.walker_heading)
    v = np.interp(t, source, scenario.v_meas)
    w = np.interp(t, source, scenario.w_meas)
    received = np.maximum.accumulate(times + rng.integers(0, NS_PER_MS, count))
    covariance = np.zeros(36, dtype=np.float64)
    for k in range(count):
        pose = messages.Pose(
            position=messages.Point(x=float(x[k]), y=float(y[k]), z=0.0),
            orientation=messages.Quaternion(
                x=0.0, y=0.0, z=math.sin(heading[k] / 2), w=math.cos(heading[k] / 2)
            ),
        )
        twist = messages.Twist(
            linear=messages.Vector3(x=float(v[k]), y=0.0, z=0.0),
            angular=messages.Vector3(x=0.0, y=0.0, z=float(w[k])),
        )
        odom = messages.Odometry(
            header=messages.header(int(times[k]), "odom", "odom"),
            child_frame_id="base_link",
            pose=messages.PoseWithCovariance(pose=pose, covariance=covariance),
            twist=messages.TwistWithCovariance(twist=twist, covariance=covariance),
        )
        yield int(received[k]), k, "odom", messages.serialize(odom)


def joy_messages(scenario: TrialScenario, rng: np.random.Generator) -> list[tuple[int, list[int]]]:
    """The /joy button states: (time, buttons) for every press and release, in time order."""
    presses = sorted(scenario.joy_presses, key=lambda press: press.t_ns)
    states: list[tuple[int, list[int]]] = []
    for number, press in enumerate(presses):
        buttons = [0] * max(4, press.button + 1)
        pressed = list(buttons)
        pressed[press.button] = 1
        release = press.t_ns + int(rng.integers(*JOY_RELEASE_NS))
        if number + 1 < len(presses):
            # A double press releases before the second press.
            release = min(release, (press.t_ns + presses[number + 1].t_ns) // 2)
        states.append((press.t_ns, pressed))
        states.append((release, buttons))
    return states


def _joy_stream(
    scenario: TrialScenario, messages: _Messages, rng: np.random.Generator
) -> Iterator[_Item]:
    last_rx = 0
    for k, (t_ns, buttons) in enumerate(joy_messages(scenario, rng)):
        last_rx = max(last_rx, t_ns + int(rng.integers(0, NS_PER_MS)))
        joy = messages.Joy(
            header=messages.header(t_ns, "joy", "joy"),
            axes=np.zeros(2, dtype=np.float32),
            buttons=np.array(buttons, dtype=np.int32),
        )
        yield last_rx, k, "joy", messages.serialize(joy)


def _trigger_stream(
    scenario: TrialScenario, messages: _Messages, stop_trigger: bool
) -> Iterator[_Item]:
    edges = [(scenario.trigger_start_ns, "start")]
    if stop_trigger and scenario.trigger_stop_ns is not None:
        edges.append((scenario.trigger_stop_ns, "stop"))
    for k, (t_ns, kind) in enumerate(edges):
        yield t_ns, k, "trigger", messages.serialize(messages.header(t_ns, kind, "trigger"))
