"""The walker bag writer, read back with rosbags' AnyReader and the mcap library's own reader."""

from __future__ import annotations

from pathlib import Path

import cv2
import numpy as np
import pytest
from mcap.reader import make_reader
from mcap_ros2.decoder import DecoderFactory
from rosbags.highlevel import AnyReader
from rosbags.typesys import Stores, get_typestore
from scenario_fixture import synthetic_scenario

from walkit_data.acquisition.bag import (
    COMPRESSED_DEPTH_HEADER,
    BagOptions,
    camera_capture_times,
    plan_camera,
    write_walker_bag,
)
from walkit_data.acquisition.camera import CameraModel
from walkit_data.acquisition.faults import FaultPlan
from walkit_data.contracts import DEFAULT_TOPICS, NS_PER_MS, NS_PER_S

ROS1 = get_typestore(Stores.ROS1_NOETIC)


def _write(folder: Path, options: BagOptions, faults: FaultPlan | None = None, **kwargs):  # type: ignore[no-untyped-def]
    scenario = synthetic_scenario()
    rng = np.random.default_rng(4)
    capture = camera_capture_times(scenario, 30.0, rng)
    schedule = plan_camera(capture, 30.0, faults or FaultPlan(), rng)
    camera = CameraModel(scenario, width=160, height=160, seed=1)
    path = folder / ("walker.bag" if options.format == "rosbag1" else "walker")
    info = write_walker_bag(
        path,
        scenario,
        camera,
        schedule,
        options,
        np.random.default_rng(5),
        **kwargs,
    )
    return scenario, schedule, camera, info


def _read(path: Path) -> dict[str, list[tuple[int, object]]]:
    by_topic: dict[str, list[tuple[int, object]]] = {}
    with AnyReader([path], default_typestore=ROS1) as reader:
        for connection, timestamp, raw in reader.messages():
            message = reader.deserialize(raw, connection.msgtype)
            by_topic.setdefault(connection.topic, []).append((timestamp, message))
    return by_topic


@pytest.fixture(scope="module")
def ros1_bag(tmp_path_factory):  # type: ignore[no-untyped-def]
    folder = tmp_path_factory.mktemp("ros1")
    scenario, schedule, camera, info = _write(folder, BagOptions())
    return scenario, schedule, camera, info, _read(info.path)


def test_bag_holds_the_design_topics(ros1_bag) -> None:  # type: ignore[no-untyped-def]
    _, schedule, _, info, topics = ros1_bag
    expected = BagOptions().topics()
    assert set(topics) == set(expected.values())
    assert expected["rgb"] == DEFAULT_TOPICS["rgb"]
    assert len(topics[expected["rgb"]]) == schedule.n_frames
    assert info.messages[expected["depth"]] == schedule.n_frames


def test_camera_stamps_at_30_hz_received_15_to_35_ms_later(ros1_bag) -> None:  # type: ignore[no-untyped-def]
    _, _, _, _, topics = ros1_bag
    rgb = topics[DEFAULT_TOPICS["rgb"]]
    stamps = np.array([m.header.stamp.sec * NS_PER_S + m.header.stamp.nanosec for _, m in rgb])
    received = np.array([t for t, _ in rgb])
    period = np.diff(np.sort(stamps))
    assert abs(np.median(period) - NS_PER_S / 30) < 0.5 * NS_PER_MS
    assert 1.0 * NS_PER_MS < np.std(period) < 4.0 * NS_PER_MS  # sigma 2 ms on each stamp
    delay = received - stamps
    assert delay.min() >= 15 * NS_PER_MS and delay.max() < 35 * NS_PER_MS
    assert all(m.format == "jpeg" for _, m in rgb[:5])


def test_wheel_cmd_satisfies_eq_3_1_against_cmd_vel(ros1_bag) -> None:  # type: ignore[no-untyped-def]
    _, _, _, _, topics = ros1_bag
    cmd = topics[DEFAULT_TOPICS["cmd_vel"]]
    wheels = topics[DEFAULT_TOPICS["wheel_cmd"]]
    assert [t for t, _ in cmd] == [t for t, _ in wheels]
    v = np.array([m.linear.x for _, m in cmd])
    w = np.array([m.angular.z for _, m in cmd])
    left = np.array([m.data[0] for _, m in wheels])
    right = np.array([m.data[1] for _, m in wheels])
    assert np.max(np.abs(left - (v - 0.27 * w))) < 1e-9
    assert np.max(np.abs(right - (v + 0.27 * w))) < 1e-9
    turning = np.abs(w) > 1e-9
    assert turning.any() and np.all(w[turning] < 0)  # a right turn: negative w
    assert np.max(np.abs(v[turning] / np.abs(w[turning]) - 0.7)) < 1e-9
    gaps = np.diff([t for t, _ in cmd])
    assert np.median(gaps) == pytest.approx(20 * NS_PER_MS, abs=NS_PER_MS)


