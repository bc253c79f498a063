"""Source names of subjects and trials mapped to canonical `S01`/`T01`: the digits decide.

`Participant_1`, `P01`, `subject1`, `S1` are all S01; `Trial_1`, `T1`, `1` are all T01. A name with
no number, or with several (`Trial_1_v2`), is refused rather than guessed, and so are two sources
that map to one canonical name. A schedule row matches the trial whose number its `trial` names.
"""

from __future__ import annotations

import re
from collections.abc import Iterable, Mapping
from dataclasses import dataclass, replace
from pathlib import Path
from typing import Final

from walkit_data.contracts import subject_id, trial_id
from walkit_data.errors import WalkitError
from walkit_data.lab_text import TextFormat
from walkit_data.protocols import TrialSpec, load_schedule

__all__ = [
    "CanonicalSchedule",
    "NamingError",
    "ScheduleError",
    "canonical_subject",
    "canonical_trial",
    "check_unique",
    "read_canonical_schedule",
    "unmatched_reasons",
]

_NUMBER: Final = re.compile(r"\d+")


class NamingError(WalkitError):
    """A subject or trial name that maps to no canonical name, or two that map to one."""


class ScheduleError(WalkitError):
    """A schedule that cannot be matched to its trials (no rows, unknown circuit, doubles)."""


def _number(name: str) -> int | None:
    numbers = _NUMBER.findall(name)
    if len(numbers) != 1 or int(numbers[0]) < 1:
        return None
    return int(numbers[0])


def canonical_subject(name: str) -> str | None:
    """`S01` for `Participant_1`, `P01`, `subject1`, `S1`; None without exactly one number."""
    number = _number(name)
    return None if number is None else subject_id(number)


def canonical_trial(name: str) -> str | None:
    """`T01` for `Trial_1`, `T1`, `1`, `trial01`; None without exactly one number."""
    number = _number(name)
    return None if number is None else trial_id(number)


def check_unique(sources: Iterable[tuple[str, str]], *, what: str, path: Path | str) -> None:
    """Refuse two sources with one canonical name (pairs of source, canonical).

    Raises:
        NamingError: Naming both sources and the name they share.
    """
    seen: dict[str, str] = {}
    for source, canonical in sources:
        if canonical in seen and seen[canonical] != source:
            raise NamingError(
                f"{what} {seen[canonical]!r} and {source!r} both map to {canonical}: "
                "rename one (the number in the name decides the canonical name)",
                path=path,
            )
        seen[canonical] = source


@dataclass(frozen=True)
class CanonicalSchedule:
    """A subject's schedule keyed by canonical trial, with the names and lines the lab wrote."""

    rows: dict[str, TrialSpec]  # canonical trial -> its row (`trial` set to the canonical name)
    written: dict[str, str]  # canonical trial -> the trial as its row names it (`Trial_2`)
    lines: dict[str, int]  # canonical trial -> the row's line in the file
    text_format: TextFormat  # how the file's text was read (BOM, separator, decimal mark)

    def row_name(self, canonical: str) -> str:
        """A row as messages name it: `'Trial_2' (line 3)`."""
        return f"{self.written[canonical]!r} (line {self.lines[canonical]})"


def read_canonical_schedule(path: Path, circuits: Iterable[str]) -> CanonicalSchedule:
    """A subject's schedule keyed by canonical trial (`T01`), rows checked.

    Args:
        path: The schedule.csv.
        circuits: The circuit names the acquisition's protocol knows.

    Returns:
        The rows by canonical trial, the names and lines they were written with, the format.

    Raises:
        ScheduleError: No rows, a row naming no trial number, two rows for one trial, or a
            circuit the protocol does not know.
        WalkitError: An unreadable schedule (read_schedule).
    """
    known = set(circuits)
    rows: dict[str, TrialSpec] = {}
    written: dict[str, str] = {}
    lines: dict[str, int] = {}
    read = load_schedule(path)
    if not read.specs:
        raise ScheduleError("schedule has no rows", path=path)
    for line, spec in zip(read.lines, read.specs, strict=True):
        canonical = canonical_trial(spec.trial)
        if canonical is None:
            raise ScheduleError(
                f"line {line}: trial {spec.trial!r} names no single trial number", path=path
            )
        if canonical in rows:
            raise ScheduleError(
                f"line {line}: trial {spec.trial!r} is trial {written[canonical]!r} again "
                f"({canonical})",
                path=path,
            )
        if spec.circuit not in known:
            raise ScheduleError(
                f"line {line}: unknown circuit {spec.circuit!r} (the protocol has "
                f"{', '.join(sorted(known))})",
                path=path,
            )
        rows[canonical] = replace(spec, trial=canonical)
        written[canonical] = spec.trial
        lines[canonical] = line
    return CanonicalSchedule(rows, written, lines, read.text_format)


def unmatched_reasons(
    schedule: CanonicalSchedule, trials: Mapping[str, str], path: Path, where: str
) -> tuple[dict[str, str], dict[str, str]]:
    """What does not pair between a schedule and the trials found, each reason naming both as
    the lab wrote them (`row 'Trial_2' (line 3) of .../schedule.csv matches no trial folder of
    raw/Participant_1.zip (trials: Trial_1)`).

    Args:
        schedule: the subject's schedule.
        trials: canonical trial -> source name of the trials found.
        path: The schedule file, for messages.
        where: The subject's folder or export as raw/ holds it, for messages.

    Returns:
        (trials no row matches, rows no trial matches), each canonical trial -> reason.
    """
    listed = ", ".join(schedule.written[c] for c in sorted(schedule.rows)) or "none"
    found = ", ".join(trials[c] for c in sorted(trials)) or "none"
    lone_trials = {
        canonical: f"no row of {path} matches trial {source!r} ({canonical}; rows: {listed})"
        for canonical, source in trials.items()
        if canonical not in schedule.rows
    }
    lone_rows = {
        canonical: f"row {schedule.row_name(canonical)} of {path} matches no trial folder of "
        f"{where} (trials: {found})"
        for canonical in schedule.rows
        if canonical not in trials
    }
    return lone_trials, lone_rows
