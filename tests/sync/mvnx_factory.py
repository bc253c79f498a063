"""Test-side MVNX generator with a switch for every real-world variant the reader must survive."""

from __future__ import annotations

from collections.abc import Sequence
from dataclasses import dataclass, field
from pathlib import Path
from typing import Literal

import numpy as np

NAMESPACE = "http://www.xsens.com/mvn/mvnx"

FULL_BODY_SEGMENTS: tuple[str, ...] = (
    "Pelvis", "L5", "L3", "T12", "T8", "Neck", "Head",
    "RightShoulder", "RightUpperArm", "RightForeArm", "RightHand",
    "LeftShoulder", "LeftUpperArm", "LeftForeArm", "LeftHand",
    "RightUpperLeg", "RightLowerLeg", "RightFoot", "RightToe",
    "LeftUpperLeg", "LeftLowerLeg", "LeftFoot", "LeftToe",
)  # fmt: skip
LOWER_BODY_SEGMENTS: tuple[str, ...] = (
    "Pelvis", "RightUpperLeg", "RightLowerLeg", "RightFoot", "RightToe",
    "LeftUpperLeg", "LeftLowerLeg", "LeftFoot", "LeftToe",
)  # fmt: skip
UPPER_BODY_SEGMENTS: tuple[str, ...] = FULL_BODY_SEGMENTS[:15]
FULL_BODY_SENSORS: tuple[str, ...] = (
    "Pelvis", "T8", "Head", "RightShoulder", "RightUpperArm", "RightForeArm", "RightHand",
    "LeftShoulder", "LeftUpperArm", "LeftForeArm", "LeftHand", "RightUpperLeg",
    "RightLowerLeg", "RightFoot", "LeftUpperLeg", "LeftLowerLeg", "LeftFoot",
)  # fmt: skip
FULL_BODY_JOINTS: tuple[str, ...] = (
    "jL5S1", "jL4L3", "jL1T12", "jT9T8", "jT1C7", "jC1Head",
    "jRightT4Shoulder", "jRightShoulder", "jRightElbow", "jRightWrist",
    "jLeftT4Shoulder", "jLeftShoulder", "jLeftElbow", "jLeftWrist",
    "jRightHip", "jRightKnee", "jRightAnkle", "jRightBallFoot",
    "jLeftHip", "jLeftKnee", "jLeftAnkle", "jLeftBallFoot",
)  # fmt: skip
ERGO_JOINTS: tuple[str, ...] = ("T8_Head", "T8_LeftUpperArm", "T8_RightUpperArm", "Pelvis_T8")
CONTACT_LABELS: tuple[str, ...] = (
    "LeftFoot_Heel",
    "LeftFoot_Toe",
    "RightFoot_Heel",
    "RightFoot_Toe",
)

# (channel, what it is per: segment|sensor|joint|ergo|contact|fixed, values per item)
CHANNEL_LAYOUT: tuple[tuple[str, str, int], ...] = (
    ("orientation", "segment", 4),
    ("position", "segment", 3),
    ("velocity", "segment", 3),
    ("acceleration", "segment", 3),
    ("angularVelocity", "segment", 3),
    ("angularAcceleration", "segment", 3),
    ("footContacts", "contact", 1),
    ("sensorFreeAcceleration", "sensor", 3),
    ("sensorMagneticField", "sensor", 3),
    ("sensorOrientation", "sensor", 4),
    ("jointAngle", "joint", 3),
    ("jointAngleXZY", "joint", 3),
    ("jointAngleErgo", "ergo", 3),
    ("centerOfMass", "fixed", 3),
)
ALL_CHANNELS: tuple[str, ...] = tuple(name for name, _, _ in CHANNEL_LAYOUT)
V3_CHANNELS: tuple[str, ...] = tuple(
    c for c in ALL_CHANNELS if c not in ("footContacts", "jointAngleErgo")
)

Configuration = Literal["FullBody", "LowerBody", "UpperBody"]
CalibrationIndex = Literal["missing", "empty", "negative"]


