"""Scoring the final transitions' intervals and confidences against truth.json (tests and
bench/calibration.py; never labelling): coverage, widths, reliability, the goals of issue 28."""

from __future__ import annotations

from pathlib import Path
from typing import Any

import numpy as np
import pandas as pd

from walkit_data.contracts import Action
from walkit_data.labelling import TrialLabels, label_trial

from .truth_eval import FRAME_NS, read_truth

FRAME_MS = FRAME_NS / 1e6
FREEZE_MATCH_NS = 1_000_000_000  # a labelled freeze transition this close to a true one is it


def true_transitions(truth: dict[str, Any]) -> list[tuple[int, int, int, bool]]:
    """(from, to, t_ns, is_freeze) of every true transition; a freeze's transitions are those
    of a STOP interval that is neither the first nor the last."""
    intervals = truth["intervals"]
    out = []
    for i in range(1, len(intervals)):
        a, b = intervals[i - 1], intervals[i]
        inner_stop = (a["label"] == int(Action.STOP) and i - 1 > 0) or (
            b["label"] == int(Action.STOP) and i < len(intervals) - 1
        )
        out.append((int(a["label"]), int(b["label"]), int(b["start_ns"]), inner_stop))
    return out


def trial_records(truth: dict[str, Any], labels: TrialLabels) -> list[dict[str, Any]]:
    """One record per final transition (true or labelled): error, interval, confidence."""
    final = labels.transitions[labels.transitions["stream"] == "final"].sort_values("index")
    rows = final.to_dict("records")
    features = getattr(labels, "interval_features", None) or [{}] * len(rows)
    truths = true_transitions(truth)
    main_truth = [t for t in truths if not t[3]]
    freeze_truth = [t for t in truths if t[3]]
    records: list[dict[str, Any]] = []

    def record(row: dict[str, Any] | None, true_t: int | None, kind: str, k: int) -> None:
        rec: dict[str, Any] = {"kind": kind, "k": k}
        if row is not None:
            rec.update(
                origin=str(row["origin"]),
                confidence=float(row["confidence"]),
                width_ms=(int(row["t_hi_ns"]) - int(row["t_lo_ns"])) / 1e6,
            )
            feats = features[int(row["_position"])]
            rec.update({f"f_{name}": value for name, value in feats.items()})
        else:
            rec.update(origin="missed", confidence=np.nan, width_ms=np.nan)
        if row is not None and true_t is not None:
            rec["err_ms"] = (int(row["t_ns"]) - true_t) / 1e6
            rec["covered"] = bool(int(row["t_lo_ns"]) <= true_t <= int(row["t_hi_ns"]))
        else:
            rec["err_ms"] = np.inf
            rec["covered"] = False
        records.append(rec)

    for position, row in enumerate(rows):
        row["_position"] = position
    main_rows = [r for r in rows if int(r["index"]) < 4]
    for k, (row, t) in enumerate(zip(main_rows, main_truth, strict=True)):
        record(row, t[2], "main", k)
    freeze_rows = [r for r in rows if int(r["index"]) >= 4]
    used: set[int] = set()
    for a, b, t, _ in freeze_truth:
        best = None
        for j, row in enumerate(freeze_rows):
            same = int(row["from_label"]) == a and int(row["to_label"]) == b
            near = abs(int(row["t_ns"]) - t) <= FREEZE_MATCH_NS
            if (
                j not in used
                and same
                and near
                and (
                    best is None
                    or abs(int(row["t_ns"]) - t) < abs(int(freeze_rows[best]["t_ns"]) - t)
                )
            ):
                best = j
        if best is None:
            record(None, t, "freeze-missed", -1)
        else:
            used.add(best)
            record(freeze_rows[best], t, "freeze", -1)
    for j, row in enumerate(freeze_rows):
        if j not in used:
            record(row, None, "freeze-false", -1)
    return records


def collect(root: Path, profile: str) -> list[dict[str, Any]]:
    """Label every synced trial under `root` and score it against its truth."""
    out = []
    for trial_dir in sorted((root / "synced").glob("S*/T*")):
        if not (trial_dir / "sync.json").is_file():
            continue
        truth = read_truth(root / "raw" / trial_dir.parent.name / trial_dir.name)
        for rec in trial_records(truth, label_trial(trial_dir)):
            rec.update(profile=profile, trial=f"{trial_dir.parent.name}/{trial_dir.name}")
            out.append(rec)
    return out


def ece(confidence: np.ndarray, correct: np.ndarray, bins: int = 10) -> float:
    """Expected calibration error: the bins' |accuracy - mean confidence|, weighted by size."""
    edges = np.linspace(0.0, 1.0, bins + 1)
    which = np.clip(np.digitize(confidence, edges[1:-1]), 0, bins - 1)
    total = 0.0
    for b in range(bins):
        mine = which == b
        if mine.any():
            total += mine.sum() * abs(correct[mine].mean() - confidence[mine].mean())
    return float(total / max(1, len(confidence)))


def _within(frame: pd.DataFrame, frames: float) -> np.ndarray:
    return np.asarray(np.abs(frame["err_ms"].to_numpy(np.float64)) <= frames * FRAME_MS)


