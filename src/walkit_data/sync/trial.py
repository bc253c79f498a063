"""One raw trial read in a single streaming pass: walker streams from the bag, Xsens from MVNX."""

from __future__ import annotations

import tomllib
from collections.abc import Sequence
from dataclasses import dataclass, field
from itertools import pairwise
from pathlib import Path
from typing import Any

import numpy as np
import numpy.typing as npt

from walkit_data import contracts
from walkit_data.config_keys import check_keys
from walkit_data.sync.bags import BagReader, RawMessage
from walkit_data.sync.camera import CameraMessages
from walkit_data.sync.consistency import Waivers
from walkit_data.sync.errors import BagError, MvnxError, SyncError
from walkit_data.sync.export import DEFAULT_LAYOUT, ExportLayout
from walkit_data.sync.messages import (
    BOOL_TYPES,
    HEADER_TYPES,
    JOY_TYPES,
    ODOMETRY_TYPES,
    TWIST_TYPES,
    LayoutError,
    header_stamps,
    header_values,
    joy_values,
    odometry_arrays,
    twist_arrays,
)
from walkit_data.sync.missing import MissingValues, rows_not_finite
from walkit_data.sync.roles import CAMERA_ROLES, TOPIC_ROLES, candidates, missing_role_message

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
    export: ExportLayout = DEFAULT_LAYOUT  # the [export] table: WALKit folder export patterns
    circuits: tuple[str, ...] = ()  # [[protocol.circuits]] names; () when not stated
    turn_angle_deg: float = 90.0  # [protocol.phases] turn_angle_deg (the WALKit quarter turn)
    waivers: Waivers = field(default_factory=Waivers)  # [sync.waive]: consistency/waivers.py

    @classmethod
    def load(cls, raw: Path) -> AcquisitionConfig:
        """Read raw/acquisition.toml; a missing file gives the defaults.

        Raises:
            SyncError: the file exists but is not valid TOML, has mistyped fields or an unknown
                key in `[topics]` (named with the nearest valid one).
        """
        path = raw / contracts.ACQUISITION_FILE
        if not path.exists():
            return cls()
        try:
            # utf-8-sig: a lab's acquisition.toml saved by Notepad starts with a byte order mark
            data = tomllib.loads(path.read_text(encoding="utf-8-sig"))
        except (OSError, tomllib.TOMLDecodeError, UnicodeDecodeError) as exc:
            raise SyncError(f"cannot read acquisition file: {exc}", path=path) from exc
        try:
            topics = dict(contracts.DEFAULT_TOPICS)
            given = dict(data.get("topics", {}))
            check_keys(given, contracts.DEFAULT_TOPICS, "[topics]", path=path, error=SyncError)
            topics.update({str(k): str(v) for k, v in given.items()})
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
                export=ExportLayout.from_table(dict(data.get("export", {})), where=str(path)),
                circuits=tuple(
                    str(dict(c)["name"])
                    for c in dict(data.get("protocol", {})).get("circuits", [])
                    if "name" in dict(c)
                ),
                turn_angle_deg=float(
                    dict(dict(data.get("protocol", {})).get("phases", {})).get(
                        "turn_angle_deg", 90.0
                    )
                ),
                waivers=Waivers.from_sync_table(dict(data.get("sync", {})), path=path),
            )
        except (TypeError, ValueError) as exc:
            raise SyncError(f"invalid acquisition file: {exc}", path=path) from exc


