"""The Xsens MVN export of a simulated trial: an MVNX version 4 file, written as a text stream.

Layout as MVN Analyze writes it: `<mvnx version="4">` holding `<mvn>`, `<comment>`, `<subject>`
(with `<comment>`, `<segments>` (23, with points), `<sensors>` (17), `<joints>` (22),
`<ergonomicJointAngles>`, `<footContactDefinition>`, `<frames>`) and `<securityCode>`. The
frames start with the three calibration frames (identity, tpose, tpose-isb), then one normal
frame per sample with orientation, position, velocity, acceleration, angularVelocity,
angularAcceleration and footContacts, in that order.

Timing: the suit starts at `scenario.xsens_start_ns` on the walker clock and runs on its own
clock, so normal frame k is recorded at walker time
`xsens_start_ns + k / (rate_hz (1 + ppm 1e-6))` s (docs/internals.md).
"""

from __future__ import annotations

import datetime as dt
import itertools
import math
from dataclasses import dataclass, field
from pathlib import Path
from typing import TextIO

import numpy as np
import numpy.typing as npt

from walkit_data.acquisition.body import BodyDimensions, body_pose
from walkit_data.acquisition.profiles import DEFAULT, SimulationProfile
from walkit_data.acquisition.scenario import FloatArray, TrialScenario
from walkit_data.contracts import MVNX_CONTACT_NAMES, NS_PER_S
from walkit_data.errors import WalkitError

SEGMENTS: tuple[str, ...] = (
    "Pelvis",
    "L5",
    "L3",
    "T12",
    "T8",
    "Neck",
    "Head",
    "RightShoulder",
    "RightUpperArm",
    "RightForeArm",
    "RightHand",
    "LeftShoulder",
    "LeftUpperArm",
    "LeftForeArm",
    "LeftHand",
    "RightUpperLeg",
    "RightLowerLeg",
    "RightFoot",
    "RightToe",
    "LeftUpperLeg",
    "LeftLowerLeg",
    "LeftFoot",
    "LeftToe",
)
SENSORS: tuple[str, ...] = (
    "Pelvis",
    "T8",
    "Head",
    "RightShoulder",
    "RightUpperArm",
    "RightForeArm",
    "RightHand",
    "LeftShoulder",
    "LeftUpperArm",
    "LeftForeArm",
    "LeftHand",
    "RightUpperLeg",
    "RightLowerLeg",
    "RightFoot",
    "LeftUpperLeg",
    "LeftLowerLeg",
    "LeftFoot",
)
JOINTS: tuple[tuple[str, str, str], ...] = (
    ("jL5S1", "Pelvis", "L5"),
    ("jL4L3", "L5", "L3"),
    ("jL1T12", "L3", "T12"),
    ("jT9T8", "T12", "T8"),
    ("jT1C7", "T8", "Neck"),
    ("jC1Head", "Neck", "Head"),
    ("jRightT4Shoulder", "T8", "RightShoulder"),
    ("jRightShoulder", "RightShoulder", "RightUpperArm"),
    ("jRightElbow", "RightUpperArm", "RightForeArm"),
    ("jRightWrist", "RightForeArm", "RightHand"),
    ("jLeftT4Shoulder", "T8", "LeftShoulder"),
    ("jLeftShoulder", "LeftShoulder", "LeftUpperArm"),
    ("jLeftElbow", "LeftUpperArm", "LeftForeArm"),
    ("jLeftWrist", "LeftForeArm", "LeftHand"),
    ("jRightHip", "Pelvis", "RightUpperLeg"),
    ("jRightKnee", "RightUpperLeg", "RightLowerLeg"),
    ("jRightAnkle", "RightLowerLeg", "RightFoot"),
    ("jRightBallFoot", "RightFoot", "RightToe"),
    ("jLeftHip", "Pelvis", "LeftUpperLeg"),
    ("jLeftKnee", "LeftUpperLeg", "LeftLowerLeg"),
    ("jLeftAnkle", "LeftLowerLeg", "LeftFoot"),
    ("jLeftBallFoot", "LeftFoot", "LeftToe"),
)
ERGONOMIC_JOINT_ANGLES: tuple[tuple[str, str, str], ...] = (
    ("T8_Head", "T8", "Head"),
    ("T8_LeftUpperArm", "T8", "LeftUpperArm"),
    ("T8_RightUpperArm", "T8", "RightUpperArm"),
    ("Pelvis_T8", "Pelvis", "T8"),
    ("Vertical_Pelvis", "Pelvis", "Pelvis"),
    ("Vertical_T8", "T8", "T8"),
)
MVN_VERSION = "2021.0.1"
MVN_BUILD = "Version 2021.0.1. Build 6210. Date 2021-02-10. Revision 115637."
_INDEX = {name: index for index, name in enumerate(SEGMENTS)}
# Quaternions to 1e-6, positions to 10 um, derivatives to 1e-4: MVN-like, and it keeps a
# 40 s trial under ~10 MB.
_PRECISION = {
    "orientation": "%.6f",
    "position": "%.5f",
    "velocity": "%.4f",
    "acceleration": "%.4f",
    "angularVelocity": "%.4f",
    "angularAcceleration": "%.4f",
}
_PAD = 3  # frames of context around a chunk keep its finite differences centred
_CHANNELS = (
    "orientation",
    "position",
    "velocity",
    "acceleration",
    "angularVelocity",
    "angularAcceleration",
)


