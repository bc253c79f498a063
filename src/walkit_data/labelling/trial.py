"""Reading one synced trial for labelling: sync's reader (`walkit_data.sync.files`), its errors
given as labelling's."""

from __future__ import annotations

from pathlib import Path

from walkit_data.formats.synced import SyncRecord
from walkit_data.labelling.errors import LabellingError
from walkit_data.sync.files import SyncedFileError, SyncedTrial
from walkit_data.sync.files import read_sync_json as _read_sync_json
from walkit_data.sync.files import read_synced_trial as _read_synced_trial

__all__ = ["SyncedTrial", "read_sync_json", "read_synced_trial"]


def read_sync_json(trial_dir: Path) -> SyncRecord:
    """sync.json of one synced trial folder.

    Raises:
        LabellingError: it is missing, unreadable, not a JSON object or holds a key of the
            wrong type.
    """
    try:
        return _read_sync_json(Path(trial_dir))
    except SyncedFileError as exc:
        raise LabellingError(exc.reason, path=exc.path, trial=exc.trial) from exc


def read_synced_trial(trial_dir: Path) -> SyncedTrial:
    """Read frames, events, Xsens samples and sync.json of one synced trial.

    Args:
        trial_dir: a synced trial folder (synced/S01/T01).

    Returns:
        The checked SyncedTrial; frames and events sorted by time.

    Raises:
        LabellingError: a file is missing, unreadable or lacks a needed column (xsens.parquet
            is needed when sync.json records an Xsens clock, `xsens_start_ns`).
    """
    try:
        return _read_synced_trial(Path(trial_dir))
    except SyncedFileError as exc:
        raise LabellingError(exc.reason, path=exc.path, trial=exc.trial) from exc
