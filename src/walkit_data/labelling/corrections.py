"""Apply a person's corrections (review.json) to the final transitions of a labelled trial.

review.json keeps every correction in the order it was made (the page's and ELAN's alike); the
last one of each transition says where the person wants it. Applied, it moves final transition
`index` to `t_ns`, its origin becomes `manual` and the frame labels follow. A last correction
that no longer fits the labels (a re-sync changed them) is returned as a misfit, with the
reason, and not applied: the transition keeps its automatic time (an earlier step the person
replaced is never used instead).
"""

from __future__ import annotations

from dataclasses import dataclass, replace
from typing import Any

import numpy as np
import pandas as pd

from walkit_data.contracts import NS_PER_MS, NS_PER_S
from walkit_data.formats.review import Correction, Review, class_name
from walkit_data.labelling import intervals
from walkit_data.labelling.labels import TransitionEstimate, TrialLabels, labels_at, with_freezes
from walkit_data.labelling.qc import TRANSITION_NAMES, WARN, Finding
from walkit_data.labelling.sources import LabelSource

MANUAL_ORIGIN = LabelSource.MANUAL
MISFIT_CHECK = "review_correction"
REVIEWED = "REVIEWED"  # a person looked and accepted the trial (beside PASS/WARN/FAIL)
REJECTED = "REJECTED"  # a person looked and left the trial out of the dataset
REVIEW_STATES = {"accepted": REVIEWED, "rejected": REJECTED}


@dataclass(frozen=True)
class AppliedReview:
    """The corrected labels and what happened to each correction."""

    labels: TrialLabels
    applied: list[Correction]  # every step of each transition whose last correction applied
    misfits: list[tuple[Correction, str]]  # last corrections not applied, with the reason
    automatic_ns: dict[int, int]  # each final transition's time before the review, by index


def apply_review(labels: TrialLabels, review: Review | None) -> AppliedReview:
    """Move each corrected final transition to the time of its last correction.

    The last corrections are checked together, against the transitions as corrected: each must
    name an existing transition with its classes, lie inside the trial's frames and stay
    strictly between its neighbours. Where two crossing corrections conflict, the one made later
    (further down the file) is the misfit.

    Args:
        labels: from `label_synced`.
        review: the trial's review (None: nothing to apply).

    Returns:
        AppliedReview; `labels` is `labels` itself when nothing was applied.
    """
    automatic = {e.index: e.final_ns for e in labels.estimates}
    if review is None or not review.corrections:
        return AppliedReview(labels, [], [], automatic)
    estimates = list(labels.estimates)
    t = labels.labels["t_ns"].to_numpy(np.int64)
    span = (int(t[0]), int(t[-1])) if len(t) else None
    origin = span[0] if span is not None else 0
    position = {c.index: number for number, c in enumerate(review.corrections)}  # of the last
    last = {c.index: c for c in review.corrections}
    reasons: dict[int, str] = {}
    for index, c in last.items():
        reason = _structural_misfit(estimates, c, span)
        if reason is not None:
            reasons[index] = reason
    while True:
        taken = {index: c for index, c in last.items() if index not in reasons}
        times = [taken[e.index].t_ns if e.index in taken else e.final_ns for e in estimates]
        crossing = _crossing(times, taken, position, origin)
        if not crossing:
            break
        reasons.update(crossing)
    for index, c in taken.items():
        estimates[index] = replace(
            estimates[index],
            final_ns=c.t_ns,
            origin=MANUAL_ORIGIN,
            flags=[flag for flag in estimates[index].flags if flag != "reordered"],
        )
    applied = [c for c in review.corrections if c.index in taken]
    misfits = [
        (last[index], reasons[index])
        for index in sorted(reasons, key=lambda index: position[index])
    ]
    if not taken:
        return AppliedReview(labels, [], misfits, automatic)
    return AppliedReview(_relabel(labels, estimates), applied, misfits, automatic)


def _structural_misfit(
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
    return None


def _crossing(
    times: list[int], taken: dict[int, Correction], position: dict[int, int], origin: int
) -> dict[int, str]:
    """The corrections that leave two neighbouring transitions out of order, with the reason:
    of a pair, the corrected one, or of two corrected ones the one made later."""
    out: dict[int, str] = {}
    for k in range(1, len(times)):
        if times[k] > times[k - 1] or not ({k - 1, k} & taken.keys()):
            continue
        if k - 1 in taken and k in taken:
            later = k if position[k] > position[k - 1] else k - 1
        else:
            later = k if k in taken else k - 1
        if later == k:
            out[k] = (
                f"{_seconds(times[k], origin)} is not after transition {k - 1} "
                f"({_seconds(times[k - 1], origin)})"
            )
        else:
            out[k - 1] = (
                f"{_seconds(times[k - 1], origin)} is not before transition {k} "
                f"({_seconds(times[k], origin)})"
            )
    return out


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
    """The report's view of a trial's review: status, note, each step of each corrected
    transition in the order made (`shift_ms`: that step's move, `net_ms`: where it leaves the
    transition from its automatic time), the misfits, and `state` (`REVIEWED` when accepted,
    `REJECTED` when rejected, else absent)."""
    if review is None:
        return {"status": None}

    def change(c: Correction) -> dict[str, Any]:
        automatic = result.automatic_ns.get(c.index)
        return {
            "index": c.index,
            "name": TRANSITION_NAMES[c.index] if c.index < len(TRANSITION_NAMES) else None,
            "from_label": c.from_label,
            "to_label": c.to_label,
            "t_s": round((c.t_ns - t0_ns) / NS_PER_S, 3),
            "shift_ms": round((c.t_ns - c.previous_t_ns) / NS_PER_MS, 1),
            "net_ms": None if automatic is None else round((c.t_ns - automatic) / NS_PER_MS, 1),
            "author": c.author,
            "at": c.at,
            "note": c.note,
        }

    record: dict[str, Any] = {
        "status": review.status,
        "note": review.note,
        "version": review.version,
        "changes": [change(c) for c in result.applied],
        "misfits": [{**change(c), "reason": reason} for c, reason in result.misfits],
    }
    state = REVIEW_STATES.get(review.status)
    if state is not None:
        record["state"] = state
    return record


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