class MvnxWriterError(WalkitError):
    """The MVNX file cannot be written."""


@dataclass(frozen=True)
class ContactDropout:
    """A run of `0 0 0 0` foot contacts in the export (normal frames first..last, inclusive)."""

    first_frame: int
    last_frame: int
    start_ns: int
    end_ns: int
    across_transition: bool
    source: str  # "default" (10 % of trials) | "faults"

    def as_dict(self) -> dict[str, object]:
        return {
            "kind": "xsens_contact_dropout",
            "first_frame": self.first_frame,
            "last_frame": self.last_frame,
            "start_ns": self.start_ns,
            "end_ns": self.end_ns,
            "across_transition": self.across_transition,
            "source": self.source,
        }


PATIENT_ARTEFACTS: tuple[str, ...] = (
    "shuffle",  # heel-down shuffle: the heel stays "in contact" through the step's swing
    "toe_only",  # the heel never lands; the toe contact starts at the strike
    "drag",  # the toe stays "in contact" through part or all of the swing
    "lean_hold",  # the heel stays "in contact" after it rises, the user leaning on the walker
    "long_bounce",  # a 4-12 sample bounce after a contact change
    "stance_loss",  # a 4-12 sample loss of contact in stance
    "swing_contact",  # a 4-12 sample false contact in swing
)


@dataclass
class ContactArtefacts:
    """The profile's contact artefacts in one export (for truth.json): counts, and where the
    artefacts that outlast the labeller's debounce are (`spans`: kind, channel, first and last
    normal frame, inclusive)."""

    flickers: int = 0
    false_contacts: int = 0
    slides: int = 0
    spans: list[tuple[str, str, int, int]] = field(default_factory=list)

    def add(self, kind: str, column: int, first: int, last: int) -> None:
        self.spans.append((kind, MVNX_CHANNELS[column], int(first), int(last)))

    def as_dict(self) -> dict[str, int]:
        counts = {
            "flickers": self.flickers,
            "false_contacts": self.false_contacts,
            "slides": self.slides,
        }
        if self.spans:
            for kind in PATIENT_ARTEFACTS:
                counts[kind] = sum(1 for span in self.spans if span[0] == kind)
        return counts

    def span_records(self) -> list[dict[str, object]]:
        return [
            {"kind": kind, "channel": channel, "first_frame": first, "last_frame": last}
            for kind, channel, first, last in self.spans
        ]


MVNX_CHANNELS: tuple[str, ...] = ("lh", "lt", "rh", "rt")


def _on_runs(channel: npt.NDArray[np.bool_]) -> list[tuple[int, int]]:
    """(start, end exclusive) of every run of True."""
    padded = np.concatenate([[False], channel, [False]]).astype(np.int8)
    edges = np.diff(padded)
    starts: list[int] = np.flatnonzero(edges == 1).tolist()
    ends: list[int] = np.flatnonzero(edges == -1).tolist()
    return list(zip(starts, ends, strict=True))


def patient_gait_artefacts(
    contacts: npt.NDArray[np.bool_],
    rate_hz: float,
    profile: SimulationProfile,
    rng: np.random.Generator,
    counts: ContactArtefacts,
) -> npt.NDArray[np.bool_]:
    """How a patient's steps fool the contact detection, on the true contacts (before jitter).

    Per step of each foot (a heel's swing gap, from its heel-off to its next strike): a
    heel-down shuffle keeps the heel on through the swing; else a toe-only step keeps the heel
    off through the next stance and lets the toe contact start at the strike; else the heel
    may read on for `lean_hold_s` after it rises (the user leans on the walker, the foot
    unloads slowly), never past the toe off. Per toe off: the toe may drag through
    `drag_share` of the swing. The true events (truth.json) stay where they were.
    """
    out = contacts.copy()
    for heel_col, toe_col in ((0, 1), (2, 3)):
        heel, toe = contacts[:, heel_col], contacts[:, toe_col]
        heel_runs = _on_runs(heel)
        toe_runs = _on_runs(toe)
        for (_, off), (strike, next_off) in itertools.pairwise(heel_runs):
            draw = rng.random()
            p_shuffle = profile.shuffle_probability
            p_toe = p_shuffle + profile.toe_only_probability
            p_lean = p_toe + profile.lean_hold_probability
            if draw < p_shuffle:
                out[off:strike, heel_col] = True
                counts.add("shuffle", heel_col, off, strike - 1)
            elif draw < p_toe:
                out[strike:next_off, heel_col] = False
                flat = [a for a, _ in toe_runs if strike <= a < next_off]
                if flat:
                    out[strike : flat[0], toe_col] = True
                counts.add("toe_only", heel_col, strike, next_off - 1)
            elif draw < p_lean:
                toe_off = next((b for a, b in toe_runs if a < off < b), off + 1)
                frames = round(float(rng.uniform(*profile.lean_hold_s)) * rate_hz)
                hold = min(frames, toe_off - off - 1)
                if hold >= 1:
                    out[off : off + hold, heel_col] = True
                    counts.add("lean_hold", heel_col, off, off + hold - 1)
        for (_, off), (landing, _) in itertools.pairwise(toe_runs):
            if rng.random() >= profile.drag_probability:
                continue
            frames = round(float(rng.uniform(*profile.drag_share)) * (landing - off))
            if frames >= 1:
                out[off : off + frames, toe_col] = True
                counts.add("drag", toe_col, off, off + frames - 1)
    return out