def _line(name: str, part: pd.DataFrame) -> str:
    scored = part[np.isfinite(part["confidence"].to_numpy(np.float64))]
    conf = scored["confidence"].to_numpy(np.float64)
    e = ece(conf, _within(scored, 1)) if len(scored) else float("nan")
    return (
        f"{name:22s} {len(part):5d} {100 * _within(part, 1).mean():7.1f} "
        f"{100 * _within(part, 3).mean():7.1f} {100 * part['covered'].mean():7.1f} "
        f"{np.nanmedian(part['width_ms']):8.1f} {np.nanmean(conf) if len(conf) else np.nan:6.3f}"
        f" {e:6.3f}"
    )


def table(frame: pd.DataFrame) -> str:
    """Per profile, and per origin within it: n, % within ±1 / ±3 frames, % covered, median
    width (ms), mean confidence, ECE."""
    lines = [
        f"{'profile / origin':22s} {'n':>5s} {'±1 fr%':>7s} {'±3 fr%':>7s} {'cover%':>7s} "
        f"{'width ms':>8s} {'conf':>6s} {'ECE':>6s}"
    ]
    for profile, part in frame.groupby("profile", sort=False):
        lines.append(_line(str(profile), part))
        for origin, sub in part.groupby("origin"):
            lines.append(_line(f"  {origin}", sub))
        for kind, sub in part.groupby("kind"):
            if kind != "main":
                lines.append(_line(f"  [{kind}]", sub))
    return "\n".join(lines)


def goals(frame: pd.DataFrame) -> str:
    """The goals of issue 28, each with its measured value and met / MISSED."""
    out = []

    def goal(text: str, ok: bool) -> None:
        out.append(f"{'met   ' if ok else 'MISSED'} {text}")

    for profile, part in frame.groupby("profile", sort=False):
        w1, w3 = _within(part, 1).mean(), _within(part, 3).mean()
        if profile == "clinical":
            goal(f"clinical within ±1 frame {100 * w1:.2f} % >= 97 %", w1 >= 0.97)
            goal(f"clinical within ±3 frames {100 * w3:.2f} % >= 99.5 %", w3 >= 0.995)
        else:
            goal(f"{profile} within ±1 frame {100 * w1:.2f} % = 100 %", w1 >= 1.0)
            width = float(np.nanmedian(part["width_ms"]))
            goal(f"{profile} median width {width:.1f} ms <= 2 frames", width <= 2 * FRAME_MS)
        groups = [(str(profile), part)] + [
            (f"{profile}/{o}", s) for o, s in part.groupby("origin") if len(s) >= 30
        ]
        for name, sub in groups:
            c = sub["covered"].mean()
            goal(f"coverage {name} (n {len(sub)}) {100 * c:.1f} % in 93-97 %", 0.93 <= c <= 0.97)
        big = part[~_within(part, 3)]
        flagged = big["covered"] | (big["confidence"].fillna(1.0) < 0.5)  # a missed freeze: no
        missed = big[~flagged.to_numpy(bool)]
        goal(
            f"{profile}: off > 3 frames covered or confidence < 0.5: {int(flagged.sum())} of "
            f"{len(big)}"
            + ("" if big["confidence"].notna().all() else " (missed freezes have none)"),
            len(missed) == 0,
        )
        scored = part[np.isfinite(part["confidence"].to_numpy(np.float64))]
        e = ece(scored["confidence"].to_numpy(np.float64), _within(scored, 1))
        goal(f"{profile} ECE {e:.3f} <= 0.05", e <= 0.05)
    return "\n".join(out)


def reliability_png(frame: pd.DataFrame, path: Path, bins: int = 10) -> None:
    """The reliability diagram: per confidence bin, the share within ±1 frame, per profile."""
    import matplotlib

    matplotlib.use("Agg")
    import matplotlib.pyplot as plt

    fig, axes = plt.subplots(1, 2, figsize=(9, 4), sharey=True)
    edges = np.linspace(0.0, 1.0, bins + 1)
    for ax, (profile, part) in zip(axes, frame.groupby("profile", sort=False), strict=False):
        scored = part[np.isfinite(part["confidence"].to_numpy(np.float64))]
        conf = scored["confidence"].to_numpy(np.float64)
        correct = _within(scored, 1)
        which = np.clip(np.digitize(conf, edges[1:-1]), 0, bins - 1)
        xs, ys, ns = [], [], []
        for b in range(bins):
            mine = which == b
            if mine.any():
                xs.append(conf[mine].mean())
                ys.append(correct[mine].mean())
                ns.append(int(mine.sum()))
        ax.plot([0, 1], [0, 1], color="#999999", lw=1, ls="--")
        ax.plot(xs, ys, marker="o", color="#1f77b4")
        for x, y, n in zip(xs, ys, ns, strict=True):
            ax.annotate(str(n), (x, y), textcoords="offset points", xytext=(4, -10), fontsize=7)
        ax.set_title(f"{profile}: ECE {ece(conf, correct):.3f} (n {len(conf)})")
        ax.set_xlabel("confidence (bin mean)")
        ax.set_xlim(0, 1.02)
        ax.set_ylim(0, 1.02)
    axes[0].set_ylabel("share within ±1 camera frame")
    fig.tight_layout()
    path.parent.mkdir(parents=True, exist_ok=True)
    fig.savefig(path, dpi=110)
    plt.close(fig)
