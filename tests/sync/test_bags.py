"""Bag reading on real files written in the test, including the traps real recorders leave."""

from __future__ import annotations

import shutil
from pathlib import Path

import bag_factory as f
import numpy as np
import pytest
from rosbags.highlevel import AnyReader

from walkit_data.sync.bags import BagFormat, BagReader, count_messages, detect_format, find_bag
from walkit_data.sync.errors import BagError


def _counts(recording: f.WalkerRecording) -> dict[str, int]:
    counts: dict[str, int] = {}
    for m in recording.messages:
        counts[m.topic] = counts.get(m.topic, 0) + 1
    return counts


@pytest.mark.parametrize(
    ("ros2", "storage", "fmt"),
    [
        (False, "", BagFormat.ROS1),
        (True, "mcap", BagFormat.ROS2_DIR),
        (True, "sqlite3", BagFormat.ROS2_DIR),
    ],
)
def test_round_trip_every_format(tmp_path: Path, ros2: bool, storage: str, fmt: BagFormat) -> None:
    rec = f.walker_recording(ros2=ros2, n_frames=12)
    path = (
        f.write_ros2(tmp_path / "walker", rec.messages, storage=storage)
        if ros2
        else f.write_ros1(tmp_path / "walker.bag", rec.messages)
    )
    assert detect_format(path) is fmt
    assert find_bag(tmp_path) == path
    with BagReader(path) as bag:
        assert {t: s.count for t, s in bag.topics.items()} == _counts(rec)
        rx = [m.rx_ns for m in bag.messages()]
        assert rx == sorted(m.rx_ns for m in rec.messages)
        odom = [bag.deserialize(m) for m in bag.messages({"/walker/odom"})]
        written = [m.msg for m in rec.messages if m.topic == "/walker/odom"]
        assert [o.twist.twist.linear.x for o in odom] == [o.twist.twist.linear.x for o in written]
        stamps = [bag.stamp_ns(m) for m in bag.messages({f.contracts.TOPIC_DEPTH})]
        assert stamps == rec.camera_stamps
        assert bag.start_ns == rec.messages[0].rx_ns
        assert bag.warnings == []


def test_single_storage_files_are_read(tmp_path: Path) -> None:
    rec = f.walker_recording(ros2=True, n_frames=5)
    for storage in ("mcap", "sqlite3"):
        single = f.storage_file(f.write_ros2(tmp_path / storage, rec.messages, storage=storage))
        assert count_messages(single) == _counts(rec)


def test_format_is_told_by_content_not_suffix(tmp_path: Path) -> None:
    rec = f.walker_recording(n_frames=5)
    ros1 = f.write_ros1(tmp_path / "walker.bag.active", rec.messages)
    rec2 = f.walker_recording(ros2=True, n_frames=5)
    mcap = f.storage_file(f.write_ros2(tmp_path / "d", rec2.messages))
    misnamed = shutil.copy(mcap, tmp_path / "walker.bag")
    for path, fmt, expected in ((ros1, BagFormat.ROS1, rec), (misnamed, BagFormat.MCAP, rec2)):
        with BagReader(path) as bag:
            assert bag.format is fmt
            assert sum(1 for _ in bag.messages()) == len(expected.messages)
            assert "read by content" in bag.warnings[0]
    with pytest.raises(Exception, match=r"utf-8|magic"):  # AnyReader alone
        AnyReader([Path(misnamed)]).open()


def test_metadata_qos_mismatch_falls_back_to_storage(tmp_path: Path) -> None:
    rec = f.walker_recording(ros2=True, n_frames=8)
    bag_dir = f.write_ros2(tmp_path / "walker", rec.messages)
    f.break_metadata_qos(bag_dir)
    with AnyReader([bag_dir]) as plain:
        assert sum(1 for _ in plain.messages()) == 0  # the rosbags behaviour being worked around
    with BagReader(bag_dir) as bag:
        assert sum(1 for _ in bag.messages()) == len(rec.messages)
        assert "QoS" in bag.warnings[0]


def test_old_rosbag2_without_type_definitions_uses_default_typestore(tmp_path: Path) -> None:
    rec = f.walker_recording(ros2=True, n_frames=4)
    bag_dir = f.write_ros2(tmp_path / "walker", rec.messages, storage="sqlite3")
    f.make_pre_v8(bag_dir)
    with pytest.raises(Exception, match="no type definitions"):
        AnyReader([bag_dir]).open()
    with BagReader(bag_dir) as bag:
        joy = [bag.deserialize(m) for m in bag.messages({"/joy"})]
    assert [int(j.buttons[0]) for j in joy] == [1, 0]