def long_contact_errors(
    contacts: npt.NDArray[np.int8],
    profile: SimulationProfile,
    rng: np.random.Generator,
    counts: ContactArtefacts,
) -> npt.NDArray[np.int8]:
    """Contact errors of 4-12 samples (`long_error_frames`), longer than the debounce.

    Per channel: a bounce after a contact change (1-2 samples in), a loss inside a contact run,
    a false contact inside a no-contact run; each at least two samples from the run's ends.
    """
    out = contacts.copy()
    lo, hi = profile.long_error_frames
    for column in range(4):
        channel = out[:, column]
        change = np.flatnonzero(np.diff(channel) != 0) + 1
        bounces: list[tuple[int, int]] = []
        for at in change:
            if rng.random() >= profile.long_bounce_probability:
                continue
            gap = int(rng.integers(1, 3))
            length = int(rng.integers(lo, hi + 1))
            a, b = int(at) + gap, int(at) + gap + length
            if b + 3 < len(channel) and np.all(channel[at : b + 3] == channel[at]):
                bounces.append((a, b))
        inside: list[tuple[int, int]] = []
        state = channel.astype(bool)
        for value, probability in ((True, profile.stance_loss_probability),
                                   (False, profile.swing_contact_probability)):  # fmt: skip
            runs_of = _on_runs(state if value else ~state)
            for start, end in runs_of:
                if rng.random() >= probability:
                    continue
                length = int(rng.integers(lo, hi + 1))
                if end - start < length + 6:
                    continue
                first = int(rng.integers(start + 3, end - 3 - length + 1))
                inside.append((first, first + length))
        for a, b in bounces:
            if np.all(channel[a:b] == channel[a]):
                channel[a:b] = 1 - channel[a]
                counts.add("long_bounce", column, a, b - 1)
        for a, b in inside:
            if np.all(channel[max(0, a - 2) : b + 2] == channel[a]):
                kind = "stance_loss" if channel[a] == 1 else "swing_contact"
                channel[a:b] = 1 - channel[a]
                counts.add(kind, column, a, b - 1)
    return out


def slide_toes(
    contacts: npt.NDArray[np.bool_],
    rate_hz: float,
    profile: SimulationProfile,
    rng: np.random.Generator,
    counts: ContactArtefacts,
) -> npt.NDArray[np.bool_]:
    """Toes that stay "in contact" after toe off while the foot slides forward (shuffling)."""
    out = contacts.copy()
    for column in (1, 3):
        toe = out[:, column]
        offsets = np.flatnonzero(toe[:-1] & ~toe[1:]) + 1
        for first in offsets:
            if rng.random() >= profile.slide_probability:
                continue
            frames = max(1, round(float(rng.uniform(*profile.slide_s)) * rate_hz))
            stop = first + frames
            back_on = np.flatnonzero(toe[first:stop])  # never reach the next contact
            if back_on.size:
                stop = first + int(back_on[0]) - 1
            if stop > first:
                toe[first:stop] = True
                counts.slides += 1
    return out


def contact_artefacts(
    contacts: npt.NDArray[np.int8],
    profile: SimulationProfile,
    rng: np.random.Generator,
    counts: ContactArtefacts,
) -> npt.NDArray[np.int8]:
    """MVN's contact flicker: a bounce of 1-3 frames after a change, brief contacts in swing.

    A bounce follows the change (the heel loads and rebounds at heel strike; the toe re-touches
    after toe off), so the first sample of the new state is the event; a false contact is a
    short run of 1 inside a run of 0 that lasts more than three times its length.
    """
    out = contacts.copy()
    lo_f, hi_f = profile.contact_flicker_frames
    lo_c, hi_c = profile.false_contact_frames
    for column in range(4):
        channel = out[:, column]
        change = np.flatnonzero(np.diff(channel) != 0) + 1
        for at in change:
            if rng.random() >= profile.contact_flicker_probability:
                continue
            gap = int(rng.integers(1, 3))  # frames of the new state before the bounce
            length = int(rng.integers(lo_f, hi_f + 1))
            a, b = at + gap, at + gap + length
            if b + 2 < len(channel) and np.all(channel[at : b + 2] == channel[at]):
                channel[a:b] = 1 - channel[at]
                counts.flickers += 1
        starts = np.flatnonzero(np.diff(np.concatenate([[1], channel])) == -1)
        for start in starts:
            run = np.flatnonzero(channel[start:] != 0)
            end = start + (int(run[0]) if run.size else len(channel) - start)
            for _ in range(int(rng.poisson(profile.false_contacts_per_swing))):
                length = int(rng.integers(lo_c, hi_c + 1))
                if end - start < 4 * length + 6:
                    continue
                first = int(rng.integers(start + 3 + length, end - 3 - 2 * length))
                channel[first : first + length] = 1
                counts.false_contacts += 1
    return out


