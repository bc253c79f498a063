"""`walkit-data export mcap`: every topic read back with the mcap reader, counts and times."""

from __future__ import annotations

import base64
import json
import shutil
from collections import defaultdict
from pathlib import Path
from typing import Any

import cv2
import numpy as np
import pandas as pd
import pytest
from mcap.reader import make_reader

from shared_acquisition import Acquisition
from walkit_data.labelling.stamp import write_stamp
from walkit_data.sync.frames import FrameReader
from walkit_data.sync.index import read_synced_index

from .conftest import TRAIN_ONLY, copy_synced, run_cli

IMAGE_TOPICS = (
    "/camera_lower/color/compressed",
    "/camera_lower/depth/raw",
    "/camera_lower/calibration",
)
LABEL_TOPICS = {"/labels/final": "label", "/labels/joy": "label_joy", "/labels/vel": "label_vel",
                "/labels/xsens": "label_xsens"}  # fmt: skip


@pytest.fixture(scope="module")
def exported(labelled: Acquisition, tmp_path_factory: pytest.TempPathFactory) -> Path:
    out = tmp_path_factory.mktemp("mcap") / "mcap"
    done = run_cli(
        "export", "mcap", str(labelled.synced), "--out", str(out),
        "--reports", str(labelled.reports), "--no-progress",
    )  # fmt: skip
    assert done.returncode == 0, done.stdout + done.stderr
    assert done.stdout.startswith("export mcap: 2 written"), done.stdout
    return out


def _read(path: Path) -> tuple[dict[str, list[tuple[int, dict[str, Any]]]], dict[str, str], Any]:
    """Messages by topic (log time, decoded JSON), schema name by topic, and the summary."""
    messages: dict[str, list[tuple[int, dict[str, Any]]]] = defaultdict(list)
    schemas: dict[str, str] = {}
    with path.open("rb") as stream:
        reader = make_reader(stream)
        summary = reader.get_summary()
        for schema, channel, message in reader.iter_messages(log_time_order=True):
            assert schema is not None and schema.encoding == "jsonschema"
            assert channel.message_encoding == "json"
            schemas[channel.topic] = schema.name
            messages[channel.topic].append((message.log_time, json.loads(message.data)))
    return messages, schemas, summary


def _psnr(a: np.ndarray, b: np.ndarray) -> float:
    mse = float(np.mean((a.astype(np.float64) - b.astype(np.float64)) ** 2))
    return 99.0 if mse == 0 else 10 * np.log10(255.0**2 / mse)


def test_one_file_per_trial_and_a_layout(exported: Path, labelled: Acquisition) -> None:
    trials = [t for t in read_synced_index(labelled.synced) if t.status == "ok"]
    assert sorted(p.name for p in exported.glob("*.mcap")) == [
        f"{t.subject}_{t.trial}.mcap" for t in trials
    ]
    layout = json.loads((exported / "foxglove-layout.json").read_text())
    messages, _, _ = _read(exported / "S01_T01.mcap")
    shown = json.dumps(layout["configById"])
    for topic in (*IMAGE_TOPICS[:2], "/events", "/qc", *LABEL_TOPICS):
        assert topic in shown and topic in messages


def test_every_topic_with_its_counts_and_times(exported: Path, labelled: Acquisition) -> None:
    trial = labelled.synced / "S01" / "T01"
    frames = pd.read_parquet(trial / "frames.parquet").sort_values("t_ns")
    labels = pd.read_parquet(trial / "labels.parquet").set_index("frame_index")
    transitions = pd.read_parquet(trial / "transitions.parquet").sort_values("t_ns")
    xsens = pd.read_parquet(trial / "xsens.parquet").sort_values("t_ns")
    qc = json.loads((labelled.reports / "qc.json").read_text())
    findings = next(t for t in qc["trials"] if t["trial"] == "T01")["findings"]
    messages, schemas, summary = _read(exported / "S01_T01.mcap")
    times = list(frames["t_ns"])

    assert {chunk.compression for chunk in summary.chunk_indexes} == {"zstd"}
    assert schemas["/camera_lower/color/compressed"] == "foxglove.CompressedImage"
    assert schemas["/camera_lower/depth/raw"] == "foxglove.RawImage"
    assert schemas["/camera_lower/calibration"] == "foxglove.CameraCalibration"
    assert schemas["/tf"] == "foxglove.FrameTransform"
    assert schemas["/qc"] == schemas["/events"] == "foxglove.Log"
    for topic in IMAGE_TOPICS:
        assert [t for t, _ in messages[topic]] == times, topic
    tf = messages["/tf"]
    assert len(tf) == 2 * len(frames)
    assert {m["child_frame_id"] for _, m in tf} == {"base_link", "camera_lower_optical_frame"}
    for topic, column in LABEL_TOPICS.items():
        assert [t for t, _ in messages[topic]] == times
        expected = list(labels.loc[frames["frame_index"], column])
        assert [m["label"] for _, m in messages[topic]] == expected
    final_names = {m["name"] for _, m in messages["/labels/final"]}
    assert final_names <= {"STOP", "WALK", "TR", "TL", "none"} and "WALK" in final_names
    assert [t for t, _ in messages["/xsens/contacts"]] == list(xsens["t_ns"])
    assert [m["lh"] for _, m in messages["/xsens/contacts"]] == list(xsens["lh"])
    assert [t for t, _ in messages["/transitions"]] == list(transitions["t_ns"])
    final = transitions[transitions["stream"] == "final"]
    assert [t for t, _ in messages["/events"]] == list(final["t_ns"])
    assert [(m["from_label"], m["to_label"]) for _, m in messages["/transitions"]] == list(
        zip(transitions["from_label"], transitions["to_label"], strict=True)
    )
    assert len(messages["/qc"]) == len(findings)
    levels = {"PASS": 2, "WARN": 3, "FAIL": 4}
    assert [m["level"] for _, m in messages["/qc"]] == [levels[f["verdict"]] for f in findings]
    assert [t for t, _ in messages["/walker/velocity"]] == times
    v_ref = [m["v_ref"] for _, m in messages["/walker/velocity"]]
    assert np.allclose(v_ref, frames["v_ref"])


