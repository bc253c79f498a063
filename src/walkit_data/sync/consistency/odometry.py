"""The `odometry` check: the walker follows its velocity commands (its wheels' PID loop)."""

from __future__ import annotations

from typing import Any

import numpy as np

from walkit_data.sync.consistency.model import (
    LIMITS,
    FloatArray,
    Limits,
    Status,
    TrialStreams,
    Verdict,
    _not_applicable,
)


def check_odometry(s: TrialStreams, limits: Limits = LIMITS) -> Verdict:
    """The walker follows its velocity commands: speed ratio, correlation, lag (PID loop).

    A user may hold the frame for a while (a patient's hesitation): the walker then resumes
    late by the hold, so the odometry is compared with the commands along the path, at equal
    fractions of the distance each covers, rather than at one lag. Over the span both cover:
    the mean speeds' ratio; the lag at 5 % of the path (the start, before any hold: the PID's
    lag alone); how far the odometry ever runs ahead of its commands (it cannot: causality);
    the correlation of the odometry's speed with the speed commanded where the walker is on the
    path at that time (a hold costs only its own seconds).
    """
    name = "odometry"
    if s.odom_s.size < 10 or s.cmd_s.size == 0:
        return _not_applicable(name, f"no odometry or no velocity commands in {s.walker_name}")
    step = 0.05
    grid = np.arange(max(s.odom_s[0], s.cmd_s[0]), s.odom_s[-1], step)
    cmd = np.abs(_hold(s.cmd_s, s.cmd_v, grid))
    odom = np.abs(np.interp(grid, s.odom_s, s.odom_v))
    if np.sum(cmd >= limits.walker_moving_mps) * step < 2.0:
        return _not_applicable(name, f"the velocity commands in {s.walker_name} do not drive")
    odom_mean, cmd_mean = float(np.mean(odom)), float(np.mean(cmd))
    ratio = odom_mean / cmd_mean
    evidence: dict[str, Any] = {
        "span_s": [float(grid[0]), float(grid[-1])],
        "odometry_mean_speed_mps": odom_mean,
        "commanded_mean_speed_mps": cmd_mean,
        "speed_ratio": ratio,
        "correlation": None,
        "lag_s": None,
        "lead_s": None,
        "lag_max_s": None,
        "time_base": s.time_base,
    }
    lo, hi = limits.speed_ratio
    lag_lo, lag_hi = limits.lag_s
    d_cmd, d_odom = _distance(grid, cmd), _distance(grid, odom)
    if d_odom[-1] > 0:
        fractions = np.linspace(0.05, 0.95, 91)
        lags = _reach(grid, d_odom, fractions) - _reach(grid, d_cmd, fractions)
        # the command's speed where the walker is on the path at each time, against its speed
        where = _reach(grid, d_cmd, d_odom / d_odom[-1])
        commanded_there = np.interp(where, grid, cmd)
        evidence["correlation"] = float(_row_correlation(odom, commanded_there[None, :])[0])
        evidence["lag_s"] = float(lags[0])
        evidence["lead_s"] = float(max(0.0, -lags.min()))
        evidence["lag_max_s"] = float(lags.max())
    corr, lag, lead = evidence["correlation"], evidence["lag_s"], evidence["lead_s"]
    if (
        lo <= ratio <= hi
        and corr is not None
        and corr >= limits.min_correlation
        and lag_lo <= lag <= lag_hi
        and lead <= limits.max_lead_s
    ):
        return Verdict(name, Status.PASS, evidence)
    along = (
        "it does not move"
        if corr is None
        else (
            f"correlation {corr:.2f} along the path, it starts {lag:+.2f} s after them and runs "
            f"up to {lead:.2f} s ahead of them"
        )
    )
    message = (
        f"the odometry in {s.walker_name} does not follow its velocity commands: mean speed "
        f"{odom_mean:.2f} m/s against a commanded {cmd_mean:.2f} m/s (ratio {ratio:.2f}), "
        f"{along} (a walker following its commands: ratio {lo:g}-{hi:g}, correlation >= "
        f"{limits.min_correlation:g}, start {lag_lo:g} to {lag_hi:g} s after them, never more "
        f"than {limits.max_lead_s:g} s ahead): another robot's or another trial's odometry?"
    )
    return Verdict(name, Status.CONTRADICTION, evidence, message)


def _distance(grid: FloatArray, speed: FloatArray) -> FloatArray:
    """The distance covered from the grid's start (trapezoid rule)."""
    return np.concatenate([[0.0], np.cumsum(0.5 * (speed[1:] + speed[:-1]) * np.diff(grid))])


def _reach(grid: FloatArray, distance: FloatArray, fractions: FloatArray) -> FloatArray:
    """When a non-decreasing distance first reaches each fraction of its total (interpolated:
    a pause adds no distance, so it drops out)."""
    target = np.asarray(fractions, dtype=np.float64) * distance[-1]
    index = np.clip(np.searchsorted(distance, target, side="left"), 1, grid.size - 1)
    before, after = distance[index - 1], distance[index]
    with np.errstate(invalid="ignore", divide="ignore"):
        weight = np.where(after > before, (target - before) / (after - before), 1.0)
    span = grid[index] - grid[index - 1]
    return np.asarray(grid[index - 1] + np.clip(weight, 0.0, 1.0) * span, dtype=np.float64)


def _hold(times: FloatArray, values: FloatArray, at: FloatArray) -> FloatArray:
    """Zero-order hold; the first value before the first time (a command stands until changed)."""
    index = np.clip(np.searchsorted(times, at, side="right") - 1, 0, times.size - 1)
    return np.asarray(values[index], dtype=np.float64)


def _row_correlation(x: FloatArray, rows: FloatArray) -> FloatArray:
    """Pearson correlation of `x` with each row (0 where either is constant)."""
    dx = x - x.mean()
    dr = rows - rows.mean(axis=1, keepdims=True)
    denominator = np.sqrt((dx * dx).sum() * (dr * dr).sum(axis=1))
    with np.errstate(invalid="ignore", divide="ignore"):
        value = (dr @ dx) / denominator
    return np.asarray(np.where(denominator > 0, value, 0.0), dtype=np.float64)