@dataclass
class XsensRecording:
    """What the suit records: frame times on the walker clock and the exported contacts."""

    start_ns: int
    clock_ppm: float
    rate_hz: float
    frame_times_ns: npt.NDArray[np.int64]
    contacts: npt.NDArray[np.int8]  # (n, 4): lh lt rh rt as exported (jitter, dropouts)
    dropouts: list[ContactDropout] = field(default_factory=list)
    artefacts: ContactArtefacts = field(default_factory=lambda: ContactArtefacts())

    @property
    def n_frames(self) -> int:
        return len(self.frame_times_ns)


def frame_times(
    start_ns: int, clock_ppm: float, rate_hz: float, end_ns: int
) -> npt.NDArray[np.int64]:
    """Walker-clock times of the normal frames recorded from `start_ns` until `end_ns`."""
    period_ns = NS_PER_S / (rate_hz * (1.0 + clock_ppm * 1e-6))
    count = math.floor((end_ns - start_ns) / period_ns) + 1 if end_ns >= start_ns else 0
    return start_ns + np.round(np.arange(count) * period_ns).astype(np.int64)


def jitter_transitions(
    states: npt.NDArray[np.bool_], rng: np.random.Generator
) -> npt.NDArray[np.bool_]:
    """Move every state change of a binary series by -1, 0 or +1 samples (detection jitter)."""
    n = len(states)
    edges = np.flatnonzero(np.diff(states.astype(np.int8))) + 1
    if len(edges) == 0:
        return states.copy()
    moved = np.clip(edges + rng.integers(-1, 2, len(edges)), 1, n - 1)
    if np.any(np.diff(moved) <= 0):
        # Two changes one sample apart must not swap or merge: keep those where they were.
        clash = np.zeros(len(edges), dtype=bool)
        bad = np.flatnonzero(np.diff(moved) <= 0)
        clash[bad] = True
        clash[bad + 1] = True
        moved = np.where(clash, edges, moved)
        if np.any(np.diff(moved) <= 0):
            moved = edges
    toggles = np.zeros(n, dtype=np.int64)
    toggles[moved] = 1
    flipped = (np.cumsum(toggles) % 2).astype(bool)
    return np.asarray(flipped ^ bool(states[0]), dtype=np.bool_)


def plan_recording(
    scenario: TrialScenario,
    rng: np.random.Generator,
    *,
    rate_hz: float,
    end_ns: int,
    dropout_probability: float = 0.1,
    extra_dropouts: int = 0,
    profile: SimulationProfile = DEFAULT,
    artefact_rng: np.random.Generator | None = None,
) -> XsensRecording:
    """Sample the true contacts at the suit's frame times, with detection jitter and dropouts.

    Args:
        scenario: the trial's truth.
        rng: the trial's Xsens random stream.
        rate_hz: the suit's nominal rate (60 Hz).
        end_ns: walker time when the recording stops (stop trigger, or the end of the trial).
        dropout_probability: chance of one 0.5-3 s foot-contact dropout (real exports show them).
        extra_dropouts: further dropouts injected by `--faults`.
        profile: the simulation profile (clinical: flicker, false contacts, sliding toes).
        artefact_rng: the profile's contact stream (unused by the default profile).

    Returns:
        The recording plan; its dropouts are to be written to truth.json.
    """
    end_ns = min(end_ns, scenario.end_ns)
    times = frame_times(scenario.xsens_start_ns, scenario.xsens_clock_ppm, rate_hz, end_ns)
    nearest = np.clip(np.searchsorted(scenario.t_ns, times, side="left"), 0, len(scenario.t_ns) - 1)
    previous = np.clip(nearest - 1, 0, len(scenario.t_ns) - 1)
    closer = np.abs(scenario.t_ns[previous] - times) < np.abs(scenario.t_ns[nearest] - times)
    index = np.where(closer, previous, nearest)
    true_contacts = scenario.contacts[index]
    artefacts = ContactArtefacts()
    if not profile.is_default and artefact_rng is not None:
        true_contacts = slide_toes(true_contacts, rate_hz, profile, artefact_rng, artefacts)
        true_contacts = patient_gait_artefacts(
            true_contacts, rate_hz, profile, artefact_rng, artefacts
        )
    contacts = np.column_stack(
        [jitter_transitions(true_contacts[:, j], rng) for j in range(4)]
    ).astype(np.int8)
    if not profile.is_default and artefact_rng is not None:
        contacts = contact_artefacts(contacts, profile, artefact_rng, artefacts)
        contacts = long_contact_errors(contacts, profile, artefact_rng, artefacts)
    recording = XsensRecording(
        start_ns=scenario.xsens_start_ns,
        clock_ppm=scenario.xsens_clock_ppm,
        rate_hz=rate_hz,
        frame_times_ns=times,
        contacts=contacts,
        artefacts=artefacts,
    )
    count = int(rng.random() < dropout_probability)
    for number in range(count + extra_dropouts):
        source = "default" if number < count else "faults"
        dropout = _draw_dropout(scenario, recording, rng, source)
        if dropout is not None:
            contacts[dropout.first_frame : dropout.last_frame + 1] = 0
            recording.dropouts.append(dropout)
    return recording