@dataclass
class WalkerStreams:
    """Everything sync keeps from one walker bag (no image is decoded)."""

    bag_path: Path
    bag_format: str
    cameras: dict[str, CameraMessages]  # "rgb" / "depth"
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
    camera_refs: dict[str, list[str]]  # camera role -> each message's frame reference
    missing: list[MissingValues] = field(default_factory=list)  # topics with values not numbers

    @classmethod
    def camera_only(
        cls,
        source: Path,
        cameras: dict[str, CameraMessages],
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


def resolve_roles(
    bag: BagReader, configured: dict[str, str], warnings: list[str]
) -> dict[str, str]:
    """Role -> the topic read for it: the first of its candidates (roles.py) with messages.

    A fallback used is said in `warnings`; a role none of whose candidates has messages is left
    out.

    Raises:
        BagError: a required group (the cameras, the odometry) with no role found, naming the
            bag, the trial, the roles and the topics tried for each.
    """
    present = {name: summary.count for name, summary in bag.topics.items()}
    found: dict[str, str] = {}
    groups: dict[str, dict[str, tuple[str, ...]]] = {}
    for role, spec in TOPIC_ROLES.items():
        tried = candidates(role, configured)
        topic = next((t for t in tried if present.get(t, 0) > 0), None)
        if topic is not None:
            found[role] = topic
            if topic != configured[role]:
                warnings.append(f"{spec.label}: {configured[role]} absent, used {topic}")
        if spec.required:
            groups.setdefault(spec.required, {})[role] = tried
    for roles in groups.values():
        if not any(role in found for role in roles):
            raise BagError(missing_role_message(roles, present), path=bag.path, trial=bag.trial)
    return found


def _carries_header(bag: BagReader, msgtype: str) -> bool:
    fields = bag.reader.typestore.fielddefs.get(msgtype)
    if fields is None:
        return False
    return any(name == "header" and detail[1] in HEADER_TYPES for name, detail in fields[1])


def check_topic_types(bag: BagReader, roles: dict[str, str]) -> None:
    """Refuse a topic whose message type is not what its role needs (before reading it).

    Args:
        bag: the open bag.
        roles: role ("odom", "rgb", ...) -> the topic read for it; absent topics are skipped.

    Raises:
        BagError: naming the topic, the role, the type found and the types the role needs.
    """
    topics = bag.topics
    for role, topic in roles.items():
        summary = topics.get(topic)
        if summary is None or summary.count == 0:
            continue
        found = summary.msgtype
        if found in TOPIC_ROLES[role].msgtypes or (
            role == "trigger" and _carries_header(bag, found)
        ):
            continue
        raise BagError(
            f"topic {topic} has type {found or 'unknown'}, but its role {role} needs "
            f"{TOPIC_ROLES[role].needs} (name the right topic in acquisition.toml [topics] {role})",
            path=bag.path,
            trial=bag.trial,
        )


def bool_trigger_edges(
    rx_ns: Sequence[int], levels: Sequence[bool], *, topic: str, path: Path, trial: str
) -> list[tuple[int, str]]:
    """Edges of a std_msgs/Bool trigger: rising = start, falling = stop.

    The trigger line idles low, so a first True is the rising edge when the topic publishes its
    changes only; a topic that repeats its level (published at a rate) and opens high was
    already high before the bag started: its rise is not in the bag. Bool has no stamp: the
    edges sit at the receive times. More than one rising edge cannot be told apart (which
    started the suit?). Both are refused rather than half-used.

    Raises:
        BagError: more than one rising or falling edge, or a level topic that opens high.
    """
    repeats = any(a == b for a, b in pairwise(levels))
    if levels and levels[0] and repeats:
        raise BagError(
            f"trigger topic {topic} is a std_msgs/Bool level that is already high when the bag "
            "starts: the start edge was not recorded",
            path=path,
            trial=trial,
        )
    edges: list[tuple[int, str]] = []
    previous = False
    for t, level in zip(rx_ns, levels, strict=True):
        if level and not previous:
            edges.append((int(t), "start"))
        elif previous and not level:
            edges.append((int(t), "stop"))
        previous = bool(level)
    rises = sum(edge == "start" for _, edge in edges)
    falls = len(edges) - rises
    if rises > 1 or falls > 1:
        raise BagError(
            f"trigger topic {topic} is std_msgs/Bool with {rises} rising and {falls} falling "
            "edges: one rise (start) and at most one fall (stop) expected; refusing to guess "
            "which started the Xsens recording",
            path=path,
            trial=trial,
        )
    return edges


_BATCH = 4096  # small messages held as bytes before they are turned into arrays
_RECENT = 3  # camera messages each one is compared with (a repeat arrives just after)


class _CameraTopic:
    """One camera topic while streaming: receive times, stamp bytes and content ids.

    Sync keeps no image: a message's content id is that of the recent message (one of the
    last three on the topic) whose bytes after the stamp it repeats exactly, else its own
    position; lengths and a few samples rule out almost every pair before bytes are compared.
    """

    __slots__ = ("content", "heads", "recent", "rx")

    def __init__(self) -> None:
        self.rx: list[int] = []
        self.heads: list[bytes] = []
        self.content: list[int] = []
        self.recent: list[tuple[bytes, int]] = []

    def add(self, rx: int, data: bytes) -> None:
        position = len(self.rx)
        self.rx.append(rx)
        self.heads.append(data[:12])
        content = position
        size = len(data)
        for previous, previous_id in self.recent:
            if len(previous) == size and _same_after_stamp(previous, data):
                content = previous_id
                break
        self.content.append(content)
        recent = self.recent
        recent.insert(0, (data, content))
        if len(recent) > _RECENT:
            recent.pop()


def _same_after_stamp(a: bytes, b: bytes) -> bool:
    # seq and stamp excluded: a frozen camera repeats its bytes under new stamps
    n = len(a)
    if n != len(b):
        return False
    if n > 140:
        middle = n // 2
        for first in (12, middle, n - 64):
            if a[first : first + 64] != b[first : first + 64]:
                return False
    return bytes(a[12:]) == bytes(b[12:])


class _SmallTopic:
    """One topic of small messages while streaming: bytes in batches, then arrays."""

    __slots__ = ("arrays", "data", "index", "rx", "topic")

    def __init__(self, topic: str) -> None:
        self.topic = topic
        self.rx: list[int] = []
        self.data: list[bytes] = []
        self.index = 0  # position on the topic of data[0]
        self.arrays: list[tuple[IntArray, FloatArray, FloatArray]] = []


def read_walker(bag_path: Path, config: AcquisitionConfig, *, trial: str) -> WalkerStreams:
    """Stream a walker bag once, keeping stamps and references of camera frames and the
    joystick, velocity, odometry and trigger values.

    One pass over every topic sync needs, in bag order; the small messages are read from their
    bytes in bulk (`walkit_data.sync.messages`), and deserialised with the bag's definitions
    only where their layout is not the standard one. Topics are found by role (roles.py).

    Args:
        bag_path: walker.bag, a rosbag2 directory or a single MCAP/db3 file.
        config: topic names and rates.
        trial: "S01/T01", for messages.

    Returns:
        The walker streams.

    Raises:
        BagError: unreadable bag, missing odometry / camera, a topic of the wrong type for its
            role, or a Bool trigger with more than one start or stop edge.
    """
    warnings: list[str] = []
    with BagReader(bag_path, trial=trial) as bag:
        found = resolve_roles(bag, config.topics, warnings)
        camera_topics = {role: found[role] for role in CAMERA_ROLES if role in found}
        # An optional walker topic without messages is still asked for: it streams nothing.
        walker_topics = {
            role: found.get(role, config.topics[role])
            for role in TOPIC_ROLES
            if role not in CAMERA_ROLES
        }
        check_topic_types(bag, {**camera_topics, **walker_topics})
        walker_pass = _WalkerPass(bag, camera_topics, walker_topics, trial=trial)
        for topic, rx, data in bag.stream(walker_pass.wanted):
            walker_pass.add(topic, rx, data)
        trig = walker_pass.trigger_edges(warnings)
        walker_pass.flush()
        cameras = walker_pass.cameras()
        msgtypes = {key: walker_pass.types.get(topic, "") for key, topic in camera_topics.items()}
        warnings.extend(bag.warnings)
        counts = {name: summary.count for name, summary in bag.topics.items()}
        fmt = bag.format.value
    # internals.md frame references: the bag's name in its raw trial folder, topic, position
    refs = {
        key: [f"bag:{bag_path.name}:{stream.topic}#{int(n)}" for n in stream.index]
        for key, stream in cameras.items()
    }
    missing: list[MissingValues] = []
    odom_t, odom_v, odom_w = _finite_messages(
        _sorted(walker_pass.odom), walker_pass.odom.topic, "odometry interpolated across them",
        missing, warnings, bag_path, trial,
    )  # fmt: skip
    cmd_t, cmd_v, cmd_w = _finite_messages(
        _sorted(walker_pass.cmd), walker_pass.cmd.topic, "the reference before each stays in force",
        missing, warnings, bag_path, trial,
    )  # fmt: skip
    return WalkerStreams(
        bag_path=bag_path,
        bag_format=fmt,
        cameras=cameras,
        camera_msgtypes=msgtypes,
        joy_t=np.asarray(walker_pass.joy_t, dtype=np.int64),
        joy_buttons=walker_pass.joy_buttons,
        cmd_t=cmd_t,
        cmd_v=cmd_v,
        cmd_w=cmd_w,
        odom_t=odom_t,
        odom_v=odom_v,
        odom_w=odom_w,
        trigger_t=np.asarray([t[0] for t in trig], dtype=np.int64),
        trigger_edges=[t[1] for t in trig],
        counts=counts,
        warnings=warnings,
        camera_refs=refs,
        missing=missing,
    )


def _finite_messages(
    arrays: tuple[IntArray, FloatArray, FloatArray],
    topic: str,
    consequence: str,
    missing: list[MissingValues],
    warnings: list[str],
    bag_path: Path,
    trial: str,
) -> tuple[IntArray, FloatArray, FloatArray]:
    """A velocity topic's (t, v, w) without the messages whose v or w is not a number.

    Raises:
        BagError: more than `missing.REFUSED_SHARE` of the topic's messages are not numbers.
    """
    t, v, w = arrays
    bad = rows_not_finite(np.column_stack([v, w]))
    if not bad.any():
        return t, v, w
    record = MissingValues("walker", topic, int(bad.sum()), bad.size, "messages",
                           int(np.argmax(bad)))  # fmt: skip
    if record.refused:
        raise BagError(record.refusal(), path=bag_path, trial=trial)
    missing.append(record)
    warnings.append(f"{record.describe()}: dropped ({consequence})")
    keep = ~bad
    return t[keep], v[keep], w[keep]


class _WalkerPass:
    """What one pass over a walker bag keeps, message by message, in bag order."""

    def __init__(
        self,
        bag: BagReader,
        camera_topics: dict[str, str],
        walker_topics: dict[str, str],
        *,
        trial: str,
    ) -> None:
        self.bag = bag
        self.trial = trial
        self.ros2 = bag.is_ros2
        self.types = {name: summary.msgtype for name, summary in bag.topics.items()}
        self.camera_topics = camera_topics
        self.cams = {topic: _CameraTopic() for topic in camera_topics.values()}
        self.odom = _SmallTopic(walker_topics["odom"])
        self.cmd = _SmallTopic(walker_topics["cmd_vel"])
        self.small = {self.odom.topic: self.odom, self.cmd.topic: self.cmd}
        self.joy_topic = walker_topics["joy"]
        self.trigger_topic = walker_topics["trigger"]
        self.bool_trigger = self.types.get(self.trigger_topic, "") in BOOL_TYPES
        self.joy_t: list[int] = []
        self.joy_buttons: list[npt.NDArray[np.int32]] = []
        self.trig: list[tuple[int, str]] = []
        self.levels: list[tuple[int, bool]] = []
        self.counters = {self.joy_topic: 0, self.trigger_topic: 0}
        self.adders = {topic: camera.add for topic, camera in self.cams.items()}
        self.wanted = {
            *camera_topics.values(), self.odom.topic, self.cmd.topic, self.joy_topic,
            self.trigger_topic,
        }  # fmt: skip

    def add(self, topic: str, rx: int, data: bytes) -> None:
        """Keep one message: camera stamps and bytes, small values in batches, joy, trigger."""
        add = self.adders.get(topic)
        if add is not None:
            add(rx, data)
            return
        bucket = self.small.get(topic)
        if bucket is not None:
            bucket.rx.append(rx)
            bucket.data.append(data)
            if len(bucket.data) >= _BATCH:
                _flush(self.bag, bucket, self.types.get(topic, ""), self.ros2)
            return
        index = self.counters[topic]
        self.counters[topic] = index + 1
        message = RawMessage(topic, self.types.get(topic, ""), index, int(rx), data)
        if topic == self.joy_topic:
            stamp, buttons = _joy(self.bag, message, self.ros2)
            self.joy_t.append(stamp)
            self.joy_buttons.append(buttons)
        elif self.bool_trigger:
            self.levels.append((int(rx), bool(self.bag.deserialize(message).data)))
        else:
            self.trig.append(_trigger(self.bag, message, self.ros2))

    def trigger_edges(self, warnings: list[str]) -> list[tuple[int, str]]:
        """The trigger's (time, edge) pairs; a Bool trigger's edges from its levels."""
        if not self.bool_trigger:
            return self.trig
        bag = self.bag
        edges = bool_trigger_edges(
            [t for t, _ in self.levels],
            [level for _, level in self.levels],
            topic=self.trigger_topic,
            path=bag.path,
            trial=self.trial,
        )
        warnings.append(
            f"trigger {self.trigger_topic} is std_msgs/Bool: edges read at receive times "
            "(rising = start, falling = stop)"
        )
        return edges

    def flush(self) -> None:
        """Turn the small topics' last held bytes into arrays."""
        for bucket in self.small.values():
            _flush(self.bag, bucket, self.types.get(bucket.topic, ""), self.ros2)

    def cameras(self) -> dict[str, CameraMessages]:
        """Each camera role's messages: header stamps, receive times, positions, content ids."""
        bag = self.bag
        cameras = {}
        for key, topic in self.camera_topics.items():
            camera = self.cams[topic]
            try:
                stamps = header_stamps(camera.heads, ros2=self.ros2)
            except LayoutError as exc:  # names the message
                raise BagError(f"{topic} {exc}", path=bag.path, trial=self.trial) from exc
            cameras[key] = CameraMessages(
                topic,
                stamps,
                np.asarray(camera.rx, dtype=np.int64),
                np.arange(len(camera.rx), dtype=np.int64),
                np.asarray(camera.content, dtype=np.uint64),
            )
        return cameras


def _flush(bag: BagReader, bucket: _SmallTopic, msgtype: str, ros2: bool) -> None:
    """Turn a topic's held bytes into (time, v, w) arrays; deserialise what is not standard."""
    n = len(bucket.data)
    if n == 0:
        return
    rx = np.asarray(bucket.rx, dtype=np.int64)
    if msgtype in ODOMETRY_TYPES:
        stamp, v, w, read = odometry_arrays(bucket.data, ros2=ros2)
        t = np.where(stamp > 0, stamp, rx)  # a zero stamp: the receive time is all there is
    elif msgtype in TWIST_TYPES:
        v, w, read = twist_arrays(bucket.data, ros2=ros2)
        t = rx.copy()
    else:
        t, v, w = rx.copy(), np.full(n, np.nan), np.full(n, np.nan)
        read = np.zeros(n, dtype=bool)
    for i in np.flatnonzero(~read):
        message = RawMessage(
            bucket.topic, msgtype, bucket.index + int(i), int(rx[i]), bucket.data[int(i)]
        )
        msg = bag.deserialize(message)
        if hasattr(msg, "twist"):  # an Odometry by another name or layout
            twist = msg.twist.twist
            t[i] = _stamp(msg, message, ros2)
            v[i], w[i] = float(twist.linear.x), float(twist.angular.z)
        else:
            v[i], w[i] = float(msg.linear.x), float(msg.angular.z)
    bucket.arrays.append((t.astype(np.int64), v.astype(np.float64), w.astype(np.float64)))
    bucket.index += n
    bucket.rx.clear()
    bucket.data.clear()


def _sorted(bucket: _SmallTopic) -> tuple[IntArray, FloatArray, FloatArray]:
    if not bucket.arrays:
        return np.empty(0, np.int64), np.empty(0, np.float64), np.empty(0, np.float64)
    t = np.concatenate([a[0] for a in bucket.arrays])
    v = np.concatenate([a[1] for a in bucket.arrays])
    w = np.concatenate([a[2] for a in bucket.arrays])
    order = np.lexsort((w, v, t))  # by time, then value: as sorting (t, v, w) tuples
    return t[order], v[order], w[order]


def _joy(bag: BagReader, message: RawMessage, ros2: bool) -> tuple[int, npt.NDArray[np.int32]]:
    if message.msgtype in JOY_TYPES:
        try:
            stamp, buttons = joy_values(message.data, ros2=ros2)
            return (stamp if stamp > 0 else message.rx_ns), buttons
        except LayoutError:
            pass
    msg = bag.deserialize(message)
    return _stamp(msg, message, ros2), np.asarray(msg.buttons, dtype=np.int32)


def _trigger(bag: BagReader, message: RawMessage, ros2: bool) -> tuple[int, str]:
    if message.msgtype in HEADER_TYPES:
        try:
            stamp, frame_id = header_values(message.data, ros2=ros2)
            return (stamp if stamp > 0 else message.rx_ns), frame_id.strip().lower()
        except LayoutError:
            pass
    msg = bag.deserialize(message)
    # a Header-carrying message (e.g. TimeReference) holds the edge in its header
    edge = str(getattr(getattr(msg, "header", msg), "frame_id", "")).strip().lower()
    return _stamp(msg, message, ros2), edge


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
    missing: list[MissingValues] = field(default_factory=list)  # channels with values not numbers

    @property
    def n_frames(self) -> int:
        return int(self.frame.size)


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
        anchors=False,  # the clock uses recDateMSecsSinceEpoch and the frame index
    )
    return xsens_from_recording(recording, path)


