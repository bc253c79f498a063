"""The walker's small messages read straight from their serialised bytes, in bulk.

Odometry, Twist, Joy and Header have fixed layouts, so their fields sit at offsets that the two
strings of a message (header.frame_id, child_frame_id) alone decide. Messages of one topic
nearly always share those strings, so a whole topic is read with one numpy structured view of
the joined bytes instead of thousands of deserialisations; a message whose layout differs from
the first one's, or whose length does not match its type, is left to the caller (which
deserialises it with the bag's own definitions). Both encodings are handled:

- ROS 1: little-endian, packed, Header = seq u32, stamp (sec, nsec), frame_id (u32 length +
  bytes);
- CDR (ROS 2): a 4-byte encapsulation header (byte 1: 1 little-endian, 0 big-endian), then the
  fields aligned to their size from the end of that header; Header = stamp (int32 sec, uint32
  nanosec), frame_id (u32 length including the NUL + bytes); strings end with a NUL.

tests/sync/test_bags.py checks every reader here against rosbags' deserialisation, for both
encodings and several string lengths.
"""

from __future__ import annotations

import struct
from collections.abc import Sequence

import numpy as np
import numpy.typing as npt

from walkit_data.contracts import NS_PER_S

IntArray = npt.NDArray[np.int64]
FloatArray = npt.NDArray[np.float64]
BoolArray = npt.NDArray[np.bool_]
Buffer = bytes | memoryview

ODOMETRY_TYPES = frozenset({"nav_msgs/msg/Odometry", "nav_msgs/Odometry"})
TWIST_TYPES = frozenset({"geometry_msgs/msg/Twist", "geometry_msgs/Twist"})
JOY_TYPES = frozenset({"sensor_msgs/msg/Joy", "sensor_msgs/Joy"})
HEADER_TYPES = frozenset({"std_msgs/msg/Header", "std_msgs/Header"})
BOOL_TYPES = frozenset({"std_msgs/msg/Bool", "std_msgs/Bool"})
IMAGE_TYPES = frozenset(
    {
        "sensor_msgs/msg/Image",
        "sensor_msgs/Image",
        "sensor_msgs/msg/CompressedImage",
        "sensor_msgs/CompressedImage",
    }
)
_MAX_LAYOUTS = 64  # layouts (string lengths) tried per batch of one topic
_CDR_PADDING = 3  # CDR writers may pad a message to a multiple of 4 bytes
_DOUBLES_BEFORE_TWIST = 7 + 36  # pose (position, orientation) and its covariance
_DOUBLES_AFTER_POSE = 6 + 36  # twist and its covariance


class LayoutError(ValueError):
    """The bytes do not have the layout of the message type."""


def _align(position: int, size: int, ros2: bool) -> int:
    """Where a field of `size` bytes starts: CDR aligns it (after the 4-byte encapsulation
    header), ROS 1 packs it."""
    if not ros2:
        return position
    return 4 + (position - 4 + size - 1) // size * size


def _little(data: Buffer, ros2: bool) -> bool:
    if not ros2:
        return True
    if len(data) < 4 or data[0] != 0 or data[1] not in (0, 1):
        raise LayoutError("not a CDR encapsulation header")
    return bool(data[1])


def _u32(data: Buffer, position: int, little: bool) -> int:
    if position + 4 > len(data):
        raise LayoutError("message too short")
    value: int = struct.unpack_from("<I" if little else ">I", data, position)[0]
    return value


def _check_length(data: Buffer, end: int, ros2: bool) -> None:
    extra = len(data) - end
    if extra < 0 or extra > (_CDR_PADDING if ros2 else 0):
        raise LayoutError(f"{len(data)} bytes where the layout gives {end}")


def _end_of_string(data: Buffer, position: int, little: bool, ros2: bool) -> int:
    """Position after a string whose u32 length is at `position` (CDR: aligned first)."""
    position = _align(position, 4, ros2)
    length = _u32(data, position, little)
    end = position + 4 + length
    if end > len(data):
        raise LayoutError("string runs past the message")
    return end


def _header_end(data: Buffer, little: bool, ros2: bool) -> int:
    """Position after header.frame_id (ROS 1: after seq; both: stamp at bytes 4-12)."""
    if len(data) < 12:
        raise LayoutError("message too short for a header")
    return _end_of_string(data, 12, little, ros2)


def _stamp(data: Buffer, little: bool) -> int:
    sec, nsec = struct.unpack_from("<iI" if little else ">iI", data, 4)
    return int(sec) * NS_PER_S + int(nsec)