def _draw_dropout(
    scenario: TrialScenario, recording: XsensRecording, rng: np.random.Generator, source: str
) -> ContactDropout | None:
    n = recording.n_frames
    length = round(rng.uniform(0.5, 3.0) * recording.rate_hz)
    if n < length + 2:
        return None
    boundaries = [interval.start_ns for interval in scenario.intervals[1:]]
    across = bool(boundaries) and rng.random() < 0.5
    if across:
        boundary = int(boundaries[int(rng.integers(len(boundaries)))])
        centre = int(np.searchsorted(recording.frame_times_ns, boundary))
        first = centre - int(rng.integers(1, length))
    else:
        first = int(rng.integers(0, n - length))
    first = int(np.clip(first, 0, n - length))
    last = first + length - 1
    start_ns = int(recording.frame_times_ns[first])
    end_ns = int(recording.frame_times_ns[last])
    crosses = any(start_ns <= b <= end_ns for b in boundaries)
    return ContactDropout(first, last, start_ns, end_ns, crosses, source)


# -- kinematics ---------------------------------------------------------------------------


def _yaw_pitch_quaternion(yaw: FloatArray, pitch: FloatArray) -> FloatArray:
    """q = q_yaw(z) * q_pitch(y), as (w, x, y, z) rows."""
    cy, sy = np.cos(yaw / 2), np.sin(yaw / 2)
    cp, sp = np.cos(pitch / 2), np.sin(pitch / 2)
    return np.column_stack([cy * cp, -sy * sp, cy * sp, sy * cp])


def _segment_pitch(vector: FloatArray, yaw: FloatArray) -> FloatArray:
    """Rotation about the lateral axis that turns a hanging segment (-z) onto `vector`."""
    forward = vector[:, 0] * np.cos(yaw) + vector[:, 1] * np.sin(yaw)
    return np.arctan2(-forward, -vector[:, 2])


@dataclass(frozen=True)
class SegmentKinematics:
    """Per-frame kinematics of the 23 segments, each (n, 23, k)."""

    orientation: FloatArray  # k = 4 (w, x, y, z)
    position: FloatArray
    velocity: FloatArray
    acceleration: FloatArray
    angular_velocity: FloatArray
    angular_acceleration: FloatArray


def segment_kinematics(
    scenario: TrialScenario, times_ns: npt.NDArray[np.int64], origin_xy: FloatArray, rate_hz: float
) -> SegmentKinematics:
    """Segment poses from the scenario's pelvis and feet, the rest of the body attached.

    Positions are in the suit's world frame: the scenario's, shifted so that the pelvis starts at
    x = y = 0 (MVN resets its origin at the start). Derivatives are taken on the suit's own clock.
    """
    n = len(times_ns)
    t = times_ns.astype(np.float64)
    pose = body_pose(scenario, t)
    dims = BodyDimensions(scenario.subject.height_cm / 100.0)
    h = dims.height_m
    yaw = pose.pelvis_yaw
    # The suit's heading error (magnetic disturbance) turns every segment's orientation; the
    # positions stay where the body is.
    disturbance = (
        None
        if scenario.heading_disturbance is None
        else np.interp(t, scenario.t_ns.astype(np.float64), scenario.heading_disturbance)
    )
    forward = np.column_stack([np.cos(yaw), np.sin(yaw), np.zeros(n)])
    left = np.column_stack([-np.sin(yaw), np.cos(yaw), np.zeros(n)])
    up = np.array([0.0, 0.0, 1.0])
    shift = np.array([origin_xy[0], origin_xy[1], 0.0])
    pelvis = pose.pelvis - shift

    def body(fwd: float, lat: float, height: float) -> FloatArray:
        placed: FloatArray = pelvis + fwd * h * forward + lat * h * left + height * h * up
        return placed

    position = np.zeros((n, 23, 3))
    yaw_all = np.repeat(yaw[:, None], 23, axis=1)
    pitch_all = np.zeros((n, 23))
    trunk = {"Pelvis": 0.0, "L5": 0.05, "L3": 0.09, "T12": 0.13, "T8": 0.19, "Neck": 0.29}
    for name, height in trunk.items():
        position[:, _INDEX[name]] = body(0.0, 0.0, height)
    position[:, _INDEX["Head"]] = body(0.01, 0.0, 0.33)
    pitch_all[:, _INDEX["T8"]] = 0.12  # leaning onto the handles
    for side, sign in (("Right", -1.0), ("Left", 1.0)):
        position[:, _INDEX[f"{side}Shoulder"]] = body(0.0, sign * 0.02, 0.27)
        position[:, _INDEX[f"{side}UpperArm"]] = body(0.0, sign * 0.11, 0.27)
        position[:, _INDEX[f"{side}ForeArm"]] = body(0.04, sign * 0.13, 0.11)
        position[:, _INDEX[f"{side}Hand"]] = body(0.19, sign * 0.14, 0.07)
        pitch_all[:, _INDEX[f"{side}UpperArm"]] = -0.25
        pitch_all[:, _INDEX[f"{side}ForeArm"]] = -1.2
        pitch_all[:, _INDEX[f"{side}Hand"]] = -1.3
    for leg, side in ((0, "Left"), (1, "Right")):
        hip = pose.hips[leg] - shift
        knee = pose.knees[leg] - shift
        ankle = pose.ankles[leg] - shift
        foot_yaw = pose.foot_yaw[leg]
        foot_pitch = -pose.foot_pitch[leg]  # BodyPose: toes up positive; about +y: toes down
        toe = ankle + np.column_stack(
            [
                0.6 * dims.foot_length_m * np.cos(foot_yaw) * np.cos(foot_pitch),
                0.6 * dims.foot_length_m * np.sin(foot_yaw) * np.cos(foot_pitch),
                -dims.ankle_height_m * 0.7 - 0.6 * dims.foot_length_m * np.sin(foot_pitch),
            ]
        )
        position[:, _INDEX[f"{side}UpperLeg"]] = hip
        position[:, _INDEX[f"{side}LowerLeg"]] = knee
        position[:, _INDEX[f"{side}Foot"]] = ankle
        position[:, _INDEX[f"{side}Toe"]] = toe
        pitch_all[:, _INDEX[f"{side}UpperLeg"]] = _segment_pitch(knee - hip, yaw)
        pitch_all[:, _INDEX[f"{side}LowerLeg"]] = _segment_pitch(ankle - knee, yaw)
        for segment in (f"{side}Foot", f"{side}Toe"):
            yaw_all[:, _INDEX[segment]] = foot_yaw
        pitch_all[:, _INDEX[f"{side}Foot"]] = foot_pitch
    if disturbance is not None:
        yaw_all = yaw_all + disturbance[:, None]
    orientation = _yaw_pitch_quaternion(yaw_all.reshape(-1), pitch_all.reshape(-1)).reshape(
        n, 23, 4
    )
    own_clock_s = np.arange(n) / rate_hz
    velocity = _derivative(position, own_clock_s)
    acceleration = _derivative(velocity, own_clock_s)
    yaw_rate = _derivative(yaw_all, own_clock_s)
    pitch_rate = _derivative(pitch_all, own_clock_s)
    angular_velocity = np.stack(
        [-np.sin(yaw_all) * pitch_rate, np.cos(yaw_all) * pitch_rate, yaw_rate], axis=-1
    )
    angular_acceleration = _derivative(angular_velocity, own_clock_s)
    return SegmentKinematics(
        orientation=orientation,
        position=position,
        velocity=velocity,
        acceleration=acceleration,
        angular_velocity=angular_velocity,
        angular_acceleration=angular_acceleration,
    )


