"""Windows, inputs and masks read from a dataset/ in the contract format."""

from __future__ import annotations

import numpy as np
import pandas as pd
import pytest

from walkit_data.dataset.inputs import RunningAdd, add_input
from walkit_data.decoder.data import (
    InputSpec,
    load_inputs,
    load_masks,
    read_frames,
    read_rgb,
    read_transitions,
    speeds_from_index,
    untrimmed_trials,
    window_index,
    window_input,
)
from walkit_data.decoder.errors import DecoderError

from .conftest import TINY_SPEC


def test_windows_stay_inside_sequences():
    frames = pd.DataFrame(
        {
            "split": ["train"] * 9,
            "subject": ["S01"] * 9,
            "trial": ["T01"] * 9,
            "sequence_id": [0] * 5 + [1] * 4,
            "frame_index": [0, 2, 4, 6, 8, 100, 102, 104, 106],
            "label": [1] * 5 + [2] * 4,
        }
    )
    index = window_index(frames, 4)
    assert index.rows.tolist() == [[0, 1, 2, 3], [1, 2, 3, 4], [5, 6, 7, 8]]
    assert index.labels.tolist() == [1, 1, 2]
    seq = frames["sequence_id"].to_numpy()[index.rows]
    assert (seq == seq[:, :1]).all()


def test_window_count_per_sequence(tiny_dataset):
    frames = read_frames(tiny_dataset.root)
    index = window_index(frames, 4)
    assert len(index.rows) == tiny_dataset.n_sequences * (tiny_dataset.sequence_length - 3)


def test_running_add_equals_add_input_over_each_window():
    rng = np.random.default_rng(3)
    frames = rng.integers(0, 256, size=(12, 20, 24, 3), dtype=np.uint8)
    running = RunningAdd(4)
    for i, frame in enumerate(frames):
        out = running.push(frame)
        if i < 3:
            assert out is None
        else:
            np.testing.assert_array_equal(out, add_input(frames[i - 3 : i + 1]))


def test_inputs_are_the_dataset_stage_preprocessing(tiny_dataset):
    frames = read_frames(tiny_dataset.root)
    index = window_index(frames, 4).split("val")
    inputs = load_inputs(tiny_dataset.root, index, TINY_SPEC, show_progress=False)
    assert inputs.shape == (len(index.rows), 3, 32, 32) and inputs.dtype == np.uint8
    k = 5
    window = np.stack([read_rgb(tiny_dataset.root / frames["rgb_path"][r]) for r in index.rows[k]])
    expected = np.rint(window_input(window, TINY_SPEC) * 255).astype(np.uint8).transpose(2, 0, 1)
    np.testing.assert_array_equal(inputs[k], expected)


def test_input_cache_is_reused(tiny_dataset, tmp_path):
    index = window_index(read_frames(tiny_dataset.root), 4).split("test")
    first = load_inputs(
        tiny_dataset.root, index, TINY_SPEC, cache_dir=tmp_path, show_progress=False
    )
    assert len(list(tmp_path.glob("inputs-*.npy"))) == 1
    again = load_inputs(
        tiny_dataset.root, index, TINY_SPEC, cache_dir=tmp_path, show_progress=False
    )
    np.testing.assert_array_equal(first, again)


def test_masks_exclude_invalid_frames(tiny_dataset):
    index = window_index(read_frames(tiny_dataset.root), 4).split("val")
    masks, valid = load_masks(tiny_dataset.root, index, TINY_SPEC, show_progress=False)
    # the factory flags the 4th frame of every sequence: windows starting at 0..3 hold it
    per_sequence = tiny_dataset.sequence_length - 3
    assert valid.sum() == len(index.rows) // per_sequence * (per_sequence - 4)
    assert masks[valid].any(axis=(1, 2)).all() and not masks[~valid].any()
    dif = load_masks(tiny_dataset.root, index, InputSpec(kind="dif", size=32), show_progress=False)
    # DIF uses only the first and last frames: only windows starting at 0 and 3 hold frame 3
    assert dif[1].sum() == len(index.rows) // per_sequence * (per_sequence - 2)


def test_missing_dataset_names_the_command(tmp_path):
    with pytest.raises(DecoderError, match="build-balanced"):
        read_frames(tmp_path)


def test_broken_image_is_named(tiny_dataset, tmp_path):
    import shutil

    root = tmp_path / "dataset"
    shutil.copytree(tiny_dataset.root, root)
    frames = read_frames(root)
    victim = root / frames["rgb_path"][0]
    victim.write_bytes(b"not a png")
    index = window_index(frames, 4)
    with pytest.raises(DecoderError, match=victim.name):
        load_inputs(root, index, TINY_SPEC, show_progress=False)


def test_untrimmed_trials_are_found(tiny_dataset):
    (trial,) = untrimmed_trials(tiny_dataset.root)
    assert trial.name == "S08/T01" and trial.speed_mps == 1.0
    assert trial.frames["t_ns"].is_monotonic_increasing