# -- one message at a time ----------------------------------------------------------------------


def header_values(data: Buffer, *, ros2: bool) -> tuple[int, str]:
    """stamp (ns) and frame_id of a serialised std_msgs/Header.

    Raises:
        LayoutError: the bytes are not a Header.
    """
    little = _little(data, ros2)
    end = _header_end(data, little, ros2)
    _check_length(data, end, ros2)
    text = bytes(data[16:end])
    if ros2:
        if not text.endswith(b"\x00"):
            raise LayoutError("CDR string without its NUL")
        text = text[:-1]
    return _stamp(data, little), text.decode("utf-8", errors="replace")


def joy_values(data: Buffer, *, ros2: bool) -> tuple[int, npt.NDArray[np.int32]]:
    """header.stamp (ns) and buttons of a serialised sensor_msgs/Joy.

    Raises:
        LayoutError: the bytes are not a Joy.
    """
    little = _little(data, ros2)
    position = _align(_header_end(data, little, ros2), 4, ros2)
    axes = _u32(data, position, little)
    position += 4 + 4 * axes
    count = _u32(data, position, little)
    start = position + 4
    end = start + 4 * count
    _check_length(data, end, ros2)
    buttons = np.frombuffer(bytes(data[start:end]), dtype="<i4" if little else ">i4")
    return _stamp(data, little), buttons.astype(np.int32)


def odometry_layout(data: Buffer, *, ros2: bool) -> tuple[bool, int, int, int]:
    """Where a serialised nav_msgs/Odometry keeps its fields.

    Returns:
        (little-endian, position of child_frame_id's length, position of twist.linear.x,
        length of the message without padding).

    Raises:
        LayoutError: the bytes are not an Odometry.
    """
    little = _little(data, ros2)
    child = _align(_header_end(data, little, ros2), 4, ros2)
    position = _align(_end_of_string(data, child, little, ros2), 8, ros2)
    linear_x = position + 8 * _DOUBLES_BEFORE_TWIST
    end = linear_x + 8 * _DOUBLES_AFTER_POSE
    _check_length(data, end, ros2)
    return little, child, linear_x, end


def odometry_values(data: Buffer, *, ros2: bool) -> tuple[int, float, float]:
    """header.stamp (ns), twist.twist.linear.x and .angular.z of a serialised Odometry.

    Raises:
        LayoutError: the bytes are not an Odometry.
    """
    little, _, linear_x, _ = odometry_layout(data, ros2=ros2)
    fmt = "<d" if little else ">d"
    v = struct.unpack_from(fmt, data, linear_x)[0]
    w = struct.unpack_from(fmt, data, linear_x + 40)[0]
    return _stamp(data, little), float(v), float(w)


def twist_values(data: Buffer, *, ros2: bool) -> tuple[float, float]:
    """linear.x and angular.z of a serialised geometry_msgs/Twist.

    Raises:
        LayoutError: the bytes are not a Twist.
    """
    little = _little(data, ros2)
    start = 4 if ros2 else 0
    _check_length(data, start + 48, ros2)
    fmt = "<d" if little else ">d"
    v, w = struct.unpack_from(fmt, data, start)[0], struct.unpack_from(fmt, data, start + 40)[0]
    return float(v), float(w)


# -- whole topics -------------------------------------------------------------------------------


def _join(datas: Sequence[Buffer], rows: IntArray) -> bytes:
    return b"".join([datas[int(i)] for i in rows])


def header_stamps(heads: Sequence[Buffer], *, ros2: bool) -> IntArray:
    """header.stamp (ns) of messages that start with a Header, from their first 12 bytes (or
    more: the rest is ignored).

    Both encodings keep the stamp at bytes 4-12 (after seq in ROS 1, after the encapsulation
    header in CDR).

    Raises:
        LayoutError: a message is shorter than 12 bytes (its position is in the message).
    """
    n = len(heads)
    short = [i for i, head in enumerate(heads) if len(head) < 12]
    if short:
        raise LayoutError(f"message #{short[0]} is too short for a header")
    if n == 0:
        return np.empty(0, dtype=np.int64)
    if any(len(head) != 12 for head in heads):
        heads = [bytes(head[:12]) for head in heads]
    raw = np.frombuffer(b"".join(heads), dtype=np.uint8)
    raw = raw.reshape(n, 12)
    little = np.ones(n, dtype=bool) if not ros2 else raw[:, 1] != 0

    def stamps(order: str) -> IntArray:
        fields = np.frombuffer(
            raw.tobytes(),
            dtype=np.dtype(
                {
                    "names": ["sec", "nsec"],
                    "formats": [f"{order}i4", f"{order}u4"],
                    "offsets": [4, 8],
                    "itemsize": 12,
                }
            ),
        )
        sec = fields["sec"].astype(np.int64)
        return np.asarray(sec * NS_PER_S + fields["nsec"].astype(np.int64), dtype=np.int64)

    if little.all():
        return stamps("<")
    return np.where(little, stamps("<"), stamps(">"))


