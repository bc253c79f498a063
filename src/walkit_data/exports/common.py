"""What both exports share: the trial list, one labelled trial read whole, splits, the extra."""

from __future__ import annotations

import hashlib
from dataclasses import dataclass
from pathlib import Path

import pandas as pd

from walkit_data.contracts import (
    DEFAULT_TEST_SUBJECTS,
    DEFAULT_VAL_SUBJECTS,
    EVENTS_FILE,
    FRAMES_FILE,
    HUB_SPLIT_NAMES,
    LABELS_COLUMNS,
    LABELS_FILE,
    SYNC_FILE,
    TRANSITIONS_FILE,
    XSENS_FILE,
    split_of,
)
from walkit_data.errors import WalkitError
from walkit_data.formats.review import ReviewError
from walkit_data.formats.synced import ScheduleRow
from walkit_data.labelling.files import read_labels, read_transitions
from walkit_data.labelling.stamp import check_labels
from walkit_data.sync.files import ListedTrial, SyncedFileError, SyncedTrial, read_synced_trial

EXPORT_EXTRA = "export"
# How the exports say a package of their extra is missing (`extras.require(..., line=...)`).
EXPORT_MISSING_LINE = "the {module!r} package is missing: install the extra with {install}"


class ExportFailedError(WalkitError):
    """A trial cannot be exported: a synced file is missing, unreadable or inconsistent."""


@dataclass(frozen=True)
class Splits:
    """Subject-wise splits (the reference study's by default): test, validation, the rest train."""

    test_subjects: tuple[int, ...] = DEFAULT_TEST_SUBJECTS
    val_subjects: tuple[int, ...] = DEFAULT_VAL_SUBJECTS

    def __post_init__(self) -> None:
        if set(self.test_subjects) & set(self.val_subjects):
            raise ValueError("a subject cannot be in both the test and validation splits")

    def hub_split_of(self, subject: str) -> str:
        """The hub's split name ("train", "validation" or "test") of a subject name ("S08")."""
        return HUB_SPLIT_NAMES[
            split_of(int(subject.lstrip("S")), self.test_subjects, self.val_subjects)
        ]


@dataclass(frozen=True)
class LabelledTrial:
    """A synced trial with its labels and transitions, as both exports read it."""

    synced: SyncedTrial
    labels: pd.DataFrame  # frame_index, t_ns, label_joy, label_vel, label_xsens, label
    transitions: pd.DataFrame  # stream, index, from_label, to_label, t_ns, origin, ...

    @property
    def name(self) -> str:
        return self.synced.name

    @property
    def schedule(self) -> ScheduleRow | None:
        """The trial's schedule row as sync.json records it."""
        return self.synced.sync.schedule


def read_labelled_trial(trial: ListedTrial) -> LabelledTrial:
    """Read one synced trial, its labels.parquet and transitions.parquet (the stages' readers).

    Raises:
        ExportFailedError: a file is missing, unreadable, lacks a column, the labels are not
            those label-qc wrote and checked (edited since, or review.json changed since), or
            they do not cover the camera frames.
    """
    try:
        check_labels(trial.path)  # the labels label-qc wrote and checked (labelling/stamp.py)
        synced = read_synced_trial(trial.path)
        labels = read_labels(trial.path)
        transitions = read_transitions(trial.path)
    except (SyncedFileError, ReviewError) as exc:
        raise ExportFailedError(exc.reason, path=exc.path, trial=trial.name) from exc
    unlabelled = ~synced.frames["frame_index"].isin(labels["frame_index"])
    if unlabelled.any():
        first = int(synced.frames["frame_index"][unlabelled].iloc[0])
        raise ExportFailedError(
            f"{int(unlabelled.sum())} camera frames have no row (first: frame {first}); "
            "rerun `walkit-data label-qc`",
            path=trial.path / LABELS_FILE,
            trial=trial.name,
        )
    labels = labels.sort_values("t_ns", kind="stable").reset_index(drop=True)
    transitions = transitions.sort_values("t_ns", kind="stable").reset_index(drop=True)
    return LabelledTrial(synced, labels, transitions)


def labelled_frames(trial: LabelledTrial) -> pd.DataFrame:
    """The camera frames of a trial with its four label columns, in time order."""
    label_columns = ["frame_index", *[c for c in LABELS_COLUMNS if c.startswith("label")]]
    frames = trial.synced.frames.merge(trial.labels[label_columns], on="frame_index", how="left")
    return frames.sort_values("t_ns", kind="stable").reset_index(drop=True)


def source_digest(trial_dir: Path, extra: tuple[Path, ...] = ()) -> str:
    """A digest of the synced files an export reads: a rerun redoes a trial when it changes."""
    digest = hashlib.sha256()
    names = (FRAMES_FILE, EVENTS_FILE, XSENS_FILE, SYNC_FILE, LABELS_FILE, TRANSITIONS_FILE)
    for path in [*(trial_dir / name for name in names), *extra]:
        digest.update(path.name.encode())
        if path.is_file():
            digest.update(hashlib.sha256(path.read_bytes()).digest())
    return digest.hexdigest()


def task_of(trial: ListedTrial | LabelledTrial) -> str:
    """The trial's task, circuit × speed: "right-wide at 0.7 m/s"."""
    if isinstance(trial, LabelledTrial):
        schedule = trial.schedule
        circuit = None if schedule is None else schedule.circuit
        speed = None if schedule is None else schedule.speed_mps
    else:
        circuit, speed = trial.circuit, trial.speed_mps
    circuit_text = str(circuit) if circuit else "unknown circuit"
    speed_text = f"{float(speed):g} m/s" if speed is not None else "unknown speed"
    return f"{circuit_text} at {speed_text}"


def named_error(trial: ListedTrial, error: str | None) -> str:
    """A worker's one-line error, with the trial's name in front when it lacks it."""
    text = error or "failed"
    return text if trial.name in text else f"{trial.name}: {text}"
