"""Reading synced/ (docs/contracts.md): the one reader of sync's files, their checks in one place.

label-qc, build-balanced, the exports and review list the trials with `read_synced_index`
(sync/index.py) and open a trial's files here: a missing, unreadable or incomplete file is a
`SyncedFileError` naming the file, the trial and the command that writes it. The camera frames a
row refers to are read with `sync.frames.FrameReader`; review.json with
`formats.review.read_review` (review writes it); labels.parquet and transitions.parquet with
`labelling.files` (label-qc writes them).
"""

from __future__ import annotations

from dataclasses import dataclass
from pathlib import Path
from typing import Final

import pandas as pd

from walkit_data.contracts import (
    CONTACT_COLUMNS,
    EVENTS_FILE,
    FRAMES_FILE,
    XSENS_FILE,
)
from walkit_data.errors import WalkitError
from walkit_data.formats import synced
from walkit_data.formats.synced import SyncRecord
from walkit_data.sync.index import ListedTrial, read_synced_index

__all__ = [
    "EVENTS_NEEDED",
    "FRAMES_NEEDED",
    "SYNC_COMMAND",
    "XSENS_NEEDED",
    "ListedTrial",
    "SyncedFileError",
    "SyncedTrial",
    "read_checked_parquet",
    "read_frames",
    "read_sync_json",
    "read_synced_index",
    "read_synced_trial",
    "trial_name",
]

SYNC_COMMAND: Final = synced.WRITTEN_BY
FRAMES_NEEDED: Final[tuple[str, ...]] = ("frame_index", "t_ns", "v_ref", "w_ref")
EVENTS_NEEDED: Final[tuple[str, ...]] = ("source", "kind", "t_ns", "value")
XSENS_NEEDED: Final[tuple[str, ...]] = ("t_ns", *CONTACT_COLUMNS)


class SyncedFileError(WalkitError):
    """A file of a synced trial is missing, unreadable or lacks a column."""


def trial_name(trial_dir: Path) -> str:
    """`SXX/TYY` of a synced trial folder."""
    return f"{trial_dir.parent.name}/{trial_dir.name}"


def read_checked_parquet(
    path: Path,
    needed: tuple[str, ...],
    trial: str,
    *,
    command: str = SYNC_COMMAND,
    columns: list[str] | None = None,
) -> pd.DataFrame:
    """A Parquet file of a trial, checked to hold the `needed` columns.

    Args:
        path: the file.
        needed: columns it must have.
        trial: `SXX/TYY`, for the message.
        command: the command that writes the file, named when it is missing.
        columns: read only these (None: all).

    Raises:
        SyncedFileError: the file is missing, unreadable or lacks a needed column.
    """
    if not path.is_file():
        raise SyncedFileError(f"missing (run `{command}`)", path=path, trial=trial)
    try:
        frame = pd.read_parquet(path, columns=columns)
    except (OSError, ValueError, KeyError) as exc:  # pyarrow's errors derive from the first two
        raise SyncedFileError(f"unreadable Parquet: {exc}", path=path, trial=trial) from exc
    missing = [column for column in needed if column not in frame.columns]
    if missing:
        raise SyncedFileError(f"lacks column(s) {', '.join(missing)}", path=path, trial=trial)
    return frame


def read_sync_json(trial_dir: Path) -> SyncRecord:
    """A trial's sync.json (`walkit_data.formats.synced`).

    Raises:
        SyncedFileError: missing, unreadable, not a JSON object, or a key of the wrong type.
    """
    try:
        return synced.load(trial_dir)
    except synced.FormatError as exc:
        raise SyncedFileError(exc.reason, path=exc.path, trial=exc.trial) from exc


def read_frames(trial_dir: Path, needed: tuple[str, ...] = FRAMES_NEEDED) -> pd.DataFrame:
    """A trial's frames.parquet with the `needed` columns; rgb_ref/depth_ref are always there
    (None where sync recorded no image), rows as written.

    Raises:
        SyncedFileError: the file is missing, unreadable or lacks a needed column.
    """
    frames = read_checked_parquet(trial_dir / FRAMES_FILE, needed, trial_name(trial_dir))
    for column in ("rgb_ref", "depth_ref"):
        if column not in frames:
            frames[column] = None
    return frames


@dataclass(frozen=True)
class SyncedTrial:
    """The files of one synced trial: frames, events, Xsens samples and sync.json."""

    path: Path
    subject: str
    trial: str
    frames: pd.DataFrame
    events: pd.DataFrame
    xsens: pd.DataFrame | None  # None when the trial has no Xsens recording
    sync: SyncRecord

    @property
    def name(self) -> str:
        return f"{self.subject}/{self.trial}"

    @property
    def direction(self) -> str | None:
        direction = None if self.sync.schedule is None else self.sync.schedule.direction
        return direction if direction in ("right", "left") else None


def _by_time(table: pd.DataFrame) -> pd.DataFrame:
    return table.sort_values("t_ns", kind="stable").reset_index(drop=True)


def read_synced_trial(trial_dir: Path) -> SyncedTrial:
    """Read frames, events, Xsens samples and sync.json of one synced trial.

    Args:
        trial_dir: a synced trial folder (synced/S01/T01).

    Returns:
        The checked SyncedTrial; frames, events and Xsens samples sorted by time.

    Raises:
        SyncedFileError: a file is missing, unreadable or lacks a needed column (xsens.parquet
            is needed when sync.json records an Xsens clock, `xsens_start_ns`), or frames.parquet
            holds no frame.
    """
    trial_dir = Path(trial_dir)
    name = trial_name(trial_dir)
    sync = read_sync_json(trial_dir)
    frames = read_checked_parquet(trial_dir / FRAMES_FILE, FRAMES_NEEDED, name)
    events = read_checked_parquet(trial_dir / EVENTS_FILE, EVENTS_NEEDED, name)
    xsens_path = trial_dir / XSENS_FILE
    # sync.json holds an Xsens clock model when sync aligned one: its samples are then required,
    # not silently replaced by the JOY/VEL fallback labels.
    xsens: pd.DataFrame | None = None
    if sync.xsens_start_ns is not None or xsens_path.is_file():
        xsens = _by_time(read_checked_parquet(xsens_path, XSENS_NEEDED, name))
    if len(frames) == 0:
        raise SyncedFileError("holds no camera frame", path=trial_dir / FRAMES_FILE, trial=name)
    return SyncedTrial(
        path=trial_dir,
        subject=sync.subject or trial_dir.parent.name,
        trial=sync.trial or trial_dir.name,
        frames=_by_time(frames),
        events=_by_time(events),
        xsens=xsens,
        sync=sync,
    )
