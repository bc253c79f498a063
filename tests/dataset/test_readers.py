"""The stages' readers (sync/files, labelling/files, dataset/files): a missing, unreadable or
incomplete file is one error naming the file, the trial and the command that writes it."""

from __future__ import annotations

import shutil
from dataclasses import replace
from pathlib import Path

import pandas as pd
import pytest

from walkit_data.dataset import files as dataset_files
from walkit_data.dataset.errors import DatasetError
from walkit_data.labelling.errors import LabellingError
from walkit_data.labelling.files import read_labels, read_transitions
from walkit_data.labelling.trial import read_synced_trial as labelling_read
from walkit_data.sync.files import SyncedFileError, read_frames, read_synced_trial


@pytest.fixture
def trial_dir(small_synced: Path, tmp_path: Path) -> Path:
    copy = tmp_path / "synced"
    shutil.copytree(small_synced, copy)
    trial = copy / "S01" / "T01"
    # the dataset tests' synced trials carry no events: a sync with no joystick press
    pd.DataFrame({"source": ["vel"], "kind": ["cmd"], "t_ns": [0], "value": [0.0]}).to_parquet(
        trial / "events.parquet"
    )
    return trial


def test_a_synced_trial_reads_whole_and_sorted_by_time(trial_dir):
    trial = read_synced_trial(trial_dir)
    assert trial.name == "S01/T01" and trial.direction in ("right", "left")
    assert trial.frames["t_ns"].is_monotonic_increasing and len(trial.frames)
    assert len(read_labels(trial_dir)) == len(trial.frames)


@pytest.mark.parametrize("name", ["frames.parquet", "events.parquet", "sync.json"])
def test_a_missing_synced_file_names_file_trial_and_sync(trial_dir, name):
    (trial_dir / name).unlink()
    with pytest.raises(SyncedFileError) as error:
        read_synced_trial(trial_dir)
    assert error.value.one_line() == (
        f"S01/T01: {trial_dir / name}: missing (run `walkit-data sync`)"
    )
    with pytest.raises(LabellingError, match=rf"S01/T01: .*{name}: missing"):
        labelling_read(trial_dir)  # labelling gives the same line as its own error


def test_an_unreadable_or_incomplete_synced_file_is_named(trial_dir):
    frames = trial_dir / "frames.parquet"
    table = pd.read_parquet(frames)
    frames.write_bytes(b"PAR1 torn")
    with pytest.raises(SyncedFileError, match=rf"S01/T01: {frames}: unreadable Parquet"):
        read_frames(trial_dir)
    table.drop(columns=["t_ns"]).to_parquet(frames)
    with pytest.raises(SyncedFileError, match=rf"S01/T01: {frames}: lacks column\(s\) t_ns"):
        read_frames(trial_dir)
    (trial_dir / "sync.json").write_text("[1, 2]")
    with pytest.raises(SyncedFileError, match=r"sync\.json: not a JSON object"):
        read_synced_trial(trial_dir)


def test_missing_labels_name_label_qc(trial_dir):
    for name, reader in (("labels.parquet", read_labels), ("transitions.parquet", None)):
        path = trial_dir / name
        if path.exists():
            path.unlink()
        with pytest.raises(SyncedFileError) as error:
            (reader or read_transitions)(trial_dir)
        assert error.value.one_line() == (
            f"S01/T01: {path}: missing (run `walkit-data label-qc synced/`)"
        )


def test_the_dataset_reader_names_the_file_and_build_balanced(built, tmp_path):
    _, out, _ = built
    root = tmp_path / "dataset"
    shutil.copytree(out, root)
    frames = dataset_files.read_frames(root, ("split", "rgb_path"))
    order = frames[["sequence_id", "frame_index"]].to_records(index=False).tolist()
    assert order == sorted(order)
    assert dataset_files.read_rgb(root / frames["rgb_path"][0]).shape[2] == 3
    (root / frames["rgb_path"][0]).write_bytes(b"not a png")
    with pytest.raises(DatasetError, match=rf"{frames['rgb_path'][0]}: image is missing"):
        dataset_files.read_rgb(root / frames["rgb_path"][0])
    shard = sorted((root / "data").glob("*.parquet"))[0]
    shard.write_bytes(b"PAR1 torn")
    with pytest.raises(DatasetError, match=rf"{shard}: cannot read the frame table"):
        dataset_files.read_frames(root)
    for shard in (root / "data").glob("*.parquet"):
        shard.unlink()
    with pytest.raises(DatasetError, match=r"data: no data/\*\.parquet: build the dataset with"):
        dataset_files.read_frames(root)
    (root / "meta/info.json").unlink()
    with pytest.raises(DatasetError, match=r"info\.json: .*`walkit-data build-balanced`"):
        dataset_files.read_info(root)


def test_recorded_speeds_are_checked(built, tmp_path):
    _, out, _ = built
    info = dataset_files.read_info(out)
    speeds = dataset_files.untrimmed_speeds(out, info)
    assert set(speeds) == {("S02", "T01"), ("S02", "T13")}
    assert info.untrimmed is not None
    info = replace(info, untrimmed=replace(info.untrimmed, speed_mps=["S02/T01"]))
    with pytest.raises(DatasetError, match=r"untrimmed\.speed_mps' is a list, expected an object"):
        dataset_files.untrimmed_speeds(out, info)
