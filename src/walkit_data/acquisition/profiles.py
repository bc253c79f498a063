"""Simulation profiles: who walks behind the walker and how the suit sees it (`--profile`).

`default` is the healthy-adult simulation the labels were built on (its values are the gait and
recorder models' constants, and its output is byte for byte what it was before profiles
existed). `clinical` is the hard case: the walker's users are patients and the suit is worn
beside a steel frame and two motors. Every figure of `CLINICAL` is listed, with its source, in
the README's simulator table.

Seeds: the clinical effects draw from streams of their own,
`SeedSequence(entropy=seed, spawn_key=(6, subject, trial))`, so that the default profile's
streams are used exactly as before.
"""

from __future__ import annotations

import re
import zlib
from dataclasses import dataclass

import numpy as np

from walkit_data.errors import WalkitError


class ProfileError(WalkitError):
    """An unknown simulation profile."""


Range = tuple[float, float]


@dataclass(frozen=True)
class SimulationProfile:
    """Parameters of one simulation profile (see the module docstring and the README table).

    Gait: step length = `step_length_per_height` x height x (speed / 1.3)^`speed_exponent`;
    the walker's reference speed is the schedule's times `speed_factor`.
    """

    name: str
    # -- gait --------------------------------------------------------------------------------
    age_years: tuple[int, int] = (20, 36)  # drawn uniformly, upper bound excluded
    speed_factor: float = 1.0  # walker speed = schedule speed x this
    step_length_per_height: float = 0.41
    step_length_speed_exponent: float = 0.7
    step_time_range_s: Range = (0.42, 1.15)
    step_time_cv: Range = (0.015, 0.035)  # per subject, step-to-step coefficient of variation
    step_asymmetry: Range = (1.0, 1.0)  # per subject: slower leg's step time / the other's
    # per subject: each double support as a share of its step = the share of walking time in
    # double support; stance = (1 + this) / 2 of the gait cycle (default 0.20: stance 0.60)
    double_support: Range = (0.20, 0.20)
    swing_height_m: Range = (0.05, 0.09)  # per subject, peak lift of the swing foot's centre
    swing_height_clip_m: Range = (0.05, 0.10)  # per trial
    hesitation_probability: float = 0.0  # per trial: a stop before or inside the turn
    hesitation_s: Range = (0.5, 2.0)
    step_back_probability: float = 0.0  # per trial: a step back while standing before the walk
    step_back_m: Range = (0.08, 0.15)
    # -- Xsens foot contacts -----------------------------------------------------------------
    contact_flicker_probability: float = 0.0  # per contact change: a bounce after it
    contact_flicker_frames: tuple[int, int] = (1, 3)
    false_contacts_per_swing: float = 0.0  # mean number of brief false contacts in a swing
    false_contact_frames: tuple[int, int] = (1, 3)
    slide_probability: float = 0.0  # per toe off: the toe stays "in contact" as the foot slides
    slide_s: Range = (0.05, 0.15)
    # Artefacts that outlast the labeller's 4-sample debounce (mvnx.patient_artefacts):
    long_error_frames: tuple[int, int] = (4, 12)  # length of the long contact errors below
    long_bounce_probability: float = 0.0  # per contact change: a long bounce after it
    stance_loss_probability: float = 0.0  # per contact run and channel: a long loss inside it
    swing_contact_probability: float = 0.0  # per no-contact run and channel: a long false one
    shuffle_probability: float = 0.0  # per step: the heel stays down through the swing
    toe_only_probability: float = 0.0  # per step: the heel never lands, the toe strikes
    drag_probability: float = 0.0  # per toe off: the toe drags through part of the swing
    drag_share: Range = (0.4, 1.0)  # of the swing that the toe drags
    lean_hold_probability: float = 0.0  # per heel-off: the heel reads on while the user leans
    lean_hold_s: Range = (0.07, 0.25)
    # -- magnetic disturbance of the heading (the walker's motors) -----------------------------
    yaw_drift_deg_per_min: Range = (0.0, 0.0)  # |slow drift| per trial, random sign
    yaw_steps_per_min: float = 0.0
    yaw_step_deg: Range = (2.0, 6.0)  # |step|, random sign
    yaw_step_s: Range = (0.1, 0.25)  # duration of a step
    # -- recorders ---------------------------------------------------------------------------
    joy_delay_mean_s: float = 0.300
    joy_delay_sd_s: float = 0.100
    load_time_constant_factor: Range = (1.0, 1.0)  # per trial: PID lag x this (user's load)

    @property
    def is_default(self) -> bool:
        return self == DEFAULT


DEFAULT = SimulationProfile(name="default")

CLINICAL = SimulationProfile(
    name="clinical",
    age_years=(65, 91),
    speed_factor=0.6,
    step_length_per_height=0.35,
    step_length_speed_exponent=0.5,
    step_time_range_s=(0.45, 1.6),
    step_time_cv=(0.05, 0.10),
    step_asymmetry=(1.05, 1.25),
    double_support=(0.28, 0.36),
    swing_height_m=(0.012, 0.03),
    swing_height_clip_m=(0.01, 0.04),
    hesitation_probability=0.5,
    hesitation_s=(0.5, 2.0),
    step_back_probability=0.25,
    step_back_m=(0.08, 0.15),
    contact_flicker_probability=0.35,
    contact_flicker_frames=(1, 3),
    false_contacts_per_swing=0.15,
    false_contact_frames=(1, 3),
    slide_probability=0.15,
    slide_s=(0.05, 0.15),
    long_error_frames=(4, 12),
    long_bounce_probability=0.05,
    stance_loss_probability=0.04,
    swing_contact_probability=0.04,
    shuffle_probability=0.08,
    toe_only_probability=0.06,
    drag_probability=0.06,
    drag_share=(0.4, 1.0),
    lean_hold_probability=0.12,
    lean_hold_s=(0.07, 0.25),
    yaw_drift_deg_per_min=(2.0, 10.0),
    yaw_steps_per_min=4.0,
    yaw_step_deg=(2.0, 6.0),
    yaw_step_s=(0.1, 0.25),
    joy_delay_mean_s=0.40,
    joy_delay_sd_s=0.20,
    load_time_constant_factor=(1.0, 3.0),
)

PROFILES: dict[str, SimulationProfile] = {p.name: p for p in (DEFAULT, CLINICAL)}


def get_profile(name: str) -> SimulationProfile:
    """The profile called `name`.

    Raises:
        ProfileError: no such profile.
    """
    try:
        return PROFILES[name]
    except KeyError:
        known = ", ".join(PROFILES)
        raise ProfileError(f"unknown simulation profile {name!r} (known: {known})") from None


def profile_streams(seed: int, subject: str, trial: str) -> list[np.random.Generator]:
    """The clinical effects' streams of one trial: gait, contacts, heading, recorders.

    Args:
        seed: the acquisition seed.
        subject: subject id ("S03").
        trial: trial id ("T07").

    Returns:
        Four generators, independent of every default-profile stream.
    """
    sequence = np.random.SeedSequence(entropy=seed, spawn_key=(6, _number(subject), _number(trial)))
    return [np.random.default_rng(child) for child in sequence.spawn(4)]


def _number(name: str) -> int:
    match = re.fullmatch(r"[A-Za-z]*0*(\d+)", name)
    return int(match.group(1)) if match else zlib.crc32(name.encode("utf-8"))
