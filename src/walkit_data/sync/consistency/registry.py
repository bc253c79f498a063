"""The check registry `CHECKS`, and a trial's verdicts settled, refused or written to sync.json."""

from __future__ import annotations

from collections.abc import Callable, Iterable, Mapping, Sequence
from dataclasses import dataclass
from enum import StrEnum
from pathlib import Path
from typing import Any

from walkit_data.sync.consistency.model import (
    LIMITS,
    ConsistencyError,
    Limits,
    Status,
    TrialStreams,
    Verdict,
)
from walkit_data.sync.consistency.odometry import check_odometry
from walkit_data.sync.consistency.turn import check_turn
from walkit_data.sync.consistency.walking import check_walking


class Scope(StrEnum):
    """What a check looks at: one trial's streams, or every trial's evidence."""

    TRIAL = "trial"
    ACQUISITION = "acquisition"


@dataclass(frozen=True)
class Check:
    """One registered check: its name (sync.json, acquisition.toml waivers), scope, limits."""

    name: str
    scope: Scope
    summary: str
    limits: tuple[str, ...]
    func: Callable[[TrialStreams, Limits], Verdict] | None = None  # trial checks


CHECKS: tuple[Check, ...] = (
    Check(
        "odometry", Scope.TRIAL, "the odometry follows the velocity commands",
        ("speed_ratio", "min_correlation", "lag_s", "max_lead_s", "walker_moving_mps"),
        check_odometry,
    ),
    Check(
        "turn", Scope.TRIAL, "the pelvis turns as the odometry, the odometry as the circuit",
        ("pelvis_vs_odometry_deg", "odometry_vs_circuit_deg", "pelvis_vs_circuit_deg",
         "turning_deg", "radius_ratio", "turning_rate_fraction", "yaw_window_s", "min_span_s"),
        check_turn,
    ),
    Check(
        "walking", Scope.TRIAL, "the suit walks while the walker drives and stands while it stands",
        ("walker_moving_mps", "walker_still_mps", "walker_still_rad_s", "suit_standing_mps",
         "suit_walking_mps", "response_s", "smoothing_s", "standing_while_moving_s",
         "walking_while_standing_s"),
        check_walking,
    ),
    Check(
        "recording_date", Scope.ACQUISITION,
        "the recording date after the trigger agrees with the session's",
        ("recording_date_s", "session_min_trials"),
    ),
)  # fmt: skip
CHECK_NAMES: tuple[str, ...] = tuple(check.name for check in CHECKS)
_BY_NAME = {check.name: check for check in CHECKS}


def settle(verdict: Verdict, waivers: Mapping[str, str]) -> Verdict:
    """The verdict with the lab's waiver applied: a waived contradiction lets the trial through."""
    reason = waivers.get(verdict.check)
    if reason is None:
        return verdict
    status = Status.WAIVED if verdict.status is Status.CONTRADICTION else verdict.status
    return Verdict(verdict.check, status, verdict.evidence, verdict.message, reason)


def refusal(verdicts: Iterable[Verdict], trial: str) -> str | None:
    """The one line that refuses the trial (its first contradiction), None when none is left."""
    contradictions = [v for v in verdicts if v.status is Status.CONTRADICTION]
    if not contradictions:
        return None
    first = contradictions[0]
    also = ""
    if len(contradictions) > 1:
        others = ", ".join(v.check for v in contradictions[1:])
        also = f"; {others} also disagree{'s' if len(contradictions) == 2 else ''}"
    hint = f'if the lab knows better: acquisition.toml [sync.waive."{trial}"] {first.check} = "why"'
    return f"{first.message} ({hint}{also})"


def check_trial(
    streams: TrialStreams, waivers: Mapping[str, str], *, where: Path | str | None = None
) -> list[dict[str, Any]]:
    """Run every trial check of the registry on one trial (sync's read pass).

    Args:
        streams: the trial's streams.
        waivers: check name -> the lab's reason, for this trial.
        where: the raw trial, for the error.

    Returns:
        Each check's verdict as JSON, in registry order (the trial cache keeps them).

    Raises:
        ConsistencyError: a contradiction the lab did not waive.
    """
    verdicts = [
        settle(check.func(streams, LIMITS), waivers) for check in CHECKS if check.func is not None
    ]
    reason = refusal(verdicts, streams.trial)
    if reason is not None:
        raise ConsistencyError(reason, path=where, trial=streams.trial)
    return [{"check": v.check, **v.to_json()} for v in verdicts]


def section(
    trial_verdicts: Sequence[Mapping[str, Any]], recording_date: Mapping[str, Any] | None
) -> dict[str, Any]:
    """sync.json `consistency`: check name -> status, message, waiver, evidence, limits.

    Args:
        trial_verdicts: `check_trial`'s output (from the trial cache).
        recording_date: the recording date check's verdict as JSON, None when it did not run.
    """
    records = {str(v["check"]): {k: val for k, val in v.items() if k != "check"}
               for v in trial_verdicts}  # fmt: skip
    if recording_date is not None:
        records["recording_date"] = dict(recording_date)
    out: dict[str, Any] = {}
    for name in CHECK_NAMES:
        if name in records:
            out[name] = {**records[name], "limits": LIMITS.of(_BY_NAME[name].limits)}
    return out


def waiver_warnings(consistency: Mapping[str, Mapping[str, Any]]) -> list[str]:
    """A warning per waived contradiction (the QC report shows sync's warnings)."""
    return [
        f"consistency check {name} waived by acquisition.toml [sync.waive]: {record['waiver']} "
        f"(it found: {record['message']})"
        for name, record in consistency.items()
        if record.get("status") == Status.WAIVED
    ]
