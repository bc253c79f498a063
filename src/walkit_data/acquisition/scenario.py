"""The truth of one simulated trial: what the walker and the person did, sampled finely.

The planner and the human model (acquisition.planner, acquisition.gait, acquisition.recorders)
produce a `TrialScenario`; the sensor models and writers (acquisition.camera, acquisition.mvnx,
acquisition.bag) only sample it. truth.json is written from it.
"""

from __future__ import annotations

from dataclasses import dataclass, field

import numpy as np
import numpy.typing as npt

from walkit_data.protocols import TrialSpec

FloatArray = npt.NDArray[np.float64]
IntArray = npt.NDArray[np.int64]
BoolArray = npt.NDArray[np.bool_]

SCENARIO_RATE_HZ = 240.0  # a multiple of the camera (30 Hz) and Xsens (60 Hz) rates


@dataclass(frozen=True)
class SubjectProfile:
    """One simulated participant (a row of subjects.csv plus gait parameters)."""

    subject: str
    gender: str
    age: int
    height_cm: float
    mass_kg: float
    step_length_scale: float  # between-subject variability of step length
    cadence_scale: float  # between-subject variability of cadence
    reaction_s: float  # mean response to the walker starting / turning (0.2-0.8 s)
    # Added by acquisition.gait (defaults keep older constructors valid):
    step_width_m: float = 0.10  # lateral distance between the feet's centres
    swing_height_m: float = 0.07  # peak height of the swing foot's centre (5-10 cm)
    step_time_cv: float = 0.025  # step-to-step variability (coefficient of variation)
    toe_out_deg: float = 6.0  # each foot's yaw outwards from the walking direction
    handle_distance_m: float = 0.50  # pelvis behind the walker's wheel axle, standing


@dataclass(frozen=True)
class Interval:
    """A true action interval on the walker clock."""

    label: int
    start_ns: int
    end_ns: int


@dataclass(frozen=True)
class GaitEvent:
    """A true heel strike (HS) or toe off (TO) of one foot."""

    foot: str  # "L" | "R"
    event: str  # "HS" | "TO"
    t_ns: int


@dataclass(frozen=True)
class JoyPress:
    """One button press of the joystick operator (a transition mark)."""

    t_ns: int
    button: int
    kind: str  # "normal" | "early" | "double"
    transition: int = -1  # which of the 4 transitions (0..3) the operator meant; -1 unknown


@dataclass(frozen=True)
class VelEvent:
    """A change of the velocity reference, i.e. a VEL label transition."""

    t_ns: int
    label: int


@dataclass
class TrialScenario:
    """Everything that happened in one trial, sampled at SCENARIO_RATE_HZ on the walker clock.

    World frame: x forward at the start, y to the left, z up (metres). Heading is yaw (rad, CCW).
    Arrays have one row per sample of `t_ns`.
    """

    spec: TrialSpec
    subject: SubjectProfile
    t_ns: IntArray  # walker clock (ROS time), int64 ns
    # walker
    walker_xy: FloatArray  # (N, 2)
    walker_heading: FloatArray  # (N,)
    walker_distance: FloatArray  # (N,) odometer: path length travelled (m)
    v_ref: FloatArray  # automatic-trajectory reference (m/s)
    w_ref: FloatArray  # (rad/s), right turns negative
    v_meas: FloatArray  # PID-lagged measured velocity (encoders)
    w_meas: FloatArray
    wheel_left: FloatArray  # reference wheel velocities, eq. 3.1
    wheel_right: FloatArray
    # person
    pelvis_xyz: FloatArray  # (N, 3) world
    pelvis_yaw: FloatArray  # (N,)
    left_foot: FloatArray  # (N, 4): x, y, z, yaw (world)
    right_foot: FloatArray  # (N, 4)
    contacts: BoolArray  # (N, 4): lh, lt, rh, rt (true contact state)
    # events
    intervals: list[Interval]  # STOP, WALK, TR|TL, WALK, STOP: contiguous, start_ns..end_ns
    gait_events: list[GaitEvent]  # every HS and TO, in time order
    joy_presses: list[JoyPress]  # in time order; a missed transition has none, a double two
    vel_events: list[VelEvent]  # the 4 reference label changes, at the first new-label sample
    trigger_start_ns: int
    trigger_stop_ns: int | None
    # Xsens frame k is at xsens_start_ns + k / (rate (1 + ppm 1e-6)) s on the walker clock
    xsens_start_ns: int
    xsens_clock_ppm: float
    # camera conditions
    lighting: str
    depth_corrupted: bool
    faults: list[dict[str, object]] = field(default_factory=list)
    # The MVN PC's clock when the recording started (recDateMSecsSinceEpoch); None: the walker's.
    mvn_rec_date_ns: int | None = None
    profile: str = "default"  # the simulation profile (acquisition.profiles)
    # Magnetic disturbance of the suit's heading (rad, per sample), None: none (default profile).
    heading_disturbance: FloatArray | None = None

    @property
    def start_ns(self) -> int:
        return int(self.t_ns[0])

    @property
    def end_ns(self) -> int:
        return int(self.t_ns[-1])

    def sample_index(self, t_ns: IntArray | int) -> IntArray:
        """Index of the scenario sample at or just before each time (clipped to the range)."""
        index = np.searchsorted(self.t_ns, np.asarray(t_ns, dtype=np.int64), side="right") - 1
        return np.clip(index, 0, len(self.t_ns) - 1).astype(np.int64)