def test_unindexed_ros1_bag_is_refused_with_reindex_hint(tmp_path: Path) -> None:
    rec = f.walker_recording(n_frames=30)
    path = f.write_ros1_killed(tmp_path / "walker.bag", rec.messages)
    with pytest.raises(BagError, match=r"not indexed.*rosbag reindex walker.bag") as info:
        BagReader(path, trial="S01/T01").open()
    assert str(path) in str(info.value) and "S01/T01" in str(info.value)


@pytest.mark.parametrize("kind", ["ros1", "mcap"])
def test_truncated_recordings_are_refused(tmp_path: Path, kind: str) -> None:
    if kind == "ros1":
        path = f.write_ros1(tmp_path / "walker.bag", f.walker_recording(n_frames=30).messages)
    else:
        bag_dir = f.write_ros2(tmp_path / "w", f.walker_recording(ros2=True, n_frames=30).messages)
        path = f.storage_file(bag_dir)
    f.truncate(path)
    with pytest.raises(BagError, match="truncated") as info, BagReader(path) as bag:
        list(bag.messages())
    assert str(path) in str(info.value)


def test_empty_bag_has_no_start_or_end(tmp_path: Path) -> None:
    path = f.write_ros1(tmp_path / "walker.bag", [])
    with BagReader(path) as bag:
        assert bag.reader.start_time == 2**63 - 1 and bag.reader.end_time == 0
        assert bag.start_ns is None and bag.end_ns is None
        assert bag.message_count == 0
        with pytest.raises(BagError, match=r"no messages on /walker/odom"):
            bag.require_topics(["/walker/odom"])


def test_missing_and_non_bag_files(tmp_path: Path) -> None:
    with pytest.raises(BagError, match="no walker recording"):
        find_bag(tmp_path)
    (tmp_path / "x.bag").write_bytes(b"")
    with pytest.raises(BagError, match="empty"):
        detect_format(tmp_path / "x.bag")
    (tmp_path / "y.bag").write_text("hello, not a bag")
    with pytest.raises(BagError, match="magic"):
        detect_format(tmp_path / "y.bag")


@pytest.mark.parametrize("ros2", [False, True])
def test_fast_odometry_and_twist_match_deserialisation(tmp_path: Path, ros2: bool) -> None:
    from walkit_data.sync.messages import odometry_values, twist_values

    messages = []
    for k, frame in enumerate(["", "odom", "a_longer_frame_id"]):
        odom = f.odom_msg(10_000 + k, 0.1 * k + 0.05, -0.3 * k, ros2=ros2)
        odom.header.frame_id = frame
        odom.child_frame_id = frame[::-1] + "x" * k
        messages.append(f.Msg("/walker/odom", "nav_msgs/msg/Odometry", 10_000 + k, odom))
        twist = f.twist_msg(0.7 - k, 0.2 * k, ros2=ros2)
        messages.append(f.Msg("/walker/cmd_vel", "geometry_msgs/msg/Twist", 10_000 + k, twist))
    path = (
        f.write_ros2(tmp_path / "w", messages, storage="mcap")
        if ros2
        else f.write_ros1(tmp_path / "w.bag", messages)
    )
    with BagReader(path) as bag:
        for message in bag.messages():
            full = bag.deserialize(message)
            if message.topic == "/walker/odom":
                stamp = full.header.stamp.sec * 1_000_000_000 + full.header.stamp.nanosec
                expected = (stamp, full.twist.twist.linear.x, full.twist.twist.angular.z)
                assert odometry_values(message.data, ros2=ros2) == expected
            else:
                assert twist_values(message.data, ros2=ros2) == (full.linear.x, full.angular.z)


def _serialise(msg: object, msgtype: str, *, ros2: bool, little: bool = True) -> bytes:
    store = f.TS2 if ros2 else f.TS1
    if ros2:
        return bytes(store.serialize_cdr(msg, msgtype, little_endian=little))
    return bytes(store.serialize_ros1(msg, msgtype))


