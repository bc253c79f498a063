"""The `turn` check: the pelvis turns as the odometry, the odometry as the schedule's circuit."""

from __future__ import annotations

from typing import Any

import numpy as np

from walkit_data.sync.consistency.model import (
    LIMITS,
    BoolArray,
    FloatArray,
    Limits,
    Status,
    TrialStreams,
    Verdict,
    _not_applicable,
)


def check_turn(s: TrialStreams, limits: Limits = LIMITS) -> Verdict:
    """The pelvis turns as the walker turns, and the walker as the schedule's circuit says."""
    name = "turn"
    evidence: dict[str, Any] = {
        "circuit": (s.schedule or {}).get("circuit"),
        "direction": (s.schedule or {}).get("direction"),
        "expected_turn_deg": s.turn_angle_deg if s.expected_sign is not None else None,
        "time_base": s.time_base,
    }
    has_odometry = s.odom_s.size >= 10
    odometry_turn = _odometry_turn(s, limits) if has_odometry else None
    pelvis_turn = _pelvis_turn(s, limits, over_odometry=has_odometry)
    if odometry_turn is None and pelvis_turn is None:
        return _not_applicable(name, "no odometry and no pelvis orientation", evidence)
    messages: list[str] = []
    if pelvis_turn is not None:
        evidence["pelvis_turn_deg"], evidence["pelvis_span_s"] = pelvis_turn[0], pelvis_turn[1]
    if odometry_turn is not None:
        whole, complete, radius = odometry_turn
        evidence.update(odometry_turn_deg=whole, odometry_complete=complete)
        evidence["odometry_radius_m"] = radius
    if pelvis_turn is not None and has_odometry:
        pelvis, span = pelvis_turn
        over_span = _heading_change(s, span, limits)
        evidence["odometry_turn_over_span_deg"] = over_span
        if abs(pelvis - over_span) > limits.pelvis_vs_odometry_deg:
            messages.append(
                f"{s.xsens_name} {_turns(pelvis)} where the odometry in {s.walker_name} "
                f"{_turns(over_span)} ({s.circuit})"
            )
    if odometry_turn is not None:
        messages += _against_circuit(
            s, f"the odometry in {s.walker_name}", *odometry_turn[:2],
            limits.odometry_vs_circuit_deg, limits,
        )  # fmt: skip
        messages += _radius(s, odometry_turn, limits)
    elif pelvis_turn is not None:
        messages += _against_circuit(
            s, s.xsens_name, pelvis_turn[0], not s.xsens_truncated,
            limits.pelvis_vs_circuit_deg, limits,
        )  # fmt: skip
    if messages:
        return Verdict(name, Status.CONTRADICTION, evidence, "; ".join(messages))
    return Verdict(name, Status.PASS, evidence)


def _turns(degrees: float) -> str:
    if abs(degrees) < 10.0:
        return f"does not turn ({degrees:+.0f}°)"
    return f"turns {'left' if degrees > 0 else 'right'} {abs(degrees):.0f}°"


def _odometry_turn(s: TrialStreams, limits: Limits) -> tuple[float, bool, float | None]:
    """The whole odometry's heading change (deg), whether it starts and ends at rest, radius."""
    heading = _heading(s.odom_s, s.odom_w)
    rest = limits.walker_moving_mps
    complete = bool(abs(s.odom_v[0]) < rest and abs(s.odom_v[-1]) < rest)
    radius = None
    peak = float(np.max(np.abs(s.odom_w)))
    if peak > limits.walker_still_rad_s:
        # The steady part of the turn (v = w R there): the PID's ramps in and out skew v / w.
        turning = np.abs(s.odom_w) >= limits.turning_rate_fraction * peak
        radius = float(np.median(np.abs(s.odom_v[turning]) / np.abs(s.odom_w[turning])))
    return float(np.degrees(heading[-1] - heading[0])), complete, radius


def _heading(times_s: FloatArray, w: FloatArray) -> FloatArray:
    steps = 0.5 * (w[1:] + w[:-1]) * np.diff(times_s)
    return np.concatenate([[0.0], np.cumsum(steps)])


def _windows(
    xs: FloatArray, span: tuple[float, float], width: float
) -> tuple[BoolArray, BoolArray]:
    lo, hi = span
    return (xs >= lo) & (xs <= lo + width), (xs >= hi - width) & (xs <= hi)


def _pelvis_turn(
    s: TrialStreams, limits: Limits, *, over_odometry: bool
) -> tuple[float, tuple[float, float]] | None:
    """The pelvis's yaw change (deg) between the ends of the span it shares with the odometry."""
    yaw = s.pelvis_yaw
    if yaw is None:
        return None
    finite = np.isfinite(yaw)
    xs = s.xsens_s[finite]
    if xs.size < 2:
        return None
    lo, hi = float(xs[0]), float(xs[-1])
    if over_odometry:
        lo, hi = max(lo, float(s.odom_s[0])), min(hi, float(s.odom_s[-1]))
    if hi - lo < limits.min_span_s:
        return None
    first, last = _windows(xs, (lo, hi), limits.yaw_window_s)
    if not (first.any() and last.any()):
        return None
    values = yaw[finite]
    change = float(np.degrees(np.median(values[last]) - np.median(values[first])))
    return change, (lo, hi)


def _heading_change(s: TrialStreams, span: tuple[float, float], limits: Limits) -> float:
    """The odometry's heading change between the same end windows as the pelvis's."""
    heading = _heading(s.odom_s, s.odom_w)
    yaw = s.pelvis_yaw
    xs = s.xsens_s if yaw is None else s.xsens_s[np.isfinite(yaw)]
    first, last = _windows(xs, span, limits.yaw_window_s)
    at = np.interp(xs, s.odom_s, heading)
    return float(np.degrees(np.median(at[last]) - np.median(at[first])))


def _against_circuit(
    s: TrialStreams, what: str, turn: float, complete: bool, tolerance: float, limits: Limits
) -> list[str]:
    sign = s.expected_sign
    if sign is None:
        return []
    angle = s.turn_angle_deg
    expected = f"{s.circuit} turns {'left' if sign > 0 else 'right'} {angle:.0f}°"
    if abs(turn) >= limits.turning_deg and np.sign(turn) != sign:
        return [f"{what} {_turns(turn)} where {expected}"]
    if complete and abs(abs(turn) - angle) > tolerance:
        return [f"{what} {_turns(turn)} where {expected}"]
    return []


def _radius(
    s: TrialStreams, odometry_turn: tuple[float, bool, float | None], limits: Limits
) -> list[str]:
    turn, _, radius = odometry_turn
    wanted = (s.schedule or {}).get("radius_m")
    if radius is None or wanted is None or abs(turn) < limits.turning_deg:
        return []
    try:
        wanted_m = float(wanted)
    except (TypeError, ValueError):
        return []
    if wanted_m <= 0 or 1.0 / limits.radius_ratio <= radius / wanted_m <= limits.radius_ratio:
        return []
    return [
        f"the odometry in {s.walker_name} turns on a radius of {radius:.2f} m where {s.circuit} "
        f"has R = {wanted_m:g} m"
    ]