def test_joy_trigger_and_odometry(ros1_bag) -> None:  # type: ignore[no-untyped-def]
    scenario, _, _, _, topics = ros1_bag
    joy = topics[DEFAULT_TOPICS["joy"]]
    buttons = [int(m.buttons[0]) for _, m in joy]
    edges = [
        m.header.stamp.sec * NS_PER_S + m.header.stamp.nanosec
        for (_, m), before in zip(joy, [0, *buttons[:-1]], strict=True)
        if m.buttons[0] == 1 and before == 0
    ]
    assert edges == [press.t_ns for press in scenario.joy_presses]
    trigger = topics[DEFAULT_TOPICS["trigger"]]
    assert [m.frame_id for _, m in trigger] == ["start", "stop"]
    assert trigger[0][0] == scenario.trigger_start_ns
    odom = topics[DEFAULT_TOPICS["odom"]]
    assert len(odom) >= 50 * (scenario.end_ns - scenario.start_ns) // NS_PER_S
    assert max(m.twist.twist.linear.x for _, m in odom) == pytest.approx(0.7, abs=1e-6)


def test_images_decode_to_what_the_camera_rendered(ros1_bag) -> None:  # type: ignore[no-untyped-def]
    _, schedule, camera, _, topics = ros1_bag
    index = 100
    _, rgb_msg = topics[DEFAULT_TOPICS["rgb"]][index]
    _, depth_msg = topics[BagOptions().topics()["depth"]][index]
    stamp = rgb_msg.header.stamp.sec * NS_PER_S + rgb_msg.header.stamp.nanosec
    frame = int(np.flatnonzero(schedule.stamp_ns == stamp)[0])
    truth = camera.render(int(schedule.capture_ns[frame]))
    assert depth_msg.format.startswith("16UC1; compressedDepth")
    payload = bytes(depth_msg.data)
    assert payload[:12] == COMPRESSED_DEPTH_HEADER
    depth = cv2.imdecode(np.frombuffer(payload[12:], np.uint8), cv2.IMREAD_UNCHANGED)
    assert np.array_equal(depth, truth.depth)
    rgb = cv2.imdecode(np.frombuffer(bytes(rgb_msg.data), np.uint8), cv2.IMREAD_COLOR)[:, :, ::-1]
    assert np.abs(rgb.astype(int) - truth.rgb.astype(int)).mean() < 4.0


def test_raw_images_and_dropped_duplicated_frames(tmp_path: Path) -> None:
    faults = FaultPlan(enabled=True, dropped_frames=[10, 11, 12, 40], duplicated_frames=[50])
    _, schedule, camera, info = _write(
        tmp_path, BagOptions(rgb="rgb8", depth="16UC1"), faults, stop_trigger=False
    )
    topics = _read(info.path)
    options = BagOptions(rgb="rgb8", depth="16UC1")
    rgb = topics[options.topics()["rgb"]]
    assert len(rgb) == schedule.n_frames - 4 + 1
    stamps = [m.header.stamp.sec * NS_PER_S + m.header.stamp.nanosec for _, m in rgb]
    assert len(set(stamps)) == len(stamps) - 1  # the duplicate repeats its stamp
    assert not set(schedule.stamp_ns[[10, 11, 12, 40]].tolist()) & set(stamps)
    _, message = rgb[0]
    assert (message.encoding, message.step, message.height) == ("rgb8", 480, 160)
    _, depth = topics[options.topics()["depth"]][0]
    assert depth.encoding == "16UC1"
    image = np.frombuffer(bytes(depth.data), dtype="<u2").reshape(160, 160)
    capture = schedule.capture_ns[np.flatnonzero(schedule.stamp_ns == stamps[0])[0]]
    assert np.array_equal(image, camera.render(int(capture)).depth)
    assert [m.frame_id for _, m in topics[options.topics()["trigger"]]] == ["start"]


def test_mcap_opens_with_the_mcap_reader_and_its_ros2_decoder(tmp_path: Path) -> None:
    _, schedule, _, info = _write(tmp_path, BagOptions(format="mcap"))
    assert info.path.is_dir()
    files = list(info.path.glob("*.mcap"))
    assert len(files) == 1 and (info.path / "metadata.yaml").is_file()
    counts: dict[str, int] = {}
    with files[0].open("rb") as handle:
        reader = make_reader(handle, decoder_factories=[DecoderFactory()])
        for schema, channel, _, decoded in reader.iter_decoded_messages():
            assert schema is not None and schema.encoding == "ros2msg"
            counts[channel.topic] = counts.get(channel.topic, 0) + 1
            if channel.topic == DEFAULT_TOPICS["trigger"]:
                assert decoded.frame_id in ("start", "stop")
    assert set(counts) == set(BagOptions().topics().values())
    assert counts[DEFAULT_TOPICS["rgb"]] == schedule.n_frames
    assert set(_read(info.path)) == set(counts)  # and AnyReader reads the same folder


def test_truncated_bag_is_cut(tmp_path: Path) -> None:
    _, _, _, info = _write(tmp_path, BagOptions(), truncate_fraction=0.6)
    assert info.truncated_file == info.path
    assert info.path.stat().st_size == info.bytes_written
    assert info.truncated_from_bytes is not None
    assert info.bytes_written == int(0.6 * info.truncated_from_bytes)
