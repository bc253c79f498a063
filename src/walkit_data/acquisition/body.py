"""Body geometry shared by the camera and the Xsens model: leg lengths, knees, body poses."""

from __future__ import annotations

from dataclasses import dataclass

import numpy as np

from walkit_data.acquisition.scenario import FloatArray, TrialScenario


@dataclass(frozen=True)
class BodyDimensions:
    """Segment lengths of one participant (Winter's anthropometric ratios of the height)."""

    height_m: float

    @property
    def thigh_m(self) -> float:
        return 0.245 * self.height_m

    @property
    def shank_m(self) -> float:
        return 0.246 * self.height_m

    @property
    def ankle_height_m(self) -> float:
        return 0.039 * self.height_m

    @property
    def hip_half_width_m(self) -> float:
        return 0.055 * self.height_m

    @property
    def foot_length_m(self) -> float:
        return 0.152 * self.height_m


@dataclass(frozen=True)
class BodyPose:
    """The lower body at a set of times (world frame, metres); one row per time."""

    pelvis: FloatArray  # (n, 3)
    pelvis_yaw: FloatArray  # (n,)
    hips: tuple[FloatArray, FloatArray]  # left, right (n, 3)
    knees: tuple[FloatArray, FloatArray]
    ankles: tuple[FloatArray, FloatArray]
    foot_yaw: tuple[FloatArray, FloatArray]
    foot_pitch: tuple[FloatArray, FloatArray]  # rad, positive = toes up
    foot_lift: tuple[FloatArray, FloatArray]  # sole height above the floor (m)


def interpolate_columns(
    t_ns: FloatArray, source_t_ns: FloatArray, values: FloatArray
) -> FloatArray:
    """Linear interpolation of every column of `values` (rows at `source_t_ns`) at `t_ns`."""
    if values.ndim == 1:
        return np.interp(t_ns, source_t_ns, values)
    return np.column_stack(
        [np.interp(t_ns, source_t_ns, values[:, j]) for j in range(values.shape[1])]
    )


def knee_positions(
    hip: FloatArray, ankle: FloatArray, forward: FloatArray, thigh: float, shank: float
) -> FloatArray:
    """Two-link inverse kinematics: the knee bends forward in the plane of hip, ankle, forward.

    Args:
        hip: (n, 3) hip joint centres.
        ankle: (n, 3) ankle joint centres.
        forward: (n, 3) unit forward direction of the person.
        thigh: thigh length (m).
        shank: shank length (m).

    Returns:
        (n, 3) knee positions; a leg longer than the hip-ankle distance allows stays straight.
    """
    axis = ankle - hip
    distance = np.maximum(np.linalg.norm(axis, axis=1), 1e-6)
    unit = axis / distance[:, None]
    bend = forward - np.sum(forward * unit, axis=1)[:, None] * unit
    bend /= np.maximum(np.linalg.norm(bend, axis=1), 1e-9)[:, None]
    reach = np.minimum(distance, thigh + shank - 1e-6)
    along = (thigh**2 - shank**2 + reach**2) / (2 * reach)
    height = np.sqrt(np.maximum(thigh**2 - along**2, 0.0))
    knee: FloatArray = hip + along[:, None] * unit + height[:, None] * bend
    return knee


def body_pose(scenario: TrialScenario, t_ns: FloatArray) -> BodyPose:
    """The lower body of the scenario's person at walker times `t_ns` (interpolated).

    The scenario's foot arrays are (x, y, z, yaw); (x, y) is taken as the ankle above the heel
    and z - min(z) over the trial as the lift of the sole, so either convention of z works.
    """
    dims = BodyDimensions(scenario.subject.height_cm / 100.0)
    source_t = scenario.t_ns.astype(np.float64)
    pelvis = interpolate_columns(t_ns, source_t, scenario.pelvis_xyz)
    yaw = np.interp(t_ns, source_t, scenario.pelvis_yaw)
    forward = np.column_stack([np.cos(yaw), np.sin(yaw), np.zeros_like(yaw)])
    left = np.column_stack([-np.sin(yaw), np.cos(yaw), np.zeros_like(yaw)])
    hips = []
    knees = []
    ankles = []
    yaws = []
    pitches = []
    lifts = []
    for sign, foot in ((1.0, scenario.left_foot), (-1.0, scenario.right_foot)):
        sampled = interpolate_columns(t_ns, source_t, foot)
        lift = np.maximum(sampled[:, 2] - float(np.min(foot[:, 2])), 0.0)
        ankle = np.column_stack([sampled[:, 0], sampled[:, 1], lift + dims.ankle_height_m])
        hip = pelvis + sign * dims.hip_half_width_m * left
        # Rising foot: toes down after toe off; falling foot: toes up before heel strike.
        rate = np.gradient(foot[:, 2], source_t * 1e-9) if len(source_t) > 1 else foot[:, 2] * 0
        climb = np.interp(t_ns, source_t, rate)
        pitch = np.clip(-1.2 * climb, -0.45, 0.35) * (lift > 0.004)
        hips.append(hip)
        knees.append(knee_positions(hip, ankle, forward, dims.thigh_m, dims.shank_m))
        ankles.append(ankle)
        yaws.append(sampled[:, 3])
        pitches.append(pitch)
        lifts.append(lift)
    return BodyPose(
        pelvis=pelvis,
        pelvis_yaw=yaw,
        hips=(hips[0], hips[1]),
        knees=(knees[0], knees[1]),
        ankles=(ankles[0], ankles[1]),
        foot_yaw=(yaws[0], yaws[1]),
        foot_pitch=(pitches[0], pitches[1]),
        foot_lift=(lifts[0], lifts[1]),
    )