def _derivative(values: FloatArray, t_s: FloatArray) -> FloatArray:
    """Time derivative along axis 0 (second-order differences where there are enough samples)."""
    if len(t_s) < 2:
        return np.zeros_like(values)
    if len(t_s) < 3:
        return np.asarray(np.gradient(values, t_s, axis=0, edge_order=1), dtype=np.float64)
    return np.asarray(np.gradient(values, t_s, axis=0, edge_order=2), dtype=np.float64)


def _tpose_positions(height_m: float) -> FloatArray:
    """Segment origins in the T-pose (23, 3), pelvis at hip height."""
    h = height_m
    pelvis_z = 0.53 * h
    layout = {
        "Pelvis": (0.0, 0.0, 0.0),
        "L5": (0.0, 0.0, 0.05),
        "L3": (0.0, 0.0, 0.09),
        "T12": (0.0, 0.0, 0.13),
        "T8": (0.0, 0.0, 0.19),
        "Neck": (0.0, 0.0, 0.29),
        "Head": (0.0, 0.0, 0.33),
        "RightShoulder": (0.0, -0.02, 0.27),
        "RightUpperArm": (0.0, -0.11, 0.27),
        "RightForeArm": (0.0, -0.30, 0.27),
        "RightHand": (0.0, -0.45, 0.27),
        "LeftShoulder": (0.0, 0.02, 0.27),
        "LeftUpperArm": (0.0, 0.11, 0.27),
        "LeftForeArm": (0.0, 0.30, 0.27),
        "LeftHand": (0.0, 0.45, 0.27),
        "RightUpperLeg": (0.0, -0.055, 0.0),
        "RightLowerLeg": (0.0, -0.055, -0.245),
        "RightFoot": (0.0, -0.055, -0.491),
        "RightToe": (0.09, -0.055, -0.52),
        "LeftUpperLeg": (0.0, 0.055, 0.0),
        "LeftLowerLeg": (0.0, 0.055, -0.245),
        "LeftFoot": (0.0, 0.055, -0.491),
        "LeftToe": (0.09, 0.055, -0.52),
    }
    positions: FloatArray = np.array([layout[name] for name in SEGMENTS], dtype=np.float64) * h
    positions[:, 2] += pelvis_z
    return positions


# -- writing ------------------------------------------------------------------------------


@dataclass(frozen=True)
class MvnxInfo:
    """What was written: normal frames, bytes, and the truncation point if a fault cut it."""

    path: Path
    n_frames: int
    bytes_written: int
    truncated_at_byte: int | None = None
    truncated_in_frame: int | None = None


def _fmt(values: FloatArray) -> str:
    return " ".join(f"{value:.6f}" for value in values)