def test_images_decode_as_foxglove_documents(exported: Path, labelled: Acquisition) -> None:
    trial = labelled.synced / "S01" / "T01"
    frames = pd.read_parquet(trial / "frames.parquet").sort_values("t_ns")
    messages, _, _ = _read(exported / "S01_T01.mcap")
    position = len(frames) // 2
    rgb_ref, depth_ref = frames["rgb_ref"].iloc[position], frames["depth_ref"].iloc[position]
    with FrameReader(trial) as reader:
        source = dict(reader.read([rgb_ref, depth_ref]))
    depth = messages["/camera_lower/depth/raw"][position][1]
    assert depth["encoding"] == "16UC1" and depth["step"] == depth["width"] * 2
    plane = np.frombuffer(base64.b64decode(depth["data"]), "<u2").reshape(
        depth["height"], depth["width"]
    )
    assert np.array_equal(plane, source[depth_ref])
    rgb = messages["/camera_lower/color/compressed"][position][1]
    assert rgb["format"] == "jpeg"
    bgr = cv2.imdecode(np.frombuffer(base64.b64decode(rgb["data"]), np.uint8), cv2.IMREAD_COLOR)
    assert _psnr(bgr[..., ::-1], source[rgb_ref]) > 30.0
    calibration = messages["/camera_lower/calibration"][position][1]
    assert (calibration["width"], calibration["height"]) == (plane.shape[1], plane.shape[0])
    assert len(calibration["K"]) == 9 and len(calibration["P"]) == 12


def test_rerun_skips_and_a_broken_trial_costs_itself(labelled: Acquisition, tmp_path: Path) -> None:
    synced = copy_synced(labelled, tmp_path)
    out = tmp_path / "mcap"
    args = ("export", "mcap", str(synced), "--out", str(out), "--no-progress")
    assert run_cli(*args).returncode == 0
    before = (out / "S01_T02.mcap").stat().st_mtime_ns
    again = run_cli(*args)
    assert again.stdout.startswith("export mcap: 0 written, 2 unchanged"), again.stdout
    assert (out / "S01_T02.mcap").stat().st_mtime_ns == before
    (synced / "S01/T01/transitions.parquet").unlink()
    broken = run_cli(*args)
    assert broken.returncode == 1
    assert "S01/T01" in broken.stdout and "transitions.parquet" in broken.stdout
    assert "label-qc" in broken.stdout
    assert (out / "S01_T02.mcap").stat().st_mtime_ns == before  # the other trial is kept
    assert not (out / "S01_T01.mcap").exists()  # made from the old files: no longer its export
    assert not list(out.glob("*.tmp")) and not list(out.glob(".*.tmp"))
    shutil.rmtree(synced / "S01/T02")  # listed in index.parquet, folder gone
    gone = run_cli(*args)
    assert gone.returncode == 1
    assert "S01/T02" in gone.stdout and "trial folder missing" in gone.stdout
    assert not (out / "S01_T02.mcap").exists()


def test_missing_reports_is_a_usage_error(labelled: Acquisition, tmp_path: Path) -> None:
    done = run_cli(
        "export", "mcap", str(labelled.synced), "--out", str(tmp_path / "mcap"),
        "--reports", str(tmp_path / "nowhere"),
    )  # fmt: skip
    assert done.returncode == 2
    assert "report folder not found: run `walkit-data label-qc` first" in done.stderr
    assert not (tmp_path / "mcap").exists()


