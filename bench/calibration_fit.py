"""Fit the interval model's constants (labelling/intervals.py) on a calibration dump.

Run: .venv/bin/python bench/calibration.py --seed 1028 --subjects 4 --dump fit.csv, then
     .venv/bin/python bench/calibration_fit.py fit.csv

Prints, from the fit seed's transitions (never the benchmark's): per event source the 95th
percentile of |error| of the transitions placed on a well-timed event (within 3 frames), in suit
samples (`EVENT_HALF_SAMPLES`); the logistic slip model (`SLIP_INTERCEPT`, `SLIP_WEIGHTS`:
P(|error| > 1 frame) from the contacts' evidence, L2-regularised, with the neighbouring steps'
log likelihood ratio as a fixed offset); per fallback origin the factor that
makes its half-width hold 95 % of its errors (`FALLBACK_SCALE`). The constants are then copied
into intervals.py by hand, so that the labeller has no fitted state to load.
"""

from __future__ import annotations

import argparse
from pathlib import Path

import numpy as np
import pandas as pd

FRAME_MS = 1000.0 / 30.0
SAMPLE_MS = 1000.0 / 60.0
FEATURES = ("weak_edge", "near_out", "changes", "residual_frames", "not_contacts")


def logistic_fit(x: np.ndarray, y: np.ndarray, offset: np.ndarray, l2: float = 1.0) -> np.ndarray:
    """Newton-Raphson for P(y) = sigmoid(x @ w + offset), an L2 penalty on all but the first
    column (the offset: the neighbouring steps' log likelihood ratio, weight 1 by Bayes)."""
    w = np.zeros(x.shape[1])
    penalty = np.full(x.shape[1], l2)
    penalty[0] = 1e-6
    for _ in range(50):
        p = 1 / (1 + np.exp(-np.clip(x @ w + offset, -50, 50)))
        gradient = x.T @ (p - y) + penalty * w
        hessian = (x * (p * (1 - p))[:, None]).T @ x + np.diag(penalty)
        step = np.linalg.solve(hessian, gradient)
        w -= step
        if np.abs(step).max() < 1e-8:
            break
    return w


def main() -> None:
    parser = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    parser.add_argument("dump", type=Path)
    args = parser.parse_args()
    frame = pd.read_csv(args.dump)
    frame = frame[np.isfinite(frame["err_ms"])]
    err = frame["err_ms"].abs()
    on_event = frame.get("f_on_event", pd.Series(0.0, index=frame.index)).fillna(0.0) > 0
    sources = [c for c in frame.columns if c.startswith("f_source_")]
    print("EVENT_HALF_SAMPLES (95th percentile of |error| within 3 frames, in samples):")
    for column in sources:
        mine = on_event & (frame[column].fillna(0.0) > 0) & (err <= 3 * FRAME_MS)
        if mine.sum() >= 10:
            residual = frame.loc[mine, "f_residual_frames"].fillna(0.0) * FRAME_MS
            q = np.percentile(err[mine], 95) / SAMPLE_MS
            q_res = np.percentile(np.maximum(err[mine] - residual, 0.0), 95) / SAMPLE_MS
            print(f"  {column[9:]:10s} n {mine.sum():4d}: {q:.2f} (minus residual {q_res:.2f})")
    print("slip model (on-event transitions; target |error| > 1 frame):")
    data = frame[on_event]
    y = (data["err_ms"].abs() > FRAME_MS).to_numpy(np.float64)
    turn = data["k"].isin([1, 2]).to_numpy(np.float64)
    columns = [np.ones(len(data)), turn]
    names = ["intercept (walk)", "turn"]
    for name in FEATURES:
        values = data.get(f"f_{name}", pd.Series(0.0, index=data.index))
        columns.append(values.fillna(0.0).to_numpy(np.float64))
        names.append(name)
    offset = data.get("f_log_lr", pd.Series(0.0, index=data.index)).fillna(0.0).to_numpy()
    w = logistic_fit(np.column_stack(columns), y, offset.astype(np.float64))
    print(f"  n {len(data)}, slips {int(y.sum())}")
    for name, value in zip(names, w, strict=True):
        print(f"  {name:20s} {value:+.3f}")
    print(f"  SLIP_INTERCEPT: walk {w[0]:+.3f}, turn {w[0] + w[1]:+.3f}")
    print("FALLBACK_SCALE (|error| 95th percentile / half-width):")
    for origin, part in frame[~on_event].groupby("origin"):
        if origin in ("missed", "manual") or len(part) < 5:
            continue
        ratio = part["err_ms"].abs() / part["f_half_ms"]
        print(f"  {origin:10s} n {len(part):4d}: {np.percentile(ratio, 95):.2f}")


if __name__ == "__main__":
    main()