@pytest.mark.parametrize(("ros2", "little"), [(False, True), (True, True), (True, False)])
def test_bulk_readers_match_deserialisation(ros2: bool, little: bool) -> None:
    from walkit_data.sync.messages import (
        LayoutError,
        header_stamps,
        header_values,
        joy_values,
        odometry_arrays,
        twist_arrays,
    )

    store = f.TS2 if ros2 else f.TS1
    odom, twist, joy, trig = [], [], [], []
    # frame ids of every length modulo 8: the CDR alignment of what follows them changes
    frames = ["", "o", "od", "odo", "odom", "odom_", "odom_f", "odom_fr", "odom_fra"]
    for k in range(40):
        t_ns = 1_700_000_000_123_456_789 + k * 20_000_000
        message = f.odom_msg(t_ns, 0.01 * k - 0.1, 0.3 - 0.02 * k, ros2=ros2)
        message.header.frame_id = "odom" if k < 25 else frames[k % len(frames)]
        message.child_frame_id = "base_link" if k < 30 else "b" * (k % 7)
        odom.append(_serialise(message, "nav_msgs/msg/Odometry", ros2=ros2, little=little))
        twist.append(
            _serialise(
                f.twist_msg(0.5 - k, 0.1 * k, ros2=ros2),
                "geometry_msgs/msg/Twist",
                ros2=ros2,
                little=little,
            )
        )
        pressed = f.joy_msg(t_ns, k % 2 == 0, ros2=ros2)
        pressed.header.frame_id = frames[k % len(frames)]
        pressed.buttons = np.arange(k % 5, dtype=np.int32) * (k % 2)
        pressed.axes = np.ones(k % 3, dtype=np.float32)
        joy.append(_serialise(pressed, "sensor_msgs/msg/Joy", ros2=ros2, little=little))
        edge = f.trigger_msg(t_ns, frames[k % len(frames)], ros2=ros2)
        trig.append(_serialise(edge, "std_msgs/msg/Header", ros2=ros2, little=little))

    def stamp_of(msg: object) -> int:
        stamp = getattr(msg, "header", msg).stamp  # type: ignore[attr-defined]
        return int(stamp.sec) * 1_000_000_000 + int(stamp.nanosec)

    deserialise = store.deserialize_cdr if ros2 else store.deserialize_ros1
    stamp, v, w, read = odometry_arrays(odom, ros2=ros2)
    assert read.all()
    for i, data in enumerate(odom):
        full = deserialise(data, "nav_msgs/msg/Odometry")
        assert stamp[i] == stamp_of(full)
        assert v[i] == full.twist.twist.linear.x and w[i] == full.twist.twist.angular.z
    np.testing.assert_array_equal(header_stamps([d[:12] for d in odom], ros2=ros2), stamp)
    tv, tw, tread = twist_arrays(twist, ros2=ros2)
    assert tread.all()
    for i, data in enumerate(twist):
        full = deserialise(data, "geometry_msgs/msg/Twist")
        assert (tv[i], tw[i]) == (full.linear.x, full.angular.z)
    for data in joy:
        full = deserialise(data, "sensor_msgs/msg/Joy")
        got_stamp, buttons = joy_values(data, ros2=ros2)
        assert got_stamp == stamp_of(full)
        np.testing.assert_array_equal(buttons, full.buttons)
    for data in trig:
        full = deserialise(data, "std_msgs/msg/Header")
        assert header_values(data, ros2=ros2) == (stamp_of(full), full.frame_id)
    # bytes of another type are refused, not misread
    with pytest.raises(LayoutError):
        joy_values(odom[0], ros2=ros2)
    with pytest.raises(LayoutError):
        header_values(joy[3], ros2=ros2)
    _, _, _, read = odometry_arrays([twist[0], odom[0][:-8], odom[1]], ros2=ros2)
    assert read.tolist() == [False, False, True]
    assert twist_arrays([odom[0], twist[1]], ros2=ros2)[2].tolist() == [False, True]


@pytest.mark.parametrize("ros2", [False, True])
def test_read_walker_gives_what_was_written(tmp_path: Path, ros2: bool) -> None:
    from walkit_data.sync.trial import AcquisitionConfig, read_walker

    rec = f.walker_recording(ros2=ros2, n_frames=40)
    path = (
        f.write_ros2(tmp_path / "walker", rec.messages, storage="mcap")
        if ros2
        else f.write_ros1(tmp_path / "walker.bag", rec.messages)
    )
    walker = read_walker(path, AcquisitionConfig(), trial="S01/T01")
    by_topic: dict[str, list[f.Msg]] = {}
    for m in rec.messages:
        by_topic.setdefault(m.topic, []).append(m)
    odom = by_topic["/walker/odom"]
    assert walker.odom_v.tolist() == [m.msg.twist.twist.linear.x for m in odom]
    assert walker.odom_w.tolist() == [m.msg.twist.twist.angular.z for m in odom]
    cmd = by_topic["/walker/cmd_vel"]
    assert walker.cmd_t.tolist() == [m.rx_ns for m in cmd]
    assert walker.cmd_v.tolist() == [m.msg.linear.x for m in cmd]
    joy = by_topic["/joy"]
    assert [b.tolist() for b in walker.joy_buttons] == [m.msg.buttons.tolist() for m in joy]
    trigger = by_topic["/walker/trigger"]
    assert walker.trigger_edges == [m.msg.frame_id for m in trigger]
    assert walker.cameras["depth"].stamp_ns.tolist() == rec.camera_stamps