def test_nulls_in_synced_are_no_label_and_null(labelled: Acquisition, tmp_path: Path) -> None:
    """synced/ with nullable columns (null labels, contacts, velocities) exports as -1 and null."""
    synced = copy_synced(labelled, tmp_path)
    trial = synced / "S01/T01"
    labels = pd.read_parquet(trial / "labels.parquet")
    unlabelled = labels["label_xsens"] == -1
    assert unlabelled.any()
    labels["label_xsens"] = labels["label_xsens"].astype("Int8").mask(unlabelled)
    labels.to_parquet(trial / "labels.parquet", index=False)
    frames = pd.read_parquet(trial / "frames.parquet")
    frames["lh"] = frames["lh"].astype("Int8").mask(frames["lh"] == -1)
    frames["v_odom"] = frames["v_odom"].astype("Float64")
    frames.loc[0, "v_odom"] = pd.NA
    frames.to_parquet(trial / "frames.parquet", index=False)
    write_stamp(trial, None, "PASS")  # as a label-qc that wrote nullable columns would
    out = tmp_path / "mcap"
    done = run_cli("export", "mcap", str(synced), "--out", str(out), "--no-progress")
    assert done.returncode == 0, done.stdout + done.stderr
    messages, _, _ = _read(out / "S01_T01.mcap")
    xsens = [m["label"] for _, m in messages["/labels/xsens"]]
    assert xsens.count(-1) == int(unlabelled.sum())
    assert messages["/walker/velocity"][0][1]["v_odom"] is None
    lerobot = tmp_path / "lerobot"
    done = run_cli(
        "export", "lerobot", str(synced), "--out", str(lerobot), "--no-progress", *TRAIN_ONLY
    )
    assert done.returncode == 0, done.stdout + done.stderr
    rows = pd.read_parquet(lerobot / "data/chunk-000/file-000.parquet")
    assert (rows["label_xsens"] == -1).sum() == int(unlabelled.sum())
    state = np.stack(rows["observation.state"].to_numpy())
    valid = np.stack(rows["observation.state_valid"].to_numpy())
    assert not np.isnan(state).any()  # unknown is 0 in the state and 0 in its mask
    assert state[0, 0] == 0.0 and valid[0, 0] == 0.0  # v_odom null
    assert (valid[:, 2] == 0).sum() == int(frames["lh"].isna().sum())
    assert (state[valid[:, 2] == 0, 2] == 0).all()


def _panels(node: Any) -> list[str]:
    """The panel ids a Foxglove layout tree places."""
    if isinstance(node, str):
        return [node]
    return [*_panels(node["first"]), *_panels(node["second"])]


def test_the_layout_places_every_panel_it_configures(exported: Path) -> None:
    layout = json.loads((exported / "foxglove-layout.json").read_text())
    placed = _panels(layout["layout"])
    assert sorted(placed) == sorted(layout["configById"])
    assert "3D!scene" in placed


@pytest.fixture(scope="module")
def ros2_exported(labelled: Acquisition, tmp_path_factory: pytest.TempPathFactory) -> Path:
    out = tmp_path_factory.mktemp("mcap-ros2") / "mcap"
    done = run_cli(
        "export", "mcap", str(labelled.synced), "--out", str(out), "--encoding", "ros2",
        "--reports", str(labelled.reports), "--no-progress",
    )  # fmt: skip
    assert done.returncode == 0, done.stdout + done.stderr
    assert done.stdout.startswith("export mcap: 2 written"), done.stdout
    return out


ROS2_TYPES = {
    "/camera_lower/color/image_raw/compressed": "sensor_msgs/msg/CompressedImage",
    "/camera_lower/depth/image_raw/compressedDepth": "sensor_msgs/msg/CompressedImage",
    "/camera_lower/color/camera_info": "sensor_msgs/msg/CameraInfo",
    "/tf": "tf2_msgs/msg/TFMessage",
    "/tf_static": "tf2_msgs/msg/TFMessage",
    **{topic: "walkit_msgs/msg/Label" for topic in LABEL_TOPICS},
    "/transitions": "walkit_msgs/msg/Transition",
    "/events": "rcl_interfaces/msg/Log",
    "/walker/velocity": "walkit_msgs/msg/Velocity",
    "/xsens/contacts": "walkit_msgs/msg/FootContacts",
    "/qc": "rcl_interfaces/msg/Log",
}


