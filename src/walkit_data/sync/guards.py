"""Plausibility guards: an Xsens recording that cannot belong to its trial fails the trial.

A real MVNX from another recording, or one cut short, used to be absorbed by the clock fit as
an impossible drift (hundreds of thousands of ppm): labels built on it look fine and are wrong.
Two guards refuse it, each with one line naming the file, unless the user accepts it:

- duration: the recording's length (frames / rate) against the trial's trigger span, or the
  walker recording's span from the start trigger (from its first message without one) when a
  trigger is missing. The allowance is the larger of 2 % of that span and 1 s: 1 s covers the
  hand-stopped ends and the post-roll of a short trial, 2 % the same slack on a long one (a
  WALKit trial lasts 25-40 s, so 1 s rules there). A recording the reader found truncated is
  only known to last at least as long as what it kept, so only its being too long counts.
  Accepted with `--allow-duration-mismatch`, which also stops the stop edge bounding the drift
  (the recording did not end on it).
- drift: the suit's crystal is within +-50 ppm; beyond +-200 ppm the evidence is another
  recording's. With a stop trigger the frame count alone decides (the suit stops on the edge,
  so 0.5 s missing from a 27 s trial is -18 500 ppm): this catches a recording of similar
  length that the duration allowance lets through. Accepted with `--allow-clock-drift-ppm N`.

Both are recorded in sync.json `guards`.
"""

from __future__ import annotations

from dataclasses import dataclass
from typing import Any

from walkit_data.contracts import NS_PER_S
from walkit_data.formats.synced import DurationCheck, GuardsRecord
from walkit_data.sync.clock import ClockSolution, TrialEvidence, stop_bounds_ppm
from walkit_data.sync.errors import GuardError

MAX_DRIFT_PPM = 200.0  # 4x the suit's +-50 ppm specification
DURATION_TOLERANCE_FRACTION = 0.02
DURATION_TOLERANCE_S = 1.0
DRIFT_HINT = "--allow-clock-drift-ppm N accepts it"
DURATION_HINT = "--allow-duration-mismatch accepts it"


@dataclass(frozen=True)
class GuardOptions:
    """What the user accepts beyond the plausible (CLI options, recorded in sync.json)."""

    max_drift_ppm: float = MAX_DRIFT_PPM
    allow_duration_mismatch: bool = False

    @classmethod
    def from_options(cls, options: dict[str, Any]) -> GuardOptions:
        """From a sync job's options dict (defaults for keys it lacks)."""
        return cls(
            max_drift_ppm=float(options.get("max_drift_ppm", MAX_DRIFT_PPM)),
            allow_duration_mismatch=bool(options.get("allow_duration_mismatch", False)),
        )


# DurationCheck is sync.json's `guards.duration` record (walkit_data.formats.synced).


def _seconds(value: float) -> str:
    return f"{value:.1f} s" if abs(value) >= 1.0 else f"{value:.3f} s"


def allowance_s(reference_s: float) -> float:
    """How far the recording's length may differ from the trial's: the larger allowance."""
    return max(DURATION_TOLERANCE_FRACTION * reference_s, DURATION_TOLERANCE_S)


def _reference(evidence: TrialEvidence) -> tuple[str, float] | None:
    start, stop = evidence.trigger_start_ns, evidence.trigger_stop_ns
    if start is not None and stop is not None and stop > start:
        return "trigger span", (stop - start) / NS_PER_S
    last = evidence.walker_last_ns
    if last is None:
        return None
    if start is not None and last > start:
        name = "recording's span from the start trigger (no stop trigger)"
        return name, (last - start) / NS_PER_S
    first = evidence.walker_first_ns
    if first is not None and last > first:
        return "recording's span (no trigger)", (last - first) / NS_PER_S
    return None