def xsens_from_recording(recording: Any, path: Path) -> XsensStreams:
    """Select and name the channels of a read MVNX recording (internals.md xsens.parquet).

    A value that is not a number nulls its segment's vector at that frame, and a foot contact
    that is not a number is unknown (-1); each such channel is recorded in `missing` and named
    in a warning (sync/missing.py).

    Raises:
        MvnxError: more than `missing.REFUSED_SHARE` of a kept channel's frames are not numbers.
    """
    warnings = list(recording.warnings)
    channels: dict[str, FloatArray] = {}
    frame_index = np.asarray(recording.index, dtype=np.int64)
    rate = float(recording.frame_rate)
    not_numbers: dict[str, npt.NDArray[np.bool_]] = {}  # channel -> its frames without a number
    for segment in XSENS_SEGMENTS:
        if segment not in recording.segments:
            if segment in getattr(recording, "available_segments", ()):
                continue
            warnings.append(f"Xsens export has no {segment} segment")
            continue
        for name in (*XSENS_CHANNELS, *XSENS_OPTIONAL):
            if recording.has_channel(name):
                values = recording.segment_channel(segment, name)
                bad = rows_not_finite(values[:, 2] if name == "angularVelocity" else values)
                if bad.any():  # the whole vector at that frame: one unknown axis makes it unknown
                    not_numbers[f"{segment} {name}"] = bad
                    values = np.where(bad[:, np.newaxis], np.nan, values)
                channels.update(_named_components(segment, name, values))
    contacts: dict[str, npt.NDArray[np.int8]] | None = None
    if recording.contact_states is not None:
        states = recording.contact_states
        unknown = getattr(recording, "contact_unknown", None)
        # contact_states columns are in MVNX_CONTACT_NAMES order: lh lt rh rt
        contacts = {}
        for j, column in enumerate(contracts.CONTACT_COLUMNS):
            contacts[column] = states[:, j].astype(np.int8)
            if unknown is not None:
                contacts[column][unknown[:, j]] = -1  # unknown, never "no contact"
        if unknown is not None:
            not_numbers["foot contacts"] = unknown.any(axis=1)
    missing = [
        MissingValues(
            "xsens",
            channel,
            int(bad.sum()),
            bad.size,
            "frames",
            int(frame_index[int(np.argmax(bad))]),
            rate,
        )
        for channel, bad in not_numbers.items()
    ]
    for record in missing:
        if record.refused:
            raise MvnxError(record.refusal(), path=path, trial=getattr(recording, "trial", None))
        kept = "unknown (-1)" if record.channel == "foot contacts" else "kept as nulls"
        warnings.append(f"{record.describe()}: {kept}")
    return XsensStreams(
        path=path,
        frame_rate=float(recording.frame_rate),
        frame=frame_index,
        time_s=np.asarray(recording.time_s, dtype=np.float64),
        contacts=contacts,
        channels=channels,
        rec_date_ms=recording.rec_date_ms,
        truncated=bool(recording.truncated),
        warnings=warnings,
        missing=missing,
    )


def _named_components(segment: str, name: str, values: FloatArray) -> dict[str, FloatArray]:
    """A segment channel's columns as xsens.parquet names them (internals.md)."""
    if name == "orientation":
        return {
            f"{segment}_{name}_{comp}": values[:, j].astype(np.float64)
            for j, comp in enumerate(_QUATERNION)
        }
    if name == "angularVelocity":
        return {f"{segment}_{name}_z": values[:, 2].astype(np.float64)}
    return {
        f"{segment}_{name}_{comp}": values[:, j].astype(np.float64)
        for j, comp in enumerate(_COMPONENTS[name])
    }