def _header(
    scenario: TrialScenario,
    *,
    label: str,
    rate_hz: float,
    configuration: str,
    rec_ms: int,
    tpose: FloatArray,
) -> str:
    stamp = dt.datetime.fromtimestamp(rec_ms / 1000.0, tz=dt.UTC)
    rec_date = stamp.strftime("%a %b %d %H:%M:%S.") + f"{rec_ms % 1000:03d}" + stamp.strftime(" %Y")
    lines = [
        '<?xml version="1.0" encoding="UTF-8" standalone="no"?>',
        '<mvnx version="4" xmlns="http://www.xsens.com/mvn/mvnx" '
        'xmlns:xsi="http://www.w3.org/2001/XMLSchema-instance" '
        'xsi:schemaLocation="http://www.xsens.com/mvn/mvnx '
        'http://www.xsens.com/mvn/mvnx/schema.xsd">',
        f'<mvn version="{MVN_VERSION}" build="{MVN_BUILD}"/>',
        f"<comment>walkit-data simulator: {label}</comment>",
        f'<subject label="{label}" torsoColor="#ea6852" frameRate="{rate_hz:g}" '
        f'segmentCount="{len(SEGMENTS)}" recDate="{rec_date}" recDateMSecsSinceEpoch="{rec_ms}" '
        f'originalFilename="{label}.mvn" configuration="{configuration}" '
        'userScenario="singleLevel" processingQuality="HD">',
        f"<comment>height {scenario.subject.height_cm:.1f} cm, "
        f"{scenario.spec.circuit} at {scenario.spec.speed_mps:g} m/s</comment>",
        "<segments>",
    ]
    points = _segment_points(tpose)
    for number, name in enumerate(SEGMENTS, start=1):
        lines.append(f'<segment label="{name}" id="{number}">')
        lines.append("<points>")
        for point_label, offset in points[name]:
            lines.append(f'<point label="{point_label}">')
            lines.append(f"<pos_b>{_fmt(offset)}</pos_b>")
            lines.append("</point>")
        lines.append("</points>")
        lines.append("</segment>")
    lines.append("</segments>")
    lines.append("<sensors>")
    lines.extend(f'<sensor label="{name}"/>' for name in SENSORS)
    lines.append("</sensors>")
    lines.append("<joints>")
    for joint, parent, child in JOINTS:
        lines.append(f'<joint label="{joint}">')
        lines.append(f"<connector1>{parent}/{joint}</connector1>")
        lines.append(f"<connector2>{child}/{joint}</connector2>")
        lines.append("</joint>")
    lines.append("</joints>")
    lines.append("<ergonomicJointAngles>")
    for index, (angle, parent, child) in enumerate(ERGONOMIC_JOINT_ANGLES):
        lines.append(
            f'<ergonomicJointAngle label="{angle}" index="{index}" '
            f'parentSegment="{parent}" childSegment="{child}"/>'
        )
    lines.append("</ergonomicJointAngles>")
    lines.append("<footContactDefinition>")
    for index, name in enumerate(MVNX_CONTACT_NAMES):
        lines.append(f'<contactDefinition label="{name}" index="{index}"/>')
    lines.append("</footContactDefinition>")
    lines.append(
        f'<frames segmentCount="{len(SEGMENTS)}" sensorCount="{len(SENSORS)}" '
        f'jointCount="{len(JOINTS)}">'
    )
    identity = _fmt(np.tile([1.0, 0.0, 0.0, 0.0], len(SEGMENTS)))
    flat = _fmt(tpose.reshape(-1))
    for kind in ("identity", "tpose", "tpose-isb"):
        lines.append(
            f'<frame time="0" index="" tc="{_timecode(rec_ms)}" ms="{rec_ms}" type="{kind}">'
        )
        lines.append(f"<orientation>{identity}</orientation>")
        lines.append(f"<position>{flat}</position>")
        lines.append("</frame>")
    return "\n".join(lines) + "\n"


def _segment_points(tpose: FloatArray) -> dict[str, list[tuple[str, FloatArray]]]:
    """Each segment's points (its origin and the joints it connects) in its own frame."""
    points: dict[str, list[tuple[str, FloatArray]]] = {
        name: [(f"p{name}Origin", np.zeros(3))] for name in SEGMENTS
    }
    for joint, parent, child in JOINTS:
        child_origin = tpose[_INDEX[child]]
        points[parent].append((joint, child_origin - tpose[_INDEX[parent]]))
        points[child].append((joint, np.zeros(3)))
    for side in ("Right", "Left"):
        foot = f"{side}Foot"
        toe = tpose[_INDEX[f"{side}Toe"]] - tpose[_INDEX[foot]]
        points[foot].append((f"p{side}HeelFoot", np.array([-0.06, 0.0, toe[2]])))
        points[f"{side}Toe"].append((f"p{side}ToeTip", np.array([0.07, 0.0, 0.0])))
    return points


def _timecode(ms: int) -> str:
    seconds, millis = divmod(int(ms), 1000)
    minutes, secs = divmod(seconds, 60)
    hours, mins = divmod(minutes, 60)
    return f"{hours % 24:02d}:{mins:02d}:{secs:02d}:{millis:03d}"