def check_duration(evidence: TrialEvidence, options: GuardOptions) -> DurationCheck | None:
    """Compare the Xsens recording's length with the trial's.

    Args:
        evidence: the trial's evidence (frames, rate, triggers, walker span, files).
        options: what the user accepts.

    Returns:
        The comparison, or None when the trial has no span to compare with.

    Raises:
        GuardError: the lengths differ beyond the allowance and the option does not accept it.
    """
    reference = _reference(evidence)
    if reference is None or evidence.rate_hz <= 0:
        return None
    name, reference_s = reference
    xsens_s = evidence.n_frames / evidence.rate_hz
    mismatch = xsens_s - reference_s
    allowed = allowance_s(reference_s)
    one_sided = evidence.mvnx_truncated
    within = mismatch <= allowed if one_sided else abs(mismatch) <= allowed
    if not within and not options.allow_duration_mismatch:
        cut = (
            "truncated, yet longer than the trial: another recording?"
            if one_sided
            else ("another recording, or cut?")
        )
        raise GuardError(
            f"{evidence.xsens_file or 'the Xsens recording'} lasts {_seconds(xsens_s)} but "
            f"the trial's {name} is {_seconds(reference_s)}: {cut} ({DURATION_HINT})",
            trial=evidence.key,
        )
    return DurationCheck(
        xsens_s=xsens_s,
        reference=name,
        reference_s=reference_s,
        mismatch_s=mismatch,
        allowance_s=allowed,
        one_sided=one_sided,
        within=within,
        accepted_by_option=not within,
    )


def check_stop_drift(evidence: TrialEvidence, options: GuardOptions) -> None:
    """Refuse a trial whose stop edge allows no plausible drift (before any clock is solved).

    Raises:
        GuardError: every drift the stop trigger allows is beyond `options.max_drift_ppm`.
    """
    bounds = stop_bounds_ppm(evidence)
    if bounds is None:
        return
    lo, hi = bounds
    limit = options.max_drift_ppm
    if hi >= -limit and lo <= limit:
        return
    assert evidence.trigger_start_ns is not None and evidence.trigger_stop_ns is not None
    span = (evidence.trigger_stop_ns - evidence.trigger_start_ns) / NS_PER_S
    nearest = lo if lo > limit else hi
    raise GuardError(
        f"{evidence.xsens_file or 'the Xsens recording'}: {evidence.n_frames} frames at "
        f"{evidence.rate_hz:g} Hz in a {span:.2f} s trigger span mean an Xsens clock drift of "
        f"{nearest:+.0f} ppm, beyond +-{limit:g} ppm (the suit's is within +-50): another "
        f"recording, or cut? ({DRIFT_HINT}; --allow-duration-mismatch ignores the stop edge)",
        trial=evidence.key,
    )


def check_drift(evidence: TrialEvidence, solution: ClockSolution, options: GuardOptions) -> None:
    """Refuse a solved clock whose drift is beyond the plausible.

    Raises:
        GuardError: |drift| beyond `options.max_drift_ppm`.
    """
    ppm = solution.model.xsens_clock_ppm
    limit = options.max_drift_ppm
    if abs(ppm) <= limit:
        return
    source = "the stop trigger" if stop_bounds_ppm(evidence) is not None else "the motion fit"
    raise GuardError(
        f"{evidence.xsens_file or 'the Xsens recording'}: Xsens clock drift {ppm:+.0f} ppm "
        f"(from {source}) is beyond +-{limit:g} ppm (the suit's is within +-50): another "
        f"recording, or cut? ({DRIFT_HINT})",
        trial=evidence.key,
    )


def report(
    options: GuardOptions, duration: DurationCheck | None, solution: ClockSolution
) -> GuardsRecord:
    """sync.json `guards`: the limits in force and what each guard measured.

    Args:
        options: the limits.
        duration: the read pass's length check, None when nothing compared.
        solution: the trial's clock.
    """
    return GuardsRecord(
        max_drift_ppm=options.max_drift_ppm,
        allow_duration_mismatch=options.allow_duration_mismatch,
        drift_ppm=solution.model.xsens_clock_ppm,
        drift_accepted_by_option=abs(solution.model.xsens_clock_ppm) > MAX_DRIFT_PPM,
        duration=duration,
    )
