"""The gait model's parameters: its constants, the step laws, the participants (`draw_subjects`)
and each trial's draws (`draw_trial_gait`, with the clinical profile's effects)."""

from __future__ import annotations

import math
import zlib
from dataclasses import dataclass, replace

import numpy as np
import numpy.typing as npt

from walkit_data.acquisition.profiles import DEFAULT, SimulationProfile
from walkit_data.acquisition.scenario import SubjectProfile
from walkit_data.contracts import subject_id
from walkit_data.errors import WalkitError

FloatArray = npt.NDArray[np.float64]
BoolArray = npt.NDArray[np.bool_]

SELF_SELECTED_SPEED_MPS = 1.3
SPEED_FLOOR_MPS = 0.15  # steps at start and stop are timed as if at least this fast

# Event timing as fractions of the step (HS to the other foot's HS), see the module docstring.
DOUBLE_SUPPORT = 0.20  # of a step = 10 % of the stride
FOOT_FLAT = 0.14
HEEL_OFF_BEFORE_HS = 0.22  # heel rises this much of a step before the other foot's HS
FIRST_TOE_OFF = 0.25  # gait initiation: heel-off to toe-off of the first swing foot

HEEL_LIFT_AT_TOE_OFF_M = 0.03  # height of the foot's centre as it rolls over the toe
HEEL_STRIKE_HEIGHT_M = 0.015  # height of the foot's centre at heel strike (toe still up)
PELVIS_HEIGHT_PER_HEIGHT = 0.53
PELVIS_BOB_M = 0.012
PELVIS_SWAY_M = 0.02
PELVIS_YAW_SWING_RAD = math.radians(3.0)

TURN_RAMP_FRACTION = 0.5  # the person's yaw rate builds up in half a step

FOLLOW_LAG_S = 0.10  # steady lag of the pelvis behind the walker's motion (arm compliance)


class GaitError(WalkitError):
    """The gait model cannot walk the planned trajectory."""


@dataclass(frozen=True)
class TrialGait:
    """Per-trial draws of the gait model (trial-to-trial variability)."""

    first_foot: str  # "L" | "R": the foot that steps first
    response_start_s: float  # walker motion onset -> first heel-off
    response_turn_s: float  # walker turning onset -> earliest turn heel strike
    response_turn_end_s: float  # walker straightening onset -> earliest end heel strike
    step_length_scale: float  # subject scale x trial scale
    step_time_cv: float
    swing_height_m: float
    step_width_m: float
    toe_out_rad: float
    handle_distance_m: float
    catch_up_s: float  # time constant in which the pelvis closes the gap after starting
    # Profile effects (the default profile has none):
    asymmetry: float = 1.0  # slower leg's step time / the other's
    slow_foot: str = "L"
    # ("before" | "inside" the turn, position 0-1 within its span, duration s), or None
    hesitation: tuple[str, float, float] | None = None
    hold_start_s: float = 0.0  # set by the scenario builder: when the walker is held (plan s)
    hold_delay_s: float = 0.0  # how much a hold before the turn's end delays the walker's turn
    step_back_m: float = 0.0
    step_back_lead_s: float = 0.0  # the step back starts this long before the walker moves
    double_support: float = DOUBLE_SUPPORT  # of a step; the subject's own in a clinical trial


def step_length_m(
    speed_mps: FloatArray | float,
    height_cm: float,
    scale: float = 1.0,
    profile: SimulationProfile = DEFAULT,
) -> FloatArray:
    """Step length for a walking speed and body height.

    Args:
        speed_mps: walking speed(s), m/s.
        height_cm: body height.
        scale: the subject's (and trial's) step-length scale.
        profile: the simulation profile (step length per height, speed exponent).

    Returns:
        Step length(s) in m.
    """
    speed = np.maximum(np.asarray(speed_mps, dtype=np.float64), 1e-6)
    return (
        profile.step_length_per_height
        * height_cm
        / 100.0
        * scale
        * (speed / SELF_SELECTED_SPEED_MPS) ** profile.step_length_speed_exponent
    )


def step_time_s(
    speed_mps: FloatArray | float,
    height_cm: float,
    scale: float = 1.0,
    profile: SimulationProfile = DEFAULT,
) -> FloatArray:
    """Step time (HS to the other foot's HS) = step length / speed, within a human range.

    Args:
        speed_mps: walking speed(s), m/s.
        height_cm: body height.
        scale: the step-length scale.
        profile: the simulation profile.

    Returns:
        Step time(s) in s.
    """
    speed = np.maximum(np.asarray(speed_mps, dtype=np.float64), 1e-6)
    return np.clip(
        step_length_m(speed, height_cm, scale, profile) / speed, *profile.step_time_range_s
    )


