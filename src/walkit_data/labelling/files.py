"""Reading what label-qc writes into a synced trial: labels.parquet and transitions.parquet.

Every later stage (build-balanced, the exports, review) reads them here; a trial label-qc has
not labelled is an error naming the command to run, never labelled on the spot.
"""

from __future__ import annotations

from pathlib import Path
from typing import Final

import pandas as pd

from walkit_data.contracts import (
    LABELS_COLUMNS,
    LABELS_FILE,
    TRANSITIONS_COLUMNS,
    TRANSITIONS_FILE,
)
from walkit_data.sync.files import read_checked_parquet, trial_name

LABEL_COMMAND: Final = "walkit-data label-qc synced/"


def read_labels(trial_dir: Path, needed: tuple[str, ...] = LABELS_COLUMNS) -> pd.DataFrame:
    """A trial's labels.parquet (docs/contracts.md), rows as written.

    Args:
        trial_dir: the synced trial folder.
        needed: the columns the caller uses (all of the contract's by default).

    Raises:
        SyncedFileError: missing (the message names `walkit-data label-qc synced/`), unreadable
            or lacking a needed column.
    """
    return read_checked_parquet(
        Path(trial_dir) / LABELS_FILE, needed, trial_name(Path(trial_dir)), command=LABEL_COMMAND
    )


def read_transitions(
    trial_dir: Path, needed: tuple[str, ...] = TRANSITIONS_COLUMNS
) -> pd.DataFrame:
    """A trial's transitions.parquet (docs/contracts.md), rows as written.

    Raises:
        SyncedFileError: missing (the message names `walkit-data label-qc synced/`), unreadable
            or lacking a needed column.
    """
    return read_checked_parquet(
        Path(trial_dir) / TRANSITIONS_FILE,
        needed,
        trial_name(Path(trial_dir)),
        command=LABEL_COMMAND,
    )
