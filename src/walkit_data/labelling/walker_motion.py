"""Where the walker really moved: its odometry's transitions, to anchor the label search.

VEL is the walker's reference; the person follows the walker's actual motion, which lags the
reference by the motors' response. That lag is short and steady on a healthy walker's frame
(~0.3-0.7 s), but a user who leans on the frame slows the motors' response, and one who
hesitates holds the walker still for seconds while the reference runs on. Where the odometry
shows such an extra lag, the transition's search (the JOY press expected, the window where the
motion may change, the fallback) is moved by it; a lag within the usual range moves nothing,
so a healthy trial is labelled exactly as from VEL alone.

Pure functions over the synced frames (`v_odom`, `w_odom`, walker clock ns).
"""

from __future__ import annotations

from dataclasses import dataclass

import numpy as np
import numpy.typing as npt
import pandas as pd

from walkit_data.contracts import NS_PER_S

IntArray = npt.NDArray[np.int64]
FloatArray = npt.NDArray[np.float64]


@dataclass(frozen=True)
class AnchorParameters:
    """Attributes:
    moving_speed: odometry speed (m/s) above which the walker moves.
    usual_lag_s: per transition (walk, turn, turn end, stop), the longest lag of the odometry
        behind VEL that a free-running walker shows (simulated healthy trials: at most 0.21,
        0.58, 0.53, 0.68 s); beyond it the walker was slowed or held.
    typical_lag_s: the lag of a free-running walker (the anchor of a slowed one is its
        odometry's time minus this, where VEL would have been).
    turn_share: share of the turn's plateau rate that marks its start and its end.
    """

    moving_speed: float = 0.02
    usual_lag_s: tuple[float, float, float, float] = (0.5, 1.0, 1.0, 1.2)
    typical_lag_s: tuple[float, float, float, float] = (0.18, 0.53, 0.5, 0.6)
    turn_share: float = 0.5


def odometry_transitions(
    frames: pd.DataFrame, vel_at: list[int | None], params: AnchorParameters | None = None
) -> list[int | None]:
    """When the walker's odometry shows each expected transition (None where it cannot).

    Args:
        frames: synced frames with t_ns, v_odom, w_odom.
        vel_at: the VEL time of each of the 4 transitions (None if missing).
        params: thresholds.

    Returns:
        Per transition the odometry's time: walk start where the speed first exceeds
        `moving_speed`, turn start where |w| first reaches `turn_share` of its plateau, turn
        end where it last does, stop where the speed last exceeds `moving_speed`.
    """
    p = params or AnchorParameters()
    if not {"v_odom", "w_odom"} <= set(frames.columns) or len(frames) < 3 or None in vel_at:
        return [None] * len(vel_at)
    t = frames["t_ns"].to_numpy(np.int64)
    v = np.abs(frames["v_odom"].to_numpy(np.float64))
    w = np.abs(frames["w_odom"].to_numpy(np.float64))
    known = np.isfinite(v) & np.isfinite(w)  # a frame before the first odometry message
    t, v, w = t[known], v[known], w[known]
    if len(t) < 3:
        return [None] * len(vel_at)
    vt = [int(x) for x in vel_at if x is not None]
    moving = np.flatnonzero(v > p.moving_speed)
    turning_part = t >= vt[1]
    plateau = float(np.percentile(w[turning_part], 95)) if turning_part.any() else 0.0
    turning = np.flatnonzero((w >= p.turn_share * plateau) & turning_part & (plateau > 0))
    out: list[int | None] = [None] * 4
    after_walk = moving[t[moving] >= vt[0]] if len(moving) else moving
    if len(after_walk):
        out[0] = int(t[after_walk[0]])
        out[3] = int(t[moving[-1]])
    if len(turning):
        out[1] = int(t[turning[0]])
        out[2] = int(t[turning[-1]])
    return out


def anchors(
    frames: pd.DataFrame, vel_at: list[int | None], params: AnchorParameters | None = None
) -> list[int | None]:
    """VEL times moved by the walker's extra lag, where its odometry shows one.

    Args:
        frames: synced frames with t_ns, v_odom, w_odom.
        vel_at: the VEL time of each transition.
        params: thresholds.

    Returns:
        Per transition: the odometry's time minus the typical lag where the odometry lags VEL
        by more than the usual lag, else VEL itself (None stays None).
    """
    p = params or AnchorParameters()
    odo = odometry_transitions(frames, vel_at, p)
    out: list[int | None] = []
    for k, (vel, seen) in enumerate(zip(vel_at, odo, strict=True)):
        if vel is None or seen is None:
            out.append(vel)
            continue
        slowed = seen - vel > p.usual_lag_s[k] * NS_PER_S
        out.append(int(seen - p.typical_lag_s[k] * NS_PER_S) if slowed else vel)
    return out


def odometry_speed(frames: pd.DataFrame, t_ns: IntArray) -> FloatArray | None:
    """The walker's measured speed (|v_odom|, m/s) at the given times, held from the last frame
    before each; None where the frames carry no odometry."""
    if "v_odom" not in frames.columns or len(frames) == 0:
        return None
    v = frames["v_odom"].to_numpy(np.float64)
    ft = frames["t_ns"].to_numpy(np.int64)
    known = np.isfinite(v)
    if not known.any():
        return None
    ft, v = ft[known], np.abs(v[known])
    idx = np.clip(np.searchsorted(ft, t_ns, side="right") - 1, 0, len(ft) - 1)
    out: FloatArray = v[idx]
    return out
