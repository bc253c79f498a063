"""Labels belong to their QC: label-qc's stamp (labels.json) of what it wrote and checked, and
freshness decided by content, never by modification times. One real trial (simulate, sync,
label-qc), edited as a person would: pyarrow, `touch`, a review saved from the page."""

from __future__ import annotations

import json
import os
from dataclasses import replace
from pathlib import Path

import pyarrow as pa
import pyarrow.parquet as pq
import pytest

from shared_acquisition import Acquisition
from walkit_data.dataset.build import build_balanced
from walkit_data.dataset.options import BuildOptions
from walkit_data.exports.common import ExportFailedError, read_labelled_trial
from walkit_data.formats.review import Correction, Review, read_review, save_review
from walkit_data.labelling.pipeline import label_qc
from walkit_data.labelling.stamp import StaleLabelsError, check_labels, review_digest
from walkit_data.sync.index import read_synced_index

OPTIONS = BuildOptions(test_subjects=(1,), val_subjects=())
RERUN = "rerun `walkit-data label-qc synced/`"


@pytest.fixture
def labelled(one_trial_copy: Acquisition) -> tuple[Path, Path, Path]:
    """A private copy of one labelled trial: (synced, reports, its trial folder)."""
    synced, reports = one_trial_copy.synced, one_trial_copy.reports
    return synced, reports, synced / "S01" / "T01"


def _failures(synced: Path, tmp_path: Path) -> list[str]:
    """What build-balanced fails (its prepare phase checks every trial's labels)."""
    summary = build_balanced(
        synced, tmp_path / "dataset", options=OPTIONS, jobs=1, show_progress=False, plan_only=True
    )
    return summary.failed


def _move_boundary(labels_path: Path, frames: int) -> None:
    """Move the final label's first change `frames` frames later, order still valid (pyarrow)."""
    table = pq.read_table(labels_path)
    label = table.column("label").to_pylist()
    first = next(i for i in range(1, len(label)) if label[i] != label[i - 1])
    label[first : first + frames] = [label[first - 1]] * frames
    index = table.schema.get_field_index("label")
    column = pa.array(label, type=table.schema.field("label").type)
    pq.write_table(table.set_column(index, table.schema.field("label"), column), labels_path)


def test_label_qc_stamps_what_it_wrote_and_checked(labelled: tuple[Path, Path, Path]) -> None:
    synced, reports, trial = labelled
    stamp = check_labels(trial)
    payload = json.loads((trial / "labels.json").read_text())
    assert payload["schema_version"] == 1 and payload["stage"] == "label-qc"
    assert payload["labels_sha256"] == stamp.labels_sha256 and len(stamp.labels_sha256) == 64
    assert payload["frames"] == pq.ParquetFile(trial / "frames.parquet").metadata.num_rows
    assert payload["review_sha256"] is None  # no review.json yet
    record = json.loads((reports / "qc.json").read_text())["trials"][0]
    assert payload["verdict"] == record["verdict"]
    assert read_labelled_trial(read_synced_index(synced)[0]).labels is not None


def test_an_edited_labels_table_is_refused_naming_it(
    labelled: tuple[Path, Path, Path], tmp_path: Path
) -> None:
    synced, reports, trial = labelled
    assert _failures(synced, tmp_path) == []
    _move_boundary(trial / "labels.parquet", 20)
    expected = (
        f"S01/T01: {trial / 'labels.parquet'}: changed after label-qc checked it "
        f"(its sha256 differs from labels.json): {RERUN}"
    )
    assert _failures(synced, tmp_path) == [expected]
    with pytest.raises(ExportFailedError, match="changed after label-qc checked it"):
        read_labelled_trial(read_synced_index(synced)[0])

    # label-qc does not call it "already done": it labels the trial again, and the build goes on.
    summary = label_qc(synced, reports, jobs=1, thumbnails=False, show_progress=False)
    assert summary.reused == 0 and summary.ok == 1
    assert _failures(synced, tmp_path) == []


def test_an_edited_transitions_table_is_refused_naming_it(
    labelled: tuple[Path, Path, Path], tmp_path: Path
) -> None:
    synced, _, trial = labelled
    path = trial / "transitions.parquet"
    table = pq.read_table(path)
    t_ns = table.column("t_ns").to_pylist()
    t_ns[-1] += 20 * 33_333_333
    index = table.schema.get_field_index("t_ns")
    pq.write_table(table.set_column(index, "t_ns", pa.array(t_ns, pa.int64())), path)
    [line] = _failures(synced, tmp_path)
    assert line == f"S01/T01: {path}: changed after label-qc checked it " + (
        f"(its sha256 differs from labels.json): {RERUN}"
    )


