"""Apply a person's corrections (review.json) to the final transitions of a labelled trial.

A correction moves final transition `index` to `t_ns`; its origin becomes `manual` and the
frame labels follow. One that no longer fits the labels (a re-sync changed them) is returned as
a misfit, with the reason, and not applied.
"""

from __future__ import annotations

from dataclasses import dataclass, replace
from typing import Any

import numpy as np
import pandas as pd

from walkit_data.contracts import NS_PER_MS, NS_PER_S
from walkit_data.labelling import intervals
from walkit_data.labelling.labels import TransitionEstimate, TrialLabels, labels_at, with_freezes
from walkit_data.labelling.qc import TRANSITION_NAMES, WARN, Finding
from walkit_data.labelling.sources import LabelSource
from walkit_data.review.corrections import Correction, Review, class_name

MANUAL_ORIGIN = LabelSource.MANUAL
MISFIT_CHECK = "review_correction"


@dataclass(frozen=True)
class AppliedReview:
    """The corrected labels and what happened to each correction."""

    labels: TrialLabels
    applied: list[Correction]
    misfits: list[tuple[Correction, str]]  # with the reason it was not applied


def apply_review(labels: TrialLabels, review: Review | None) -> AppliedReview:
    """Move the final transitions as the review's corrections say, in the file's order.

    A later correction of the same transition supersedes an earlier one. The order is checked
    against the transitions as already corrected: each must stay strictly between its
    neighbours and inside the trial's frames.

    Args:
        labels: from `label_synced`.
        review: the trial's review (None: nothing to apply).

    Returns:
        AppliedReview; `labels` is `labels` itself when nothing was applied.
    """
    if review is None or not review.corrections:
        return AppliedReview(labels, [], [])
    estimates = list(labels.estimates)
    t = labels.labels["t_ns"].to_numpy(np.int64)
    applied: list[Correction] = []
    misfits: list[tuple[Correction, str]] = []
    for correction in review.corrections:
        reason = _misfit(estimates, correction, (int(t[0]), int(t[-1])) if len(t) else None)
        if reason is not None:
            misfits.append((correction, reason))
            continue
        k = correction.index
        estimates[k] = replace(
            estimates[k],
            final_ns=correction.t_ns,
            origin=MANUAL_ORIGIN,
            flags=[flag for flag in estimates[k].flags if flag != "reordered"],
        )
        applied.append(correction)
    if not applied:
        return AppliedReview(labels, [], misfits)
    return AppliedReview(_relabel(labels, estimates), applied, misfits)


def _misfit(
    estimates: list[TransitionEstimate], c: Correction, span: tuple[int, int] | None
) -> str | None:
    if c.index >= len(estimates):
        return f"transition {c.index} does not exist (the trial has {len(estimates)})"
    e = estimates[c.index]
    if (e.from_label, e.to_label) != (c.from_label, c.to_label):
        return (
            f"transition {c.index} is {class_name(e.from_label)}→{class_name(e.to_label)}, "
            f"the correction is for {class_name(c.from_label)}→{class_name(c.to_label)}"
        )
    if span is not None and not span[0] <= c.t_ns <= span[1]:
        return f"{_seconds(c.t_ns, span[0])} is outside the trial's frames"
    origin = span[0] if span is not None else 0
    if c.index > 0 and c.t_ns <= estimates[c.index - 1].final_ns:
        before = estimates[c.index - 1]
        return (
            f"{_seconds(c.t_ns, origin)} is not after transition {c.index - 1} "
            f"({_seconds(before.final_ns, origin)})"
        )
    if c.index + 1 < len(estimates) and c.t_ns >= estimates[c.index + 1].final_ns:
        after = estimates[c.index + 1]
        return (
            f"{_seconds(c.t_ns, origin)} is not before transition {c.index + 1} "
            f"({_seconds(after.final_ns, origin)})"
        )
    return None


def _seconds(t_ns: int, origin: int) -> str:
    return f"{(t_ns - origin) / NS_PER_S:.3f} s"


def _relabel(labels: TrialLabels, estimates: list[TransitionEstimate]) -> TrialLabels:
    """The final label column and the final stream of transitions from `estimates`."""
    frame = labels.labels.copy()
    t = frame["t_ns"].to_numpy(np.int64)
    final = labels_at(
        t,
        np.array([e.final_ns for e in estimates], dtype=np.int64),
        np.array([e.to_label for e in estimates], dtype=np.int64),
        estimates[0].from_label,
    )
    # A freeze (a STOP inside the walk) stays where the labels found it.
    final = with_freezes(t, final, labels.freezes)
    frame["label"] = final.astype(np.int8)
    transitions = labels.transitions.copy()
    final_rows = (
        (transitions["stream"] == "final") & (transitions["index"] < len(estimates))
    ).to_numpy()
    times = transitions["t_ns"].to_numpy(np.int64).copy()
    origins = transitions["origin"].astype(object).to_numpy().copy()
    times[final_rows] = [e.final_ns for e in estimates]
    origins[final_rows] = [e.origin for e in estimates]
    transitions["t_ns"] = times
    transitions["origin"] = pd.array(origins, dtype="string")
    transitions = intervals.manual_intervals(transitions, estimates)  # manual: ±1 frame
    return replace(labels, labels=frame, transitions=transitions, estimates=estimates)


def review_record(review: Review | None, result: AppliedReview, t0_ns: int) -> dict[str, Any]:
    """The report's view of a trial's review: status, note, each change and each misfit."""
    if review is None:
        return {"status": None}

    def change(c: Correction) -> dict[str, Any]:
        return {
            "index": c.index,
            "name": TRANSITION_NAMES[c.index] if c.index < len(TRANSITION_NAMES) else None,
            "from_label": c.from_label,
            "to_label": c.to_label,
            "t_s": round((c.t_ns - t0_ns) / NS_PER_S, 3),
            "shift_ms": round((c.t_ns - c.previous_t_ns) / NS_PER_MS, 1),
            "author": c.author,
            "at": c.at,
            "note": c.note,
        }

    return {
        "status": review.status,
        "note": review.note,
        "version": review.version,
        "changes": [change(c) for c in result.applied],
        "misfits": [{**change(c), "reason": reason} for c, reason in result.misfits],
    }


def misfit_findings(result: AppliedReview) -> list[Finding]:
    """One WARN finding per correction that was not applied."""
    return [
        Finding(
            MISFIT_CHECK,
            WARN,
            f"correction of transition {c.index} by {c.author or 'unknown'} not applied: {reason}",
            {"index": c.index, "t_ns": c.t_ns, "author": c.author, "reason": reason},
        )
        for c, reason in result.misfits
    ]
