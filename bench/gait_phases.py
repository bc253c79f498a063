"""Benchmark: the simulated gait's phases, measured from the MVNX files, against published
ranges for walker users (older adults, post-stroke).

Run: .venv/bin/python bench/gait_phases.py [--subjects 6] [--seed 2028] [--jobs 2]
[--out bench/out/calibration]

Reads every trial's xsens.mvnx with the project's MVNX reader (sync/mvnx.py): the four foot
contacts (debounced as the labeller does, 4 samples) and the pelvis position; nothing from the
simulator's parameters. Per trial, over the walk (the first toe off to the last initial
contact): stance share of the gait cycle and double support share of walking time (medians
over strides, a stride twice as long as the trial's median, a freeze, left out), cadence
(steps/min), speed (pelvis path / walking time), step-time asymmetry (slower foot's median step
time / the other's). Prints the median and the 10th-90th percentiles over trials per profile,
beside the published ranges (docs: README "Simulator profiles"). The data are those of
bench/calibration.py (same seed and subjects: simulated there once and kept).
"""

from __future__ import annotations

import argparse
import itertools
import sys
from pathlib import Path

import numpy as np

# Published ranges for walker users (older adults, post-stroke), with their sources in the
# README's simulator table.
PUBLISHED: dict[str, tuple[float, float, str]] = {
    "stance share of cycle": (0.65, 0.80, "Olney & Richards 1996; Patterson et al. 2008"),
    "double support share": (0.25, 0.40, "Olney & Richards 1996; Hollman et al. 2011"),
    "cadence steps/min": (40.0, 90.0, "Olney & Richards 1996"),
    "speed m/s": (0.2, 0.8, "Perry et al. 1995; Fritz & Lusardi 2009; Studenski et al. 2011"),
    "step-time asymmetry": (1.0, 1.3, "Patterson et al. 2008, 2010"),
}


def _onsets(on: np.ndarray) -> np.ndarray:
    return np.flatnonzero(on[1:] & ~on[:-1]) + 1


def trial_phases(contacts: np.ndarray, pelvis_xy: np.ndarray, rate_hz: float) -> dict[str, float]:
    """The phase figures of one trial from its (n, 4) contacts and (n, 2) pelvis positions."""
    from walkit_data.labelling.gait import debounce

    clean = np.column_stack([debounce(contacts[:, j].astype(np.int8), 4) for j in range(4)]) == 1
    foot = {"L": clean[:, 0] | clean[:, 1], "R": clean[:, 2] | clean[:, 3]}
    strikes = {f: _onsets(on) for f, on in foot.items()}
    all_strikes = np.sort(np.concatenate(list(strikes.values())))
    offs = np.sort(np.concatenate([np.flatnonzero(on[:-1] & ~on[1:]) + 1 for on in foot.values()]))
    if len(all_strikes) < 6 or len(offs) == 0:
        return {}
    first, last = int(offs[0]), int(all_strikes[-1])
    stance, double = [], []
    for f, hs in strikes.items():
        hs = hs[(hs >= first) & (hs <= last)]
        cycles = np.diff(hs)
        if len(cycles) == 0:
            continue
        typical = np.median(cycles)
        for a, b in itertools.pairwise(hs):
            if b - a > 2 * typical:
                continue  # a freeze or a long hesitation: not a gait cycle
            stance.append(foot[f][a:b].mean())
            double.append((foot["L"][a:b] & foot["R"][a:b]).mean())
    steps = np.diff(all_strikes[(all_strikes >= first) & (all_strikes <= last)])
    steps = steps[steps <= 2 * np.median(steps)] / rate_hz
    owner = {int(s): f for f, hs in strikes.items() for s in hs}
    step_by_foot: dict[str, list[float]] = {"L": [], "R": []}
    walk = all_strikes[(all_strikes >= first) & (all_strikes <= last)]
    for a, b in itertools.pairwise(walk):
        if (b - a) / rate_hz <= 2 * np.median(steps):
            step_by_foot[owner[int(b)]].append((b - a) / rate_hz)
    medians = [np.median(v) for v in step_by_foot.values() if v]
    path = np.sum(np.hypot(*np.diff(pelvis_xy[first : last + 1], axis=0).T))
    return {
        "stance share of cycle": float(np.median(stance)) if stance else np.nan,
        "double support share": float(np.median(double)) if double else np.nan,
        "cadence steps/min": 60.0 / float(np.median(steps)),
        "speed m/s": float(path / ((last - first) / rate_hz)),
        "step-time asymmetry": max(medians) / min(medians) if len(medians) == 2 else np.nan,
    }


def measure(raw: Path) -> dict[str, list[float]]:
    """Every trial's phase figures, from the MVNX files under `raw`."""
    from walkit_data.sync.mvnx import read_mvnx

    out: dict[str, list[float]] = {name: [] for name in PUBLISHED}
    for path in sorted(raw.glob("S*/T*/xsens.mvnx")):
        rec = read_mvnx(path, channels=("position",), segments=("Pelvis",), anchors=False)
        if rec.contact_states is None:
            continue
        pelvis = rec.segment_channel("Pelvis", "position")[:, :2]
        for name, value in trial_phases(rec.contact_states, pelvis, rec.frame_rate).items():
            out[name].append(value)
    return out


def main() -> None:
    parser = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    parser.add_argument("--subjects", type=int, default=6)
    parser.add_argument("--seed", type=int, default=2028)
    parser.add_argument("--jobs", type=int, default=2)
    parser.add_argument("--out", type=Path, default=Path(__file__).parent / "out" / "calibration")
    args = parser.parse_args()
    sys.path.insert(0, str(Path(__file__).resolve().parents[1] / "tests"))
    sys.path.insert(0, str(Path(__file__).resolve().parent))
    from calibration import prepare

    results = {}
    for profile in ("default", "clinical"):
        root = prepare(args.out, profile, args.seed, args.subjects, args.jobs)
        results[profile] = measure(root / "raw")
    n = {p: len(next(iter(r.values()))) for p, r in results.items()}
    print(f"from the MVNX files: seed {args.seed}, trials: {n}")
    print(f"{'figure':24s} {'default p50 [p10-p90]':>24s} {'clinical p50 [p10-p90]':>24s}  "
          "published (walker users)")  # fmt: skip
    for name, (lo, hi, source) in PUBLISHED.items():
        cells = []
        for profile in ("default", "clinical"):
            a = np.asarray(results[profile][name], dtype=np.float64)
            a = a[np.isfinite(a)]
            p10, p50, p90 = np.percentile(a, [10, 50, 90])
            cells.append(f"{p50:7.3f} [{p10:6.3f}-{p90:6.3f}]")
        clinical = np.nanmedian(np.asarray(results["clinical"][name], dtype=np.float64))
        inside = "in range" if lo <= clinical <= hi else "OUT of range"
        print(f"{name:24s} {cells[0]:>24s} {cells[1]:>24s}  {lo:g}-{hi:g} ({source}): {inside}")


if __name__ == "__main__":
    main()