def draw_subjects(n: int, seed: int, profile: SimulationProfile = DEFAULT) -> list[SubjectProfile]:
    """Draw `n` participants of a profile; subject i is the same whatever `n` is.

    Args:
        n: number of subjects (S01..Snn).
        seed: the acquisition seed.
        profile: healthy adults (default) or patients (clinical: older, more variable steps,
            lower swing).

    Returns:
        The profiles, in subject order.

    Raises:
        GaitError: n is not positive.
    """
    if n <= 0:
        raise GaitError(f"number of subjects must be positive, got {n}")
    subjects = []
    for number in range(1, n + 1):
        rng = np.random.default_rng(np.random.SeedSequence(entropy=seed, spawn_key=(1, number)))
        gender = "F" if rng.random() < 0.5 else "M"
        mean_height, sd_height = (164.0, 6.5) if gender == "F" else (177.0, 7.0)
        height = float(np.clip(rng.normal(mean_height, sd_height), 150.0, 200.0))
        bmi = float(np.clip(rng.normal(23.0, 2.5), 18.5, 30.0))
        step_scale = float(np.clip(rng.normal(1.0, 0.05), 0.88, 1.12))
        subjects.append(
            SubjectProfile(
                subject=subject_id(number),
                gender=gender,
                age=int(rng.integers(*profile.age_years)),
                height_cm=round(height, 1),
                mass_kg=round(bmi * (height / 100.0) ** 2, 1),
                step_length_scale=step_scale,
                # The walker imposes the speed, so cadence follows step length.
                cadence_scale=1.0 / step_scale,
                reaction_s=float(rng.uniform(0.3, 0.7)),
                step_width_m=float(rng.uniform(0.08, 0.14)),
                swing_height_m=float(rng.uniform(*profile.swing_height_m)),
                step_time_cv=float(rng.uniform(*profile.step_time_cv)),
                toe_out_deg=float(rng.uniform(3.0, 10.0)),
                handle_distance_m=float(np.clip(0.29 * height / 100.0, 0.44, 0.58)),
            )
        )
    return subjects


def draw_trial_gait(
    subject: SubjectProfile,
    rng: np.random.Generator,
    profile: SimulationProfile = DEFAULT,
    profile_rng: np.random.Generator | None = None,
) -> TrialGait:
    """Draw one trial's gait parameters around the subject's.

    Args:
        subject: the participant.
        rng: the trial's gait stream.
        profile: the simulation profile.
        profile_rng: the profile's own gait stream (clinical draws; unused by the default).

    Returns:
        The trial's parameters (responses within 0.2-0.8 s).
    """

    def response() -> float:
        return float(np.clip(subject.reaction_s + rng.normal(0.0, 0.1), 0.2, 0.8))

    gait = TrialGait(
        first_foot="L" if rng.random() < 0.5 else "R",
        response_start_s=response(),
        response_turn_s=response(),
        response_turn_end_s=response(),
        step_length_scale=subject.step_length_scale
        * float(np.clip(rng.normal(1.0, 0.03), 0.92, 1.08)),
        step_time_cv=subject.step_time_cv,
        swing_height_m=float(
            np.clip(subject.swing_height_m * rng.normal(1.0, 0.08), *profile.swing_height_clip_m)
        ),
        step_width_m=float(np.clip(subject.step_width_m * rng.normal(1.0, 0.08), 0.06, 0.18)),
        toe_out_rad=math.radians(subject.toe_out_deg + rng.normal(0.0, 1.0)),
        handle_distance_m=subject.handle_distance_m + float(rng.normal(0.0, 0.01)),
        catch_up_s=float(rng.uniform(0.5, 0.9)),
    )
    if profile.is_default or profile_rng is None:
        return gait
    return _clinical_draws(gait, subject, profile, profile_rng)


def _clinical_draws(
    gait: TrialGait, subject: SubjectProfile, profile: SimulationProfile, rng: np.random.Generator
) -> TrialGait:
    """The profile's per-trial effects: asymmetry, hesitation, a step back."""
    # The asymmetry and the slower leg belong to the subject: the same in all their trials.
    subject_rng = np.random.default_rng(
        np.random.SeedSequence(entropy=zlib.crc32(repr(subject).encode()), spawn_key=(7,))
    )
    asymmetry = float(subject_rng.uniform(*profile.step_asymmetry))
    slow_foot = "L" if subject_rng.random() < 0.5 else "R"
    double_support = float(subject_rng.uniform(*profile.double_support))
    hesitation = None
    if rng.random() < profile.hesitation_probability:
        where = "before" if rng.random() < 0.5 else "inside"
        hesitation = (
            where,
            float(rng.uniform(0.0, 1.0)),
            float(rng.uniform(*profile.hesitation_s)),
        )
    step_back = (
        float(rng.uniform(*profile.step_back_m))
        if rng.random() < profile.step_back_probability
        else 0.0
    )
    return replace(
        gait,
        asymmetry=asymmetry,
        slow_foot=slow_foot,
        hesitation=hesitation,
        step_back_m=step_back,
        step_back_lead_s=float(rng.uniform(2.5, 5.0)),
        double_support=double_support,
    )