def write_mvnx(
    path: Path,
    scenario: TrialScenario,
    recording: XsensRecording,
    *,
    label: str,
    configuration: str = "FullBody",
    truncate_fraction: float | None = None,
    chunk_frames: int = 240,
) -> MvnxInfo:
    """Write the MVNX export of one trial as a text stream (no DOM in memory).

    Args:
        path: the file to write (the caller makes it atomic, e.g. inside a temporary trial folder).
        scenario: the trial's truth (body motion).
        recording: the recording plan (frame times, exported contacts).
        label: subject label and original file name stem, e.g. "S01-T03".
        configuration: the suit configuration attribute (FullBody as WALKit records).
        truncate_fraction: a `--faults` truncation: cut the file inside the normal frame at this
            fraction of the recording (mid-frame, no closing tags), as an interrupted export.
        chunk_frames: frames formatted per write.

    Returns:
        What was written.

    Raises:
        MvnxWriterError: the file cannot be written.
    """
    n = recording.n_frames
    origin_xy = scenario.pelvis_xyz[0, :2].astype(np.float64)
    dims = BodyDimensions(scenario.subject.height_cm / 100.0)
    rec_date_ns = (
        recording.start_ns if scenario.mvn_rec_date_ns is None else scenario.mvn_rec_date_ns
    )
    rec_ms = int(rec_date_ns // 1_000_000)
    rate = recording.rate_hz
    clock = _FrameClock(
        own_ms=np.floor(np.arange(n) * 1000.0 / rate + 1e-9).astype(np.int64), rec_ms=rec_ms
    )
    cut_frame = None
    if truncate_fraction is not None and n > 2:
        cut_frame = int(np.clip(round(truncate_fraction * n), 1, n - 1))
    try:
        with path.open("w", encoding="utf-8", newline="\n") as handle:
            written = _write(
                handle,
                _header(
                    scenario,
                    label=label,
                    rate_hz=rate,
                    configuration=configuration,
                    rec_ms=rec_ms,
                    tpose=_tpose_positions(dims.height_m),
                ),
            )
            for first in range(0, n, chunk_frames):
                last = min(n, first + chunk_frames)
                text, cut = _chunk_text(
                    scenario, recording, (first, last), origin_xy, clock, cut_frame
                )
                written += _write(handle, text)
                if cut:
                    return MvnxInfo(path, n, written, written, cut_frame)
            written += _write(handle, '</frames>\n</subject>\n<securityCode code="0"/>\n</mvnx>\n')
    except OSError as exc:
        raise MvnxWriterError(f"cannot write MVNX: {exc.strerror}", path=path) from exc
    return MvnxInfo(path, n, written)


_SEGMENT_VALUES = 23 * (4 + 3 * 5)
_FRAME_FORMAT = (
    '<frame time="%d" index="%d" tc="%s" ms="%d" type="normal">\n'
    + "".join(
        f"<{channel}>"
        + " ".join([_PRECISION[channel]] * (23 * (4 if channel == "orientation" else 3)))
        + f"</{channel}>\n"
        for channel in _CHANNELS
    )
    + "<footContacts>%d %d %d %d</footContacts>\n</frame>\n"
)


@dataclass(frozen=True)
class _FrameClock:
    own_ms: npt.NDArray[np.int64]  # each normal frame's time on the suit's clock (ms)
    rec_ms: int  # recDateMSecsSinceEpoch


def _chunk_text(
    scenario: TrialScenario,
    recording: XsensRecording,
    frames: tuple[int, int],
    origin_xy: FloatArray,
    clock: _FrameClock,
    cut_frame: int | None,
) -> tuple[str, bool]:
    """The text of normal frames first..last (exclusive); cut mid-frame at `cut_frame`."""
    first, last = frames
    n = recording.n_frames
    block = recording.frame_times_ns[first:last]
    lo, hi = max(first - _PAD, 0), min(last + _PAD, n)
    kin = segment_kinematics(
        scenario, recording.frame_times_ns[lo:hi], origin_xy, recording.rate_hz
    )
    take = slice(first - lo, first - lo + len(block))
    values = np.concatenate(
        [
            kin.orientation[take].reshape(len(block), -1),
            kin.position[take].reshape(len(block), -1),
            kin.velocity[take].reshape(len(block), -1),
            kin.acceleration[take].reshape(len(block), -1),
            kin.angular_velocity[take].reshape(len(block), -1),
            kin.angular_acceleration[take].reshape(len(block), -1),
        ],
        axis=1,
    )
    assert values.shape[1] == _SEGMENT_VALUES
    rows = values.tolist()
    contacts = recording.contacts[first:last].tolist()
    parts = []
    for j, row in enumerate(rows):
        k = first + j
        ms = int(clock.own_ms[k])
        text = _FRAME_FORMAT % (
            ms,
            k,
            _timecode(clock.rec_ms + ms),
            clock.rec_ms + ms,
            *row,
            *contacts[j],
        )
        if cut_frame is not None and k == cut_frame:
            parts.append(text[: len(text) // 2])
            return "".join(parts), True
        parts.append(text)
    return "".join(parts), False


def _write(handle: TextIO, text: str) -> int:
    handle.write(text)
    return len(text)