@dataclass
class MvnxSpec:
    """Every switch of the generator; the defaults make a plain MVN 2021 FullBody v4 export."""

    n_frames: int = 120
    frame_rate: int = 60
    version: Literal[3, 4] = 4
    configuration: Configuration = "FullBody"
    channels: Sequence[str] | None = None  # None: all channels of the version
    calibration: Sequence[str] = ("identity", "tpose", "tpose-isb")
    calibration_index: CalibrationIndex = "empty"
    type_attribute: bool = True  # some v3 exports write no `type` on frames
    first_index: int = 0
    index_gaps: Sequence[int] = ()  # frame numbers (0-based) after which one index is skipped
    ms_zero: bool = False  # MVN 2019 exports write ms="0" on every frame
    rec_date_ms: bool | None = None  # None: present in v4, absent in v3
    namespace: bool = True
    crlf: bool = False
    contact_definition: bool | None = None  # None: present iff footContacts is exported
    contact_order: Sequence[int] = (0, 1, 2, 3)  # permutation of CONTACT_LABELS in the file
    truncate_after_frame: int | None = None  # cut the file in the middle of the next frame
    trailing_nuls: int = 0  # a killed recorder can leave a zero-filled tail
    bad_frame: int | None = None  # this normal frame gets one value too many in "position"
    start_ms: int = 1_700_000_000_000
    seed: int = 0


@dataclass
class MvnxTruth:
    """What was written, to compare a reader's output against."""

    spec: MvnxSpec
    segments: tuple[str, ...]
    sensors: tuple[str, ...]
    joints: tuple[str, ...]
    index: np.ndarray
    time_s: np.ndarray
    ms: np.ndarray
    channels: dict[str, np.ndarray] = field(default_factory=dict)  # (n, width), as written
    contacts: np.ndarray | None = None  # (n, 4) bool in CONTACT_LABELS order

    @property
    def n_frames(self) -> int:
        return len(self.index)


def configuration_items(
    configuration: Configuration,
) -> tuple[tuple[str, ...], tuple[str, ...], tuple[str, ...]]:
    """Segments, sensors and joints of a suit configuration."""
    if configuration == "FullBody":
        return FULL_BODY_SEGMENTS, FULL_BODY_SENSORS, FULL_BODY_JOINTS
    if configuration == "LowerBody":
        return LOWER_BODY_SEGMENTS, (), FULL_BODY_JOINTS[14:]
    return UPPER_BODY_SEGMENTS, FULL_BODY_SENSORS[:11], FULL_BODY_JOINTS[:14]


def gait_contacts(n_frames: int, frame_rate: float, period_s: float = 1.1) -> np.ndarray:
    """Heel/toe contacts of a steady gait: heel strike, foot flat, heel off, toe off."""
    phase = (np.arange(n_frames) / frame_rate / period_s) % 1.0
    right = (phase + 0.5) % 1.0
    out = np.zeros((n_frames, 4), dtype=bool)
    for col, ph in ((0, phase), (2, right)):
        out[:, col] = ph < 0.45  # heel on the ground from strike to heel off
        out[:, col + 1] = (ph > 0.08) & (ph < 0.62)  # toe from foot flat to toe off
    return out


def _values(rng: np.random.Generator, n: int, width: int) -> np.ndarray:
    # Integers in micro-units written with 6 decimals: the text is exact, so is the truth.
    return rng.integers(-3_000_000, 3_000_000, size=(n, width)).astype(np.float64) / 1e6


def _row_format(width: int, integer: bool) -> str:
    return " ".join(["%d" if integer else "%.6f"] * width)


