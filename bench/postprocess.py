"""Online post-processing variants replayed over saved online steps: choose on validation trials.

`walkit-data decoder online` writes every step's raw class (and probabilities) to
RESULTS/online[_val]/SXX_TYY.parquet. This replays the post-processor over those raw classes for
each variant (confirmation steps 1-5; STOP cutting the 2 s minimum action short or not) and
scores IA, wIA, IP, cIP and the transition delays, so the variant is chosen on the validation
trials (`decoder online --split val`, which needs `build-balanced --untrimmed-splits test,val`)
and only then looked at on the test trials.

The choice rule, fixed before any figure: fewest 1 m/s transitions at or over 0.64 s (one
healthy step, the delay goal), then no missed transition, then the highest mean IP, then the
smaller confirmation.

Run: `.venv/bin/python bench/postprocess.py RESULTS [--split val] [--also test]`.
"""

from __future__ import annotations

import argparse
import json
from pathlib import Path
from typing import Any

import numpy as np
import pandas as pd

from walkit_data.decoder.metrics import online_metrics, transition_delays
from walkit_data.decoder.online import results_name
from walkit_data.decoder.postprocess import INTERRUPTING, postprocess

DELAY_LIMIT_S = 0.64
CONFIRMS = (1, 2, 3, 4, 5)
INTERRUPTS: dict[str, tuple[int, ...]] = {"none": (), "STOP": tuple(sorted(INTERRUPTING))}


def load(results: Path, split: str) -> tuple[dict[str, pd.DataFrame], dict[str, float | None]]:
    """Saved steps per trial and each trial's speed (from metrics.json)."""
    folder = results / results_name(split)
    steps = {path.stem: pd.read_parquet(path) for path in sorted(folder.glob("S*_T*.parquet"))}
    if not steps:
        raise SystemExit(f"{folder}: no saved online steps (run `walkit-data decoder online`)")
    metrics = json.loads((results / "metrics.json").read_text())
    trials = metrics.get(results_name(split), {}).get("trials", [])
    speeds = {f"{t['subject']}_{t['trial']}": t.get("speed_mps") for t in trials}
    return steps, speeds


def score(
    steps: dict[str, pd.DataFrame], speeds: dict[str, float | None], confirm: int, stop: str
) -> dict[str, Any]:
    """One variant's averages and delays over the trials."""
    figures: dict[str, list[float]] = {"ia": [], "wia": [], "ip": [], "cip": []}
    delays: list[float] = []
    fast: list[float] = []
    missed = 0
    for name, table in steps.items():
        t_s = table["t_s"].to_numpy()
        labels = table["label"].to_numpy()
        post = postprocess(
            table["raw"].to_numpy(), t_s, confirm_steps=confirm, interrupting=INTERRUPTS[stop]
        )
        for key, value in online_metrics(labels, post).averages().items():
            figures[key].append(value)
        for delay in transition_delays(t_s, labels, post):
            if delay["delay_s"] is None:
                missed += 1
                continue
            delays.append(float(delay["delay_s"]))
            if speeds.get(name) == 1.0:
                fast.append(float(delay["delay_s"]))
    return {
        "confirm": confirm,
        "stop_interrupts": stop == "STOP",
        **{key: float(np.nanmean(values)) for key, values in figures.items()},
        "missed": missed,
        "transitions": len(delays) + missed,
        "median_delay_s": float(np.median(delays)) if delays else None,
        "max_delay_s": float(np.max(delays)) if delays else None,
        "fast_transitions": len(fast),
        "fast_late": int(np.sum(np.asarray(fast) >= DELAY_LIMIT_S)),
        "fast_max_s": float(np.max(fast)) if fast else None,
    }


def sweep(results: Path, split: str) -> list[dict[str, Any]]:
    steps, speeds = load(results, split)
    return [score(steps, speeds, k, stop) for k in CONFIRMS for stop in INTERRUPTS]


def choose(rows: list[dict[str, Any]]) -> dict[str, Any]:
    """The fixed rule: fewest late 1 m/s transitions, none missed, highest IP, smaller k."""
    return min(rows, key=lambda r: (r["fast_late"], r["missed"], -r["ip"], r["confirm"]))


def show(title: str, rows: list[dict[str, Any]], chosen: dict[str, Any] | None) -> None:
    print(f"\n{title}")
    print(
        "  k  STOP-cuts   IA     wIA    IP     cIP   missed  median  max    1m/s late/n  1m/s max"
    )
    for r in rows:
        mark = " <- chosen" if chosen is not None and r is chosen else ""
        print(
            f"  {r['confirm']}  {'yes' if r['stop_interrupts'] else 'no ':<9} {r['ia']:.4f} "
            f"{r['wia']:.4f} {r['ip']:.4f} {r['cip']:.4f} {r['missed']:>4}   "
            f"{_figure(r['median_delay_s'], '+.3f')}  {_figure(r['max_delay_s'], '.2f')}   "
            f"{r['fast_late']:>3}/{r['fast_transitions']:<4}     "
            f"{_figure(r['fast_max_s'], '.2f')}{mark}"
        )


def _figure(value: float | None, spec: str) -> str:
    # None: no transition of that kind among the trials (e.g. no 1 m/s trial in a small run).
    return "-" if value is None else format(value, spec)


def main() -> None:
    parser = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    parser.add_argument("results", type=Path, help="a results folder of `decoder online`")
    parser.add_argument("--split", default="val", help="the split the variant is chosen on")
    parser.add_argument("--also", default=None, help="another split shown with the same variants")
    parser.add_argument("--out", type=Path, default=Path(__file__).parent / "out")
    args = parser.parse_args()

    rows = sweep(args.results, args.split)
    chosen = choose(rows)
    show(f"{args.split} trials ({args.results})", rows, chosen)
    report: dict[str, Any] = {"choose_on": args.split, "chosen": chosen, args.split: rows}
    if args.also:
        other = sweep(args.results, args.also)
        same = next(
            r
            for r in other
            if (r["confirm"], r["stop_interrupts"])
            == (chosen["confirm"], chosen["stop_interrupts"])
        )
        show(f"{args.also} trials, same variants (the chosen one marked)", other, same)
        report[args.also] = other
        report[f"chosen_on_{args.also}"] = same
    args.out.mkdir(parents=True, exist_ok=True)
    (args.out / "postprocess.json").write_text(json.dumps(report, indent=2) + "\n")
    print(f"\nwritten {args.out / 'postprocess.json'}")


if __name__ == "__main__":
    main()