def test_ros2_mcap_reads_with_rosbags(ros2_exported: Path, labelled: Acquisition) -> None:
    """rosbags' reader with a plain ROS 2 type store: the walkit_msgs types come from the file."""
    from rosbags.highlevel import AnyReader
    from rosbags.typesys import Stores, get_typestore

    trial = next(t for t in read_synced_index(labelled.synced) if t.status == "ok")
    frames = pd.read_parquet(trial.path / "frames.parquet").sort_values("t_ns")
    labels = pd.read_parquet(trial.path / "labels.parquet").set_index("frame_index")
    path = ros2_exported / f"{trial.subject}_{trial.trial}.mcap"
    by_topic: dict[str, list[tuple[int, Any]]] = defaultdict(list)
    with AnyReader([path], default_typestore=get_typestore(Stores.ROS2_HUMBLE)) as reader:
        assert {c.topic: c.msgtype for c in reader.connections} == ROS2_TYPES
        for connection, t_ns, raw in reader.messages():
            if connection.topic.startswith("/camera") and len(by_topic[connection.topic]) > 2:
                continue  # three images are enough; the rest only counted below
            by_topic[connection.topic].append((t_ns, reader.deserialize(raw, connection.msgtype)))
        counts = {c.topic: c.msgcount for c in reader.connections}
    n = len(frames)
    for topic in (*ROS2_TYPES.keys() - {"/tf_static", "/transitions", "/events", "/qc",
                                         "/xsens/contacts"},):  # fmt: skip
        assert counts[topic] == n, topic
    assert counts["/tf_static"] == 1
    final = [message.label for _, message in by_topic["/labels/final"]]
    assert final == list(labels.loc[frames["frame_index"], "label"].fillna(-1).astype(int))
    times = [t for t, _ in by_topic["/labels/final"]]
    stamps = [
        m.transforms[0].header.stamp.sec * 10**9 + m.transforms[0].header.stamp.nanosec
        for _, m in by_topic["/tf"]
    ]
    assert times == list(frames["t_ns"]) == stamps
    ((_, static),) = by_topic["/tf_static"]
    assert static.transforms[0].child_frame_id == "camera_lower_optical_frame"
    refs = list(frames["depth_ref"].iloc[:3])
    with FrameReader(trial.path) as frames_reader:
        source = dict(frames_reader.read(refs))
    for (_, message), ref in zip(by_topic["/camera_lower/depth/image_raw/compressedDepth"], refs,
                                 strict=True):  # fmt: skip
        assert message.format == "16UC1; compressedDepth png"
        depth = cv2.imdecode(np.frombuffer(bytes(message.data[12:]), np.uint8), -1)
        assert depth.dtype == np.uint16 and np.array_equal(depth, source[ref])
    (_, rgb), *_ = by_topic["/camera_lower/color/image_raw/compressed"]
    assert rgb.format == "rgb8; jpeg compressed bgr8"
    _, info = by_topic["/camera_lower/color/camera_info"][0]
    assert (info.width, info.height, info.distortion_model) == (*labelled.camera, "plumb_bob")
    velocity = [m for _, m in by_topic["/walker/velocity"]]
    v_ref = frames["v_ref"].to_numpy(np.float64)
    assert np.allclose([m.v_ref for m in velocity], v_ref, equal_nan=True)
    assert by_topic["/qc"] and all(m.name == "label-qc" for _, m in by_topic["/qc"])


def test_ros2_mcap_reads_with_mcap_ros2_support(ros2_exported: Path, labelled: Acquisition) -> None:
    from mcap_ros2.decoder import DecoderFactory

    trial = next(t for t in read_synced_index(labelled.synced) if t.status == "ok")
    transitions = pd.read_parquet(trial.path / "transitions.parquet")
    decoded: dict[str, list[Any]] = defaultdict(list)
    with (ros2_exported / f"{trial.subject}_{trial.trial}.mcap").open("rb") as stream:
        reader = make_reader(stream, decoder_factories=[DecoderFactory()])
        assert reader.get_header().profile == "ros2"
        for schema, channel, _, message in reader.iter_decoded_messages(log_time_order=True):
            assert schema is not None and schema.encoding == "ros2msg"
            assert channel.message_encoding == "cdr"
            assert schema.name == ROS2_TYPES[channel.topic]
            decoded[channel.topic].append(message)
    assert len(decoded["/transitions"]) == len(transitions)
    first = decoded["/transitions"][0]
    assert first.stream in set(transitions["stream"]) and first.from_name in CLASS_NAMES_OR_NONE
    contacts = decoded["/xsens/contacts"][0]
    assert {contacts.lh, contacts.lt, contacts.rh, contacts.rt} <= {-1, 0, 1}
    tf = decoded["/tf"][-1].transforms[0]
    assert (tf.header.frame_id, tf.child_frame_id) == ("odom", "base_link")
    layout = json.loads((ros2_exported / "foxglove-layout.json").read_text())
    shown = json.dumps(layout["configById"])
    assert "/camera_lower/color/image_raw/compressed" in shown


CLASS_NAMES_OR_NONE = {"STOP", "WALK", "TR", "TL", "none"}