def write_mvnx(path: Path, spec: MvnxSpec | None = None) -> MvnxTruth:
    """Write an MVNX file following `spec`; return what was written.

    Args:
        path: The file to write.
        spec: The variant; defaults to `MvnxSpec()`.

    Returns:
        The truth: index, time, every channel as (n, width) float arrays, contacts.
    """
    spec = spec or MvnxSpec()
    rng = np.random.default_rng(spec.seed)
    segments, sensors, joints = configuration_items(spec.configuration)
    default_channels = V3_CHANNELS if spec.version == 3 else ALL_CHANNELS
    channels = tuple(spec.channels) if spec.channels is not None else default_channels
    if spec.configuration == "LowerBody":
        channels = tuple(c for c, per, _ in CHANNEL_LAYOUT if c in channels and per != "sensor")
    counts = {
        "segment": len(segments),
        "sensor": len(sensors),
        "joint": len(joints),
        "ergo": len(ERGO_JOINTS),
        "contact": 4,
        "fixed": 1,
    }
    layout = {name: (per, k) for name, per, k in CHANNEL_LAYOUT}
    n = spec.n_frames
    skips = np.zeros(n, dtype=np.int64)
    for after in spec.index_gaps:
        skips[after + 1 :] += 1
    index = spec.first_index + np.arange(n, dtype=np.int64) + skips
    first = index[0] if n else 0
    time_ms = np.floor((index - first) * 1000.0 / spec.frame_rate).astype(np.int64)
    ms = spec.start_ms + time_ms
    truth = MvnxTruth(
        spec=spec,
        segments=segments,
        sensors=sensors,
        joints=joints,
        index=index,
        time_s=(index - first) / float(spec.frame_rate),
        ms=np.zeros(n, dtype=np.int64) if spec.ms_zero else ms,
    )
    contacts = gait_contacts(n, spec.frame_rate)
    if spec.configuration == "UpperBody":
        contacts[:] = True
    for name in channels:
        per, k = layout[name]
        if name == "footContacts":
            truth.channels[name] = contacts[:, list(spec.contact_order)].astype(np.float64)
            truth.contacts = contacts
        else:
            truth.channels[name] = _values(rng, n, counts[per] * k)
    if "footContacts" not in channels:
        truth.contacts = None

    nl = "\r\n" if spec.crlf else "\n"
    has_definition = (
        spec.contact_definition
        if spec.contact_definition is not None
        else "footContacts" in channels
    )
    has_rec_ms = spec.rec_date_ms if spec.rec_date_ms is not None else spec.version == 4
    point_tag = "pos_b" if spec.version == 4 else "pos_s"
    xmlns = f' xmlns="{NAMESPACE}"' if spec.namespace else ""
    head: list[str] = [
        '<?xml version="1.0" encoding="UTF-8"?>',
        f'<mvnx version="{spec.version}"{xmlns} '
        'xmlns:xsi="http://www.w3.org/2001/XMLSchema-instance">',
        '<mvn version="2021.0.1" build="Version 2021.0.1. Build 7062. Date 2021-04-01."/>',
        "<comment></comment>",
    ]
    subject_attrs = [
        'label="walkit"',
        f'frameRate="{spec.frame_rate}"',
        f'segmentCount="{len(segments)}"',
        'recDate="Mon Mar 08 10:21:47.123 2021"',
    ]
    if has_rec_ms:
        subject_attrs.append(f'recDateMSecsSinceEpoch="{spec.start_ms}"')
    subject_attrs.append(f'configuration="{spec.configuration}"')
    subject_attrs.append('userScenario="noLevel"')
    if spec.version == 4:
        subject_attrs.append('processingQuality="HD"')
    head.append("<subject " + " ".join(subject_attrs) + ">")
    head.append("<comment>test subject</comment>")
    head.append("<segments>")
    for i, seg in enumerate(segments, start=1):
        head.append(f'<segment label="{seg}" id="{i}">')
        head.append("<points>")
        for j, point in enumerate(("pOrigin", f"j{seg}End")):
            head.append(
                f'<point label="{point}"><{point_tag}>0 {0.1 * j:.6f} 0</{point_tag}></point>'
            )
        head.append("</points>")
        head.append("</segment>")
    head.append("</segments>")
    if sensors:
        head.append("<sensors>")
        head.extend(f'<sensor label="{s}"/>' for s in sensors)
        head.append("</sensors>")
    head.append("<joints>")
    for joint in joints:
        head.append(f'<joint label="{joint}">')
        head.append(f"<connector1>Pelvis/{joint}</connector1>")
        head.append(f"<connector2>Pelvis/{joint}</connector2>")
        head.append("</joint>")
    head.append("</joints>")
    if spec.version == 4:
        head.append("<ergonomicJointAngles>")
        for i, ergo in enumerate(ERGO_JOINTS):
            head.append(
                f'<ergonomicJointAngle label="{ergo}" index="{i}" '
                'parentSegment="Pelvis" childSegment="T8"/>'
            )
        head.append("</ergonomicJointAngles>")
    if has_definition:
        head.append("<footContactDefinition>")
        for position, label_index in enumerate(spec.contact_order):
            head.append(
                f'<contactDefinition index="{position}" label="{CONTACT_LABELS[label_index]}"/>'
            )
        head.append("</footContactDefinition>")
    head.append(
        f'<frames segmentCount="{len(segments)}" sensorCount="{len(sensors)}" '
        f'jointCount="{len(joints)}">'
    )

    calibration_pose = " ".join(["0.000000"] * (len(segments) * 3))
    identity = " ".join(["1.000000 0.000000 0.000000 0.000000"] * len(segments))
    with path.open("w", encoding="utf-8", newline="") as out:
        out.write(nl.join(head) + nl)
        for kind in spec.calibration:
            attrs = ['time="0"']
            if spec.calibration_index == "empty":
                attrs.append('index=""')
            elif spec.calibration_index == "negative":
                attrs.append('index="-1"')
            attrs.append('tc="00:00:00:00"')
            attrs.append(f'ms="{0 if spec.ms_zero else spec.start_ms}"')
            if spec.type_attribute:
                attrs.append(f'type="{kind}"')
            out.write(f"<frame {' '.join(attrs)}>{nl}")
            out.write(f"<orientation>{identity}</orientation>{nl}")
            out.write(f"<position>{calibration_pose}</position>{nl}</frame>{nl}")
        formats = {
            name: _row_format(values.shape[1], integer=name == "footContacts")
            for name, values in truth.channels.items()
        }
        for f in range(n):
            if spec.truncate_after_frame is not None and f > spec.truncate_after_frame:
                # The recorder died while writing this frame: half a frame, no closing tags.
                out.write(f'<frame time="{time_ms[f]}" index="{index[f]}" tc="00:00:0')
                break
            seconds, millis = divmod(int(time_ms[f]), 1000)
            tc = f"00:{seconds // 60:02d}:{seconds % 60:02d}:{millis * 60 // 1000:02d}"
            frame_ms = 0 if spec.ms_zero else int(ms[f])
            type_attr = ' type="normal"' if spec.type_attribute else ""
            parts = [
                f'<frame time="{time_ms[f]}" index="{index[f]}" tc="{tc}" '
                f'ms="{frame_ms}"{type_attr}>'
            ]
            for name, values in truth.channels.items():
                text = formats[name] % tuple(values[f])
                if name == "position" and spec.bad_frame == f:
                    text += " 0.5"
                parts.append(f"<{name}>{text}</{name}>")
            parts.append("</frame>")
            out.write(nl.join(parts) + nl)
        else:
            out.write(f"</frames>{nl}</subject>{nl}")
            out.write(f'<securityCode code="00000000"/>{nl}</mvnx>{nl}')
        if spec.trailing_nuls:
            out.write("\0" * spec.trailing_nuls)
    if spec.truncate_after_frame is not None:
        keep = slice(0, spec.truncate_after_frame + 1)
        truth.index = truth.index[keep]
        truth.time_s = truth.time_s[keep]
        truth.ms = truth.ms[keep]
        truth.channels = {k: v[keep] for k, v in truth.channels.items()}
        if truth.contacts is not None:
            truth.contacts = truth.contacts[keep]
    return truth
