"""The walker's label recorders: the joystick operator (JOY), the velocity reference (VEL), trigger.

JOY. An operator watches the feet and presses a button at each of the trial's four transitions
(walk, turn, walk, stop), a reaction delay after the visible foot movement: normal, mean 300 ms,
sd 100 ms, truncated below at 120 ms (redrawn, not clipped, so no delay piles up at the bound).
Sometimes (5 %) the movement is not clear and the operator presses when the walker reaches the
circuit's transition point instead (the walker's reference change, which comes earlier); sometimes
(2 %) a press bounces into a second one 80-250 ms later; and now and then (1 %) a transition
is not marked at all. The rates are independent per transition.

VEL. The automatic trajectory mode's reference gives the VEL labels: v = 0 STOP, v > 0 with |w|
small WALK, w < 0 TR, w > 0 TL. They change at the reference changes, i.e. before the walker's
actual motion (the PID lag) and before the person's.

Trigger. The walker sends the Xsens base a start edge when the recording starts and a stop edge
when the trajectory ends (before the bag is closed).
"""

from __future__ import annotations

from collections.abc import Sequence
from dataclasses import dataclass

import numpy as np
import numpy.typing as npt

from walkit_data.contracts import Action

FloatArray = npt.NDArray[np.float64]
IntArray = npt.NDArray[np.int64]

VEL_TURN_THRESHOLD_RAD_S = 0.05  # |w| below this is "straight" for the VEL labels


@dataclass(frozen=True)
class JoyModel:
    """The joystick operator's behaviour (docs/design.md defaults)."""

    delay_mean_s: float = 0.300
    delay_sd_s: float = 0.100
    delay_min_s: float = 0.120
    p_early: float = 0.05
    p_double: float = 0.02
    p_missed: float = 0.01
    double_gap_s: tuple[float, float] = (0.080, 0.250)
    button: int = 0


@dataclass(frozen=True)
class Press:
    """One press in plan seconds: the transition it marks (0..3) and how it came about."""

    t_s: float
    kind: str  # "normal" | "early" | "double"
    transition: int


def draw_joy_delays(rng: np.random.Generator, size: int, model: JoyModel) -> FloatArray:
    """Reaction delays: normal(mean, sd) truncated below at `delay_min_s` by redrawing.

    Args:
        rng: random stream.
        size: number of delays.
        model: the operator model.

    Returns:
        `size` delays in seconds, all >= delay_min_s.
    """
    delays = rng.normal(model.delay_mean_s, model.delay_sd_s, size)
    low = delays < model.delay_min_s
    while low.any():
        delays[low] = rng.normal(model.delay_mean_s, model.delay_sd_s, int(low.sum()))
        low = delays < model.delay_min_s
    return delays


def record_joy(
    true_transitions_s: Sequence[float],
    circuit_marks_s: Sequence[float],
    rng: np.random.Generator,
    model: JoyModel | None = None,
) -> list[Press]:
    """The operator's presses for one trial.

    Args:
        true_transitions_s: the visible foot movement of each transition (the true interval
            boundaries: first heel-off, the turn's first and last heel strikes, the last one).
        circuit_marks_s: the walker's reference change of each transition (where an early press
            lands).
        rng: the trial's JOY stream.
        model: operator behaviour; the docs/design.md defaults when None.

    Returns:
        Presses in time order (a missed transition has none, a double press has two).

    Raises:
        ValueError: the two sequences differ in length.
    """
    model = model or JoyModel()
    if len(true_transitions_s) != len(circuit_marks_s):
        raise ValueError("one circuit mark per transition is needed")
    count = len(true_transitions_s)
    # Draw every variate for every transition, used or not, so one rate does not shift the rest.
    missed = rng.random(count) < model.p_missed
    early = rng.random(count) < model.p_early
    double = rng.random(count) < model.p_double
    delays = draw_joy_delays(rng, count, model)
    gaps = rng.uniform(*model.double_gap_s, count)
    presses: list[Press] = []
    for index in range(count):
        if missed[index]:
            continue
        if early[index]:
            press = Press(float(circuit_marks_s[index]), "early", index)
        else:
            press = Press(float(true_transitions_s[index] + delays[index]), "normal", index)
        presses.append(press)
        if double[index]:
            presses.append(Press(press.t_s + float(gaps[index]), "double", index))
    presses.sort(key=lambda press: press.t_s)
    return presses


def vel_labels(v_ref: FloatArray, w_ref: FloatArray) -> IntArray:
    """VEL label of each reference sample: v = 0 STOP, |w| small WALK, w < 0 TR, w > 0 TL.

    Args:
        v_ref: reference linear velocity.
        w_ref: reference angular velocity.

    Returns:
        Class ids per sample.
    """
    labels = np.full(len(v_ref), int(Action.WALK), dtype=np.int64)
    labels[w_ref <= -VEL_TURN_THRESHOLD_RAD_S] = int(Action.TR)
    labels[w_ref >= VEL_TURN_THRESHOLD_RAD_S] = int(Action.TL)
    labels[(v_ref <= 0.0) & (np.abs(w_ref) < VEL_TURN_THRESHOLD_RAD_S)] = int(Action.STOP)
    return labels


def record_vel(times: FloatArray, v_ref: FloatArray, w_ref: FloatArray) -> list[tuple[int, int]]:
    """The VEL label changes of a sampled reference stream.

    Args:
        times: sample times (s), one per reference sample.
        v_ref: reference linear velocity per sample.
        w_ref: reference angular velocity per sample.

    Returns:
        (index of the first sample with the new label, new label), in order; the initial label
        is not a change.

    Raises:
        ValueError: the arrays differ in length.
    """
    if not len(times) == len(v_ref) == len(w_ref):
        raise ValueError("times, v_ref and w_ref must have one value per sample")
    labels = vel_labels(v_ref, w_ref)
    changes = np.flatnonzero(np.diff(labels)) + 1
    return [(int(index), int(labels[index])) for index in changes]


def trigger_edges(recording_start_s: float, trajectory_end_s: float) -> tuple[float, float]:
    """The hardware trigger's start and stop edges.

    Args:
        recording_start_s: when the walker starts recording (and its trajectory).
        trajectory_end_s: when the trajectory's last standing phase ends.

    Returns:
        (start edge, stop edge) in the same time base.

    Raises:
        ValueError: the stop edge would not follow the start edge.
    """
    if trajectory_end_s <= recording_start_s:
        raise ValueError("the stop trigger must follow the start trigger")
    return recording_start_s, trajectory_end_s