def test_a_cut_frames_table_is_named_as_a_length_mismatch(
    labelled: tuple[Path, Path, Path], tmp_path: Path
) -> None:
    synced, _, trial = labelled
    path = trial / "frames.parquet"
    table = pq.read_table(path)
    rows = table.num_rows
    pq.write_table(table.slice(0, rows - 200), path)
    [line] = _failures(synced, tmp_path)
    assert line == (
        f"S01/T01: {path}: {rows - 200} rows, but label-qc labelled {rows} camera frames "
        f"(labels.parquet has {rows} rows): the tables' lengths disagree; {RERUN}"
    )
    assert "labels fail QC" not in line


def test_touch_or_a_note_only_save_changes_nothing(
    labelled: tuple[Path, Path, Path], tmp_path: Path
) -> None:
    synced, reports, trial = labelled
    save_review(trial, Review("accepted", "looked fine", (), 0), expected_version=0)
    # A status is label-relevant: label-qc applies the review once.
    assert _failures(synced, tmp_path) == [
        f"S01/T01: {trial / 'review.json'}: status or corrections changed since label-qc "
        f"applied them: {RERUN}"
    ]
    label_qc(synced, reports, jobs=1, thumbnails=False, show_progress=False)
    assert _failures(synced, tmp_path) == []
    stamp = json.loads((trial / "labels.json").read_text())

    later = os.stat(trial / "labels.parquet").st_mtime + 3600
    os.utime(trial / "review.json", (later, later))  # `touch review.json`, an hour later
    assert _failures(synced, tmp_path) == []
    review = read_review(trial)
    assert review is not None
    save_review(trial, replace(review, note="heel strike hard to see"), expected_version=1)
    assert _failures(synced, tmp_path) == []  # the note is not the labels' business
    again = label_qc(synced, reports, jobs=1, thumbnails=False, show_progress=False)
    assert again.failed == 0
    assert (
        json.loads((trial / "labels.json").read_text())["review_sha256"] == (stamp["review_sha256"])
    )
    assert _failures(synced, tmp_path) == []


def test_a_new_correction_since_label_qc_says_rerun_label_qc(
    labelled: tuple[Path, Path, Path], tmp_path: Path
) -> None:
    synced, reports, trial = labelled
    final = pq.read_table(trial / "transitions.parquet").to_pandas()
    final = final[final["stream"] == "final"].sort_values("index").reset_index(drop=True)
    move = Correction(
        1,
        int(final.loc[1, "from_label"]),
        int(final.loc[1, "to_label"]),
        int(final.loc[1, "t_ns"]) + 100_000_000,
        int(final.loc[1, "t_ns"]),
        "ana",
        "2026-01-01T00:00:00+00:00",
        "",
    )
    save_review(trial, Review("pending", "", (move,), 0), expected_version=0)
    [line] = _failures(synced, tmp_path)
    assert line.endswith(f"review.json: status or corrections changed since label-qc "
                         f"applied them: {RERUN}")  # fmt: skip
    with pytest.raises(StaleLabelsError):
        check_labels(trial)
    check_labels(trial, review=False)  # the tables themselves are label-qc's
    label_qc(synced, reports, jobs=1, thumbnails=False, show_progress=False)
    stamp = check_labels(trial)
    assert stamp.review_sha256 == review_digest(read_review(trial))
    assert _failures(synced, tmp_path) == []


def test_a_trial_label_qc_never_stamped_is_refused(
    labelled: tuple[Path, Path, Path], tmp_path: Path
) -> None:
    synced, reports, trial = labelled
    (trial / "labels.json").unlink()  # labels from an older walkit-data, or by hand
    [line] = _failures(synced, tmp_path)
    assert line == (
        f"S01/T01: {trial / 'labels.parquet'}: not checked by label-qc (no labels.json beside "
        f"it): {RERUN}"
    )
    summary = label_qc(synced, reports, jobs=1, thumbnails=False, show_progress=False)
    assert summary.reused == 0  # relabelled, not "already done"
    assert _failures(synced, tmp_path) == []
