"""Scoring labels against the simulator's truth.json (tests and bench only; never labelling),
and the small-camera protocol the simulated acquisitions behind it use."""

from __future__ import annotations

import json
from dataclasses import dataclass, field
from pathlib import Path

import numpy as np
import pandas as pd

from walkit_data.labelling import TrialLabels, evaluate_events
from walkit_data.labelling.gait import EventMatch
from walkit_data.protocols import default_protocol_path

FRAME_NS = 33_333_333


def small_protocol(folder: Path) -> Path:
    """The default protocol with a 48x48 camera, written into `folder`: labelling reads no
    pixels but the thumbnails, and rendering is the simulator's cost."""
    text = default_protocol_path().read_text(encoding="utf-8")
    text = text.replace("width = 160", "width = 48").replace("height = 160", "height = 48")
    path = folder / "small.toml"
    path.write_text(text, encoding="utf-8")
    return path


@dataclass
class Scores:
    """Transition errors (ms, signed: estimate - truth) per source, and pooled gait events."""

    errors_ms: dict[str, list[float]] = field(
        default_factory=lambda: {"final": [], "rule": [], "joy": [], "vel": []}
    )
    events: list[EventMatch] = field(default_factory=list)
    per_trial: list[dict[str, object]] = field(default_factory=list)
    # per final transition: (origin, truth inside [t_lo, t_hi], width ms), where labelled
    intervals: list[tuple[str, bool, float]] = field(default_factory=list)

    def add(self, name: str, truth: dict[str, object], labels: TrialLabels) -> None:
        true_t = main_transitions_ns(truth)
        for e, t in zip(labels.estimates, true_t, strict=True):
            for key, value in (
                ("final", e.final_ns),
                ("rule", e.rule_ns),
                ("joy", e.joy_ns),
                ("vel", e.vel_ns),
            ):
                self.errors_ms[key].append(np.nan if value is None else (value - t) / 1e6)
            self.per_trial.append(
                {"trial": name, "k": e.index, "origin": e.origin, "err_ms": (e.final_ns - t) / 1e6}
            )
        final = labels.transitions[labels.transitions["stream"] == "final"]
        final = final[final["index"] < len(true_t)].sort_values("index")  # freezes: their own
        if "t_lo_ns" in final.columns:
            for (_, row), t in zip(final.iterrows(), true_t, strict=True):
                inside = bool(row["t_lo_ns"] <= t <= row["t_hi_ns"])
                width = (int(row["t_hi_ns"]) - int(row["t_lo_ns"])) / 1e6
                self.intervals.append((str(row["origin"]), inside, width))
        g = pd.DataFrame(truth["gait_events"])
        self.events.append(evaluate_events(g, labels.events, FRAME_NS))

    def turn_errors(self, key: str) -> np.ndarray:
        """Errors of the turn start and end only (where the two Xsens rules differ)."""
        a = np.array(self.errors_ms[key], dtype=np.float64)
        k = np.arange(len(a)) % 4
        return a[(k == 1) | (k == 2)]

    def within(self, key: str, tol_ms: float = FRAME_NS / 1e6) -> float:
        """Share of transitions within the tolerance (a missing estimate counts as a miss)."""
        a = np.abs(np.array(self.errors_ms[key], dtype=np.float64))
        return float(np.mean(np.nan_to_num(a, nan=np.inf) <= tol_ms))

    def interval_coverage(self) -> tuple[float, float] | None:
        """Share of final transitions whose interval holds the truth, and the median width."""
        if not self.intervals:
            return None
        inside = [i for _, i, _ in self.intervals]
        widths = [w for _, _, w in self.intervals]
        return float(np.mean(inside)), float(np.median(widths))

    def interval_coverage_by_origin(self) -> dict[str, tuple[float, float, int]]:
        out: dict[str, tuple[float, float, int]] = {}
        for origin in sorted({o for o, _, _ in self.intervals}):
            mine = [(i, w) for o, i, w in self.intervals if o == origin]
            out[origin] = (
                float(np.mean([i for i, _ in mine])),
                float(np.median([w for _, w in mine])),
                len(mine),
            )
        return out

    def pooled_events(self) -> EventMatch:
        tp = sum(m.tp for m in self.events)
        fp = sum(m.fp for m in self.events)
        fn = sum(m.fn for m in self.events)
        errors = [m.errors_ns for m in self.events] or [np.zeros(0, dtype=np.int64)]
        return EventMatch(tp, fp, fn, np.concatenate(errors))

    def table(self) -> str:
        lines = ["source  n  within±33ms  |err| p50  p95  max (ms)"]
        for key, values in self.errors_ms.items():
            a = np.abs(np.array(values, dtype=np.float64))
            ok = a[np.isfinite(a)]
            if len(ok) == 0:
                lines.append(f"{key:6s} {len(a):4d}  no estimate")
                continue
            lines.append(
                f"{key:6s} {len(a):4d}  {100 * self.within(key):6.1f} %  "
                f"{np.percentile(ok, 50):8.1f} {np.percentile(ok, 95):6.1f} {ok.max():7.1f}"
                + (f"  ({len(a) - len(ok)} missing)" if len(ok) < len(a) else "")
            )
        m = self.pooled_events()
        lines.append(
            f"HS/TO events: F1 {m.f1:.4f} (P {m.precision:.4f}, R {m.recall:.4f}; "
            f"tp {m.tp} fp {m.fp} fn {m.fn}) at ±1 camera frame"
        )
        return "\n".join(lines)


def main_transitions_ns(truth: dict[str, object]) -> list[int]:
    """The true times of the four expected transitions (walk, turn, turn end, stop), without
    the freezes' (a STOP interval that is neither the first nor the last)."""
    intervals = truth["intervals"]
    assert isinstance(intervals, list)
    stop = 0
    out = []
    for i in range(1, len(intervals)):
        inner = (intervals[i - 1]["label"] == stop and i - 1 > 0) or (
            intervals[i]["label"] == stop and i < len(intervals) - 1
        )
        if not inner:
            out.append(int(intervals[i]["start_ns"]))
    return out


def read_truth(raw_trial: Path) -> dict[str, object]:
    """truth.json of a simulated trial."""
    data = json.loads((raw_trial / "truth.json").read_text(encoding="utf-8"))
    assert isinstance(data, dict)
    return data