def _groups(datas: Sequence[Buffer], ros2: bool) -> list[IntArray]:
    """Rows of messages sharing a length (and, in CDR, an encapsulation header)."""
    n = len(datas)
    lengths = np.fromiter(map(len, datas), dtype=np.int64, count=n)
    if ros2:
        heads = np.fromiter(
            (int.from_bytes(bytes(d[:4]), "big") if len(d) >= 4 else -1 for d in datas),
            dtype=np.int64,
            count=n,
        )
        lengths = lengths * (1 << 33) + heads
    _, inverse = np.unique(lengths, return_inverse=True)
    order = np.argsort(inverse, kind="stable")
    bounds = np.flatnonzero(np.diff(inverse[order])) + 1
    return [np.asarray(rows, dtype=np.int64) for rows in np.split(order, bounds)]


def odometry_arrays(
    datas: Sequence[Buffer], *, ros2: bool
) -> tuple[IntArray, FloatArray, FloatArray, BoolArray]:
    """header.stamp, twist.twist.linear.x and .angular.z of many serialised Odometry messages.

    Returns:
        (stamp_ns, v, w, read): `read` is False where a message does not have an Odometry's
        layout (the caller deserialises those).
    """
    n = len(datas)
    stamp = np.zeros(n, dtype=np.int64)
    v = np.full(n, np.nan)
    w = np.full(n, np.nan)
    read = np.zeros(n, dtype=bool)
    if n == 0:
        return stamp, v, w, read
    pending = _groups(datas, ros2)
    tries = 0
    while pending and tries < _MAX_LAYOUTS:  # past that, the caller deserialises the rest
        tries += 1
        rows = pending.pop()
        first = datas[int(rows[0])]
        try:
            little, child, linear_x, _ = odometry_layout(first, ros2=ros2)
        except LayoutError:
            if rows.size > 1:
                pending.append(rows[1:])  # the first is left to the caller
            continue
        order = "<" if little else ">"
        dtype = np.dtype(
            {
                "names": ["sec", "nsec", "frame", "child", "v", "w"],
                "formats": [
                    f"{order}i4",
                    f"{order}u4",
                    f"{order}u4",
                    f"{order}u4",
                    f"{order}f8",
                    f"{order}f8",
                ],
                "offsets": [4, 8, 12, child, linear_x, linear_x + 40],
                "itemsize": len(first),
            }
        )
        fields = np.frombuffer(_join(datas, rows), dtype=dtype)
        # the same string lengths put every field where the first message has it
        same = (fields["frame"] == fields["frame"][0]) & (fields["child"] == fields["child"][0])
        chosen, kept = rows[same], fields[same]
        stamp[chosen] = kept["sec"].astype(np.int64) * NS_PER_S + kept["nsec"].astype(np.int64)
        v[chosen] = kept["v"]
        w[chosen] = kept["w"]
        read[chosen] = True
        if not same.all():
            pending.append(rows[~same])  # same length, other strings: their own layout
    return stamp, v, w, read


def twist_arrays(
    datas: Sequence[Buffer], *, ros2: bool
) -> tuple[FloatArray, FloatArray, BoolArray]:
    """linear.x and angular.z of many serialised Twist messages.

    Returns:
        (v, w, read): `read` is False where a message does not have a Twist's length.
    """
    n = len(datas)
    v = np.full(n, np.nan)
    w = np.full(n, np.nan)
    read = np.zeros(n, dtype=bool)
    if n == 0:
        return v, w, read
    start = 4 if ros2 else 0
    for rows in _groups(datas, ros2):
        first = datas[int(rows[0])]
        try:
            little = _little(first, ros2)
            _check_length(first, start + 48, ros2)
        except LayoutError:
            continue
        order = "<" if little else ">"
        dtype = np.dtype(
            {
                "names": ["v", "w"],
                "formats": [f"{order}f8", f"{order}f8"],
                "offsets": [start, start + 40],
                "itemsize": len(first),
            }
        )
        fields = np.frombuffer(_join(datas, rows), dtype=dtype)
        v[rows] = fields["v"]
        w[rows] = fields["w"]
        read[rows] = True
    return v, w, read
