"""The trial list of a synced/ folder, as sync's index.parquet records it: one reader for all.

label-qc and build-balanced take their trials from here, so a trial sync listed but whose folder
or sync.json has gone is reported, not silently left out, and crash leftovers (`.T04.old`,
`.T02.x.tmp`) or other folders are never trials. A synced/ without index.parquet (one written
by hand or by an older sync) falls back to the folders named exactly `S<digits>/T<digits>`.
"""

from __future__ import annotations

import math
import re
from dataclasses import dataclass
from pathlib import Path
from typing import Any

import pandas as pd

from walkit_data.contracts import INDEX_FILE, SYNC_FILE
from walkit_data.errors import InputMissingError
from walkit_data.formats import synced as sync_json
from walkit_data.formats.synced import FormatError, ScheduleRow
from walkit_data.sync.errors import SyncError

SUBJECT_NAME = re.compile(r"S\d+")
TRIAL_NAME = re.compile(r"T\d+")
STATUSES = ("ok", "failed", "skipped")
INDEX_COLUMNS = ("subject", "trial", "status")


@dataclass(frozen=True)
class ListedTrial:
    """One trial of synced/: where it is, what sync made of it, and its schedule row."""

    subject: str  # "S01"
    trial: str  # "T01"
    path: Path  # synced/S01/T01
    status: str  # ok | failed | skipped (sync's verdict)
    reasons: str = ""
    circuit: str | None = None
    direction: str | None = None
    speed_mps: float | None = None

    @property
    def name(self) -> str:
        return f"{self.subject}/{self.trial}"

    def problem(self) -> str | None:
        """Why a trial sync made cannot be read now (folder or sync.json gone), else None."""
        if self.status != "ok":
            return None
        if not self.path.is_dir():
            return f"{self.path}: trial folder missing (listed in {INDEX_FILE})"
        if not (self.path / SYNC_FILE).is_file():
            return f"{self.path / SYNC_FILE}: missing"
        return None


def _text(value: Any) -> str | None:
    if value is None or (isinstance(value, float) and math.isnan(value)):
        return None
    return str(value)


def _speed(value: Any) -> float | None:
    try:
        speed = float(value)
    except (TypeError, ValueError):
        return None
    return None if math.isnan(speed) else speed


def read_synced_index(synced: Path) -> list[ListedTrial]:
    """Every trial of a synced/ folder, sorted by subject and trial.

    Args:
        synced: the synced/ folder written by `walkit-data sync`.

    Returns:
        One entry per trial index.parquet lists (or, without an index, per `S*/T*` folder).

    Raises:
        InputMissingError: synced/ does not exist.
        SyncError: index.parquet is unreadable, lacks a column, or lists a malformed row.
    """
    synced = Path(synced)
    if not synced.is_dir():
        raise InputMissingError(
            "synced folder not found: run `walkit-data sync` first", path=synced
        )
    path = synced / INDEX_FILE
    if not path.exists():
        return _from_folders(synced)
    try:
        index = pd.read_parquet(path)
    except Exception as exc:  # pyarrow raises its own types for a corrupt file
        raise SyncError(f"unreadable Parquet ({exc}); rerun `walkit-data sync`", path=path) from exc
    missing = [column for column in INDEX_COLUMNS if column not in index.columns]
    if missing:
        raise SyncError(f"lacks column(s) {', '.join(missing)}", path=path)
    listed: dict[tuple[str, str], ListedTrial] = {}
    for number, row in enumerate(index.to_dict("records")):
        subject, trial, status = (str(row.get(c)) for c in INDEX_COLUMNS)
        if not SUBJECT_NAME.fullmatch(subject) or not TRIAL_NAME.fullmatch(trial):
            raise SyncError(f"row {number}: not a trial name: {subject!r}/{trial!r}", path=path)
        if status not in STATUSES:
            raise SyncError(
                f"row {number} ({subject}/{trial}): unknown status {status!r}", path=path
            )
        if (subject, trial) in listed:
            raise SyncError(f"row {number}: {subject}/{trial} listed twice", path=path)
        listed[subject, trial] = ListedTrial(
            subject,
            trial,
            synced / subject / trial,
            status,
            _text(row.get("reasons")) or "",
            _text(row.get("circuit")),
            _text(row.get("direction")),
            _speed(row.get("speed_mps")),
        )
    return _sorted(listed.values())


def _from_folders(synced: Path) -> list[ListedTrial]:
    found = []
    for subject in synced.iterdir():
        if not (subject.is_dir() and SUBJECT_NAME.fullmatch(subject.name)):
            continue
        for trial in subject.iterdir():
            if not (trial.is_dir() and TRIAL_NAME.fullmatch(trial.name)):
                continue
            schedule = _schedule_of(trial)
            found.append(
                ListedTrial(
                    subject.name,
                    trial.name,
                    trial,
                    "ok",
                    circuit=None if schedule is None else schedule.circuit,
                    direction=None if schedule is None else schedule.direction,
                    speed_mps=None if schedule is None else _speed(schedule.speed_mps),
                )
            )
    return _sorted(found)


def _schedule_of(trial: Path) -> ScheduleRow | None:
    """The schedule row sync.json records; None where it cannot be read (the stage reading the
    trial reports its sync.json)."""
    try:
        return sync_json.load(trial).schedule
    except FormatError:
        return None


def _sorted(trials: Any) -> list[ListedTrial]:
    return sorted(trials, key=lambda t: (int(t.subject[1:]), int(t.trial[1:])))
