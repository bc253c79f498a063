"""Reading one synced trial (DESIGN.md 3.2): the columns labelling needs, validated at the edge."""

from __future__ import annotations

import json
from dataclasses import dataclass
from pathlib import Path
from typing import Any

import pandas as pd

from walkit_data.contracts import (
    CONTACT_COLUMNS,
    EVENTS_FILE,
    FRAMES_FILE,
    SYNC_FILE,
    XSENS_FILE,
)
from walkit_data.labelling.errors import LabellingError

FRAMES_NEEDED: tuple[str, ...] = ("frame_index", "t_ns", "v_ref", "w_ref")
EVENTS_NEEDED: tuple[str, ...] = ("source", "kind", "t_ns", "value")
XSENS_NEEDED: tuple[str, ...] = ("t_ns", *CONTACT_COLUMNS)


@dataclass(frozen=True)
class SyncedTrial:
    """The parts of a synced trial folder that labelling reads."""

    path: Path
    subject: str
    trial: str
    frames: pd.DataFrame
    events: pd.DataFrame
    xsens: pd.DataFrame | None  # None when the trial has no Xsens recording
    sync: dict[str, Any]

    @property
    def name(self) -> str:
        return f"{self.subject}/{self.trial}"

    @property
    def direction(self) -> str | None:
        schedule = self.sync.get("schedule") or {}
        direction = schedule.get("direction")
        return str(direction) if direction in ("right", "left") else None


def _read_parquet(path: Path, needed: tuple[str, ...], trial: str) -> pd.DataFrame:
    if not path.is_file():
        raise LabellingError("missing (run `walkit-data sync`)", path=path, trial=trial)
    try:
        frame = pd.read_parquet(path)
    except (OSError, ValueError) as exc:  # pyarrow's errors derive from these
        raise LabellingError(f"unreadable Parquet: {exc}", path=path, trial=trial) from exc
    missing = [column for column in needed if column not in frame.columns]
    if missing:
        raise LabellingError(f"lacks column(s) {', '.join(missing)}", path=path, trial=trial)
    return frame


def read_sync_json(trial_dir: Path) -> dict[str, Any]:
    """sync.json of one synced trial folder.

    Raises:
        LabellingError: it is missing, unreadable or not a JSON object.
    """
    name = f"{trial_dir.parent.name}/{trial_dir.name}"
    sync_path = trial_dir / SYNC_FILE
    if not sync_path.is_file():
        raise LabellingError("missing (run `walkit-data sync`)", path=sync_path, trial=name)
    try:
        sync = json.loads(sync_path.read_text(encoding="utf-8"))
    except (OSError, ValueError) as exc:
        raise LabellingError(f"unreadable JSON: {exc}", path=sync_path, trial=name) from exc
    if not isinstance(sync, dict):
        raise LabellingError("not a JSON object", path=sync_path, trial=name)
    return sync


def read_synced_trial(trial_dir: Path) -> SyncedTrial:
    """Read frames, events, Xsens samples and sync.json of one synced trial.

    Args:
        trial_dir: a synced trial folder (synced/S01/T01).

    Returns:
        The validated SyncedTrial; frames and events sorted by time.

    Raises:
        LabellingError: a file is missing, unreadable or lacks a needed column (xsens.parquet
            is needed when sync.json records an Xsens clock, `xsens_start_ns`).
    """
    trial_dir = Path(trial_dir)
    name = f"{trial_dir.parent.name}/{trial_dir.name}"
    sync = read_sync_json(trial_dir)
    frames = _read_parquet(trial_dir / FRAMES_FILE, FRAMES_NEEDED, name)
    events = _read_parquet(trial_dir / EVENTS_FILE, EVENTS_NEEDED, name)
    xsens_path = trial_dir / XSENS_FILE
    # sync.json holds an Xsens clock model when sync aligned one: its samples are then required,
    # not silently replaced by the JOY/VEL fallback labels.
    xsens_synced = sync.get("xsens_start_ns") is not None
    if xsens_synced or xsens_path.is_file():
        xsens: pd.DataFrame | None = _read_parquet(xsens_path, XSENS_NEEDED, name)
    else:
        xsens = None
    if len(frames) == 0:
        raise LabellingError("holds no camera frame", path=trial_dir / FRAMES_FILE, trial=name)
    frames = frames.sort_values("t_ns", kind="stable").reset_index(drop=True)
    events = events.sort_values("t_ns", kind="stable").reset_index(drop=True)
    if xsens is not None:
        xsens = xsens.sort_values("t_ns", kind="stable").reset_index(drop=True)
    return SyncedTrial(
        path=trial_dir,
        subject=str(sync.get("subject") or trial_dir.parent.name),
        trial=str(sync.get("trial") or trial_dir.name),
        frames=frames,
        events=events,
        xsens=xsens,
        sync=sync,
    )
