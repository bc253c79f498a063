"""Detected gait events matched one to one against true ones (precision, recall, timing errors)."""

from __future__ import annotations

from dataclasses import dataclass

import numpy as np
import pandas as pd

from walkit_data.labelling.gait.contacts import FEET, IntArray


@dataclass(frozen=True)
class EventMatch:
    """Result of matching detected events against true ones (gaitmap style)."""

    tp: int
    fp: int
    fn: int
    errors_ns: IntArray  # detected - true, for each true positive

    @property
    def precision(self) -> float:
        return self.tp / (self.tp + self.fp) if self.tp + self.fp else 1.0

    @property
    def recall(self) -> float:
        return self.tp / (self.tp + self.fn) if self.tp + self.fn else 1.0

    @property
    def f1(self) -> float:
        p, r = self.precision, self.recall
        return 2 * p * r / (p + r) if p + r else 0.0


def match_times(truth_ns: IntArray, detected_ns: IntArray, tolerance_ns: int) -> EventMatch:
    """One-to-one matching of detected to true times within a tolerance.

    Pairs are taken greedily in order of increasing distance, each true and each detected event
    used at most once: the same result as an optimal assignment for 1-D events when the
    tolerance is below half the spacing of events, and never worse than nearest-neighbour.

    Args:
        truth_ns: true event times.
        detected_ns: detected event times.
        tolerance_ns: largest |detected - true| that still matches.

    Returns:
        EventMatch with tp, fp, fn and the signed errors of the matches.
    """
    truth = np.sort(np.asarray(truth_ns, dtype=np.int64))
    det = np.sort(np.asarray(detected_ns, dtype=np.int64))
    if len(truth) == 0 or len(det) == 0:
        return EventMatch(0, len(det), len(truth), np.zeros(0, dtype=np.int64))
    # Candidate pairs: each detection against its neighbours in truth (searchsorted, no O(n²)).
    pos = np.searchsorted(truth, det)
    pairs: list[tuple[int, int, int]] = []
    for j, p in enumerate(pos):
        lo, hi = max(0, p - 2), min(len(truth), p + 2)
        for i in range(lo, hi):
            d = abs(int(det[j]) - int(truth[i]))
            if d <= tolerance_ns:
                pairs.append((d, i, j))
    pairs.sort()
    used_t: set[int] = set()
    used_d: set[int] = set()
    errors: list[int] = []
    for _, i, j in pairs:
        if i in used_t or j in used_d:
            continue
        used_t.add(i)
        used_d.add(j)
        errors.append(int(det[j]) - int(truth[i]))
    tp = len(used_t)
    return EventMatch(tp, len(det) - tp, len(truth) - tp, np.array(errors, dtype=np.int64))


def evaluate_events(truth: pd.DataFrame, detected: pd.DataFrame, tolerance_ns: int) -> EventMatch:
    """Match detected gait events to true ones per foot and event type, and pool the counts.

    Args:
        truth: columns foot, event, t_ns (truth.json "gait_events").
        detected: columns foot, event, t_ns (from `detect_events`).
        tolerance_ns: matching tolerance (e.g. one camera frame, 33 ms).

    Returns:
        The pooled EventMatch over both feet and both event types.
    """
    tp = fp = fn = 0
    errors: list[IntArray] = []
    for foot in FEET:
        for kind in ("HS", "TO"):
            t = truth.loc[(truth["foot"] == foot) & (truth["event"] == kind), "t_ns"]
            d = detected.loc[(detected["foot"] == foot) & (detected["event"] == kind), "t_ns"]
            m = match_times(
                np.asarray(t, dtype=np.int64), np.asarray(d, dtype=np.int64), tolerance_ns
            )
            tp, fp, fn = tp + m.tp, fp + m.fp, fn + m.fn
            errors.append(m.errors_ns)
    return EventMatch(tp, fp, fn, np.concatenate(errors))
