"""The `recording_date` check (acquisition scope): the MVNX recording dates of a session."""

from __future__ import annotations

from collections.abc import Sequence
from pathlib import Path

import numpy as np

from walkit_data.contracts import NS_PER_MS, NS_PER_S
from walkit_data.sync.clock import TrialEvidence
from walkit_data.sync.consistency.model import LIMITS, Limits, Status, Verdict, _not_applicable


def check_recording_dates(
    evidences: Sequence[TrialEvidence], limits: Limits = LIMITS
) -> dict[str, Verdict]:
    """Each trial's recording date after its start trigger against its session's (subject's).

    The MVNX `recDateMSecsSinceEpoch` is the MVN PC's clock at the recording's start. Over one
    session that clock's offset from the walker's is one constant, plus the software's
    start-up (milliseconds) and the PC clock's drift (under a second over hours). A trial whose
    offset lies seconds or minutes from the session's holds another recording: recordings of
    one session do not overlap, so another trial's starts at least one trial length away.
    The session's offset is the median over the subject's trials within the limit of their
    median; without a majority there, the dates do not share a clock and nothing is judged.

    Args:
        evidences: every trial's evidence (read pass).
        limits: the thresholds.

    Returns:
        Trial key -> its verdict, for every trial given.
    """
    name = "recording_date"
    offsets: dict[str, dict[str, float]] = {}
    verdicts: dict[str, Verdict] = {}
    for e in evidences:
        if e.rec_date_ms is None or e.trigger_start_ns is None:
            reason = "no start trigger"
            if e.rec_date_ms is None:
                reason = "no recording date (recDateMSecsSinceEpoch) in the export"
            verdicts[e.key] = _not_applicable(name, reason)
            continue
        offset_ns = e.rec_date_ms * NS_PER_MS + NS_PER_MS // 2 - e.trigger_start_ns
        offsets.setdefault(e.subject, {})[e.key] = offset_ns / NS_PER_S
    by_key = {e.key: e for e in evidences}
    for subject, trials in offsets.items():
        count = len(trials)
        values = np.asarray(list(trials.values()))
        median = float(np.median(values))
        inliers = [v for v in values if abs(v - median) <= limits.recording_date_s]
        base = {"offset_s": None, "session_offset_s": None, "session_trials": count}
        if count < limits.session_min_trials:
            reason = (
                f"{count} trial{'s' if count != 1 else ''} of {subject} with a recording date "
                f"and a start trigger: too few (< {limits.session_min_trials}) to pool"
            )
            for key, value in trials.items():
                verdicts[key] = _not_applicable(name, reason, {**base, "offset_s": value})
            continue
        if len(inliers) * 2 <= count:
            reason = (
                f"the recording dates of {subject} scatter ({len(inliers)} of {count} within "
                f"{limits.recording_date_s:g} s of their median): they share no clock to judge by"
            )
            for key, value in trials.items():
                verdicts[key] = _not_applicable(name, reason, {**base, "offset_s": value})
            continue
        session = float(np.median(inliers))
        for key, value in trials.items():
            deviation = value - session
            evidence = {
                "offset_s": value,
                "session_offset_s": session,
                "deviation_s": deviation,
                "session_trials": len(inliers),
            }
            if abs(deviation) <= limits.recording_date_s:
                verdicts[key] = Verdict(name, Status.PASS, evidence)
                continue
            e = by_key[key]
            message = (
                f"{_name(e.xsens_file)} starts {value:+.3f} s from the start trigger in "
                f"{_name(e.walker_file)} by its recording date, the other {len(inliers)} trials "
                f"of {subject} {session:+.3f} s: {_duration(deviation)} off the session's MVN "
                f"clock (limit +-{limits.recording_date_s:g} s), another recording, not jitter"
            )
            verdicts[key] = Verdict(name, Status.CONTRADICTION, evidence, message)
    return verdicts


def _name(path: str | None) -> str:
    return Path(path).name if path else "the Xsens recording"


def _duration(seconds: float) -> str:
    value = abs(seconds)
    if value >= 120:
        return f"{value / 60:.1f} min"
    return f"{value:.1f} s"