def test_untrimmed_trials_of_a_split(tiny_dataset, tmp_path):
    from .dataset_factory import make_dataset, write_untrimmed

    with pytest.raises(DecoderError, match=r"no untrimmed val trial.*--untrimmed-splits"):
        untrimmed_trials(tiny_dataset.root, split="val")
    ds = make_dataset(tmp_path / "dataset")
    write_untrimmed(ds.root, "S05", "T02", np.random.default_rng(1), split="val")
    assert [t.name for t in untrimmed_trials(ds.root)] == ["S08/T01"]
    assert [t.name for t in untrimmed_trials(ds.root, split="val")] == ["S05/T02"]


def test_trial_speeds_come_from_info_json_and_synced_overrides_them(tmp_path):
    from .dataset_factory import make_dataset, write_untrimmed

    ds = make_dataset(tmp_path / "dataset", untrimmed=False)
    write_untrimmed(ds.root, "S08", "T03", np.random.default_rng(0), speed=None)
    (trial,) = untrimmed_trials(ds.root)
    assert trial.speed_mps is None  # recorded as null: the schedule gave none
    synced = tmp_path / "synced"
    synced.mkdir()
    pd.DataFrame(
        {
            "subject": ["S08", "S08"],
            "trial": ["T03", "T04"],
            "status": ["ok", "ok"],
            "speed_mps": [0.7, 1.0],
        }
    ).to_parquet(synced / "index.parquet")
    (trial,) = untrimmed_trials(ds.root, speeds_from_index(synced))
    assert trial.speed_mps == 0.7


def test_transition_windows_keep_to_their_span_and_take_the_last_label(tiny_dataset):
    from .dataset_factory import TRANSITION_SIDE, TRANSITION_SPANS

    frames = read_transitions(tiny_dataset.root, "train")
    assert set(frames["split"]) == {"train"} and set(frames["subject"]) == {"S01", "S02"}
    assert frames["sequence_id"].nunique() == 2 * len(TRANSITION_SPANS)  # unique over trials
    index = window_index(frames, 4)
    per_span = 2 * TRANSITION_SIDE - 4 + 1
    assert len(index.rows) == 2 * len(TRANSITION_SPANS) * per_span
    span_of = frames["sequence_id"].to_numpy()
    assert (span_of[index.rows] == span_of[index.rows[:, :1]]).all()
    np.testing.assert_array_equal(index.labels, frames["label"].to_numpy()[index.rows[:, -1]])
    # the first windows of a span end before its change, the later ones after it
    first_span = index.labels[:per_span]
    before, after = TRANSITION_SPANS[0]
    assert first_span.tolist() == [before] * (TRANSITION_SIDE - 3) + [after] * TRANSITION_SIDE
    assert read_transitions(tiny_dataset.root, "test").empty
    assert read_transitions(tiny_dataset.root / "nowhere", "train").empty


def test_an_unreadable_synced_index_is_an_error_naming_it(tmp_path):
    synced = tmp_path / "synced"
    with pytest.raises(DecoderError, match=r"synced: .*run `walkit-data sync`"):
        speeds_from_index(synced)  # a folder the user named must be there
    synced.mkdir()
    (synced / "index.parquet").write_bytes(b"PAR1 torn write")
    with pytest.raises(DecoderError, match=r"index\.parquet: unreadable Parquet"):
        speeds_from_index(synced)
    pd.DataFrame({"subject": ["S08"], "trial": ["T03"]}).to_parquet(synced / "index.parquet")
    with pytest.raises(DecoderError, match=r"index\.parquet: lacks column\(s\) status"):
        speeds_from_index(synced)


def test_a_dataset_without_recorded_speeds_is_an_error_naming_info_json(tmp_path):
    import json

    from .dataset_factory import make_dataset, write_untrimmed

    ds = make_dataset(tmp_path / "dataset", subjects={"test": ("S08",)}, transitions=False)
    info_path = ds.root / "meta" / "info.json"
    info = json.loads(info_path.read_text())
    del info["untrimmed"]  # as an older build-balanced wrote it
    info_path.write_text(json.dumps(info))
    with pytest.raises(
        DecoderError, match=r"info\.json: field 'untrimmed\.speed_mps' is missing: rebuild"
    ):
        untrimmed_trials(ds.root)
    write_untrimmed(ds.root, "S08", "T02", np.random.default_rng(0))
    info = json.loads(info_path.read_text())
    info["untrimmed"]["speed_mps"] = {"S08/T02": 1.0}  # S08/T01 not recorded
    info_path.write_text(json.dumps(info))
    with pytest.raises(DecoderError, match=r"S08/T01: .*info\.json: .*lacks this trial"):
        untrimmed_trials(ds.root)
    info["untrimmed"]["speed_mps"] = {"S08/T01": "fast", "S08/T02": 1.0}
    info_path.write_text(json.dumps(info))
    with pytest.raises(DecoderError, match=r"info\.json: field 'untrimmed\.speed_mps' holds"):
        untrimmed_trials(ds.root)
