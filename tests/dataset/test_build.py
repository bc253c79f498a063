"""build-balanced end to end on small synthetic synced trials: files, counts, masks, verify."""

from __future__ import annotations

import dataclasses
import json
import re
import shutil
import subprocess
import sys
import time

import cv2
import numpy as np
import pandas as pd
import pytest

from walkit_data.dataset.build import build_balanced
from walkit_data.dataset.errors import VerifyError
from walkit_data.dataset.manifest import verify_dataset
from walkit_data.dataset.masks import dice
from walkit_data.errors import InputMissingError

from .conftest import SMALL, SUN_TRIAL
from .synced_factory import truth_labels


def test_counts_in_info_match_the_files(built):
    _, out, summary = built
    info = json.loads((out / "meta/info.json").read_text())
    frames = pd.read_parquet(out / "data")
    sequences = pd.read_parquet(out / "meta/sequences.parquet")
    assert info["schema_version"] == 1 and info["fps"] == 15.0
    assert info["sequence_length"] == 40 and info["window"] == 4
    assert info["total_frames"] == len(frames) == 8 * 40 == summary.frames
    assert info["splits"]["train"]["windows"] == 4 * 37
    assert info["splits"]["test"]["subjects"] == ["S02"]
    assert frames.groupby("label").size().tolist() == [80, 80, 80, 80]
    assert len(sequences) == 8 and set(sequences["label"]) == {0, 1, 2, 3}
    assert info["skipped"] == [] and info["source"]["tool"].startswith("walkit-data")
    assert set(info["source"]["trials"]) == {"S01/T01", "S01/T13", "S02/T01", "S02/T13"}
    for column in (
        "split",
        "subject",
        "trial",
        "sequence_id",
        "frame_index",
        "t_ns",
        "label",
        "rgb_path",
        "depth_path",
        "mask_path",
    ):
        assert column in frames


def test_no_frame_is_mislabelled_against_the_truth(built):
    synced, out, _ = built
    frames = pd.read_parquet(out / "data")
    wrong = 0
    for (subject, trial), group in frames.groupby(["subject", "trial"]):
        truth = json.loads((synced.parent / "raw" / subject / trial / "truth.json").read_text())
        intervals = [(i["label"], i["start_ns"], i["end_ns"]) for i in truth["intervals"]]
        wrong += int(np.sum(truth_labels(intervals, group["t_ns"].to_numpy()) != group["label"]))
        labels = pd.read_parquet(synced / subject / trial / "labels.parquet").set_index(
            "frame_index"
        )
        assert (labels.loc[group["frame_index"], "label"].to_numpy() == group["label"]).all()
    assert wrong == 0


def test_every_png_decodes_to_the_recorded_shape_and_depth_stays_16_bit(built):
    synced, out, _ = built
    info = json.loads((out / "meta/info.json").read_text())
    frames = pd.read_parquet(out / "data")
    assert info["images"]["depth"]["dtype"] == "uint16"
    for kind in ("rgb", "depth", "mask"):
        spec = info["images"][kind]
        for relative in frames[f"{kind}_path"]:
            image = cv2.imread(str(out / relative), cv2.IMREAD_UNCHANGED)
            assert image.shape == tuple(spec["shape"]) and str(image.dtype) == spec["dtype"]
    # Lossless: the depth PNG equals the recording's depth, values well above 8 bits.
    row = frames.iloc[0]
    written = cv2.imread(str(out / row["depth_path"]), cv2.IMREAD_UNCHANGED)
    source = cv2.imread(
        str(
            synced.parent
            / "raw"
            / row["subject"]
            / row["trial"]
            / "depth"
            / f"{row['frame_index']:06d}.png"
        ),
        cv2.IMREAD_UNCHANGED,
    )
    np.testing.assert_array_equal(written, source)
    assert written.max() > 1000


def test_sun_corrupted_masks_are_flagged_and_others_match_the_truth(built):
    synced, out, _ = built
    frames = pd.read_parquet(out / "data")
    sun = (frames["subject"] == f"S{SUN_TRIAL[0]:02d}") & (
        frames["trial"] == f"T{SUN_TRIAL[1]:02d}"
    )
    assert sun.any()
    assert not frames.loc[sun, "mask_valid"].any()
    assert frames.loc[sun, "mask_reason"].str.contains("sun-corrupted").all()
    assert frames.loc[~sun, "mask_valid"].all()
    info = json.loads((out / "meta/info.json").read_text())
    assert info["masks"]["balanced"]["flagged"] == int(sun.sum())
    scores = []
    for row in frames[~sun].itertuples():
        truth = np.load(synced.parent / "raw" / row.subject / row.trial / "true_masks.npz")
        mask = cv2.imread(str(out / row.mask_path), cv2.IMREAD_UNCHANGED) > 0
        scores.append(dice(mask, truth[str(row.frame_index)])[0])
    assert np.mean(scores) >= 0.9


def test_untrimmed_holds_the_test_trials_at_30_hz(built):
    synced, out, summary = built
    assert sorted(p.parent.name for p in (out / "untrimmed").glob("*/*/frames.parquet")) == [
        "T01",
        "T13",
    ]
    assert not (out / "untrimmed" / "S01").exists()
    table = pd.read_parquet(out / "untrimmed/S02/T01/frames.parquet")
    labels = pd.read_parquet(synced / "S02/T01/labels.parquet")
    assert len(table) == len(labels)
    np.testing.assert_array_equal(table["label"].to_numpy(), labels["label"].to_numpy())
    steps = np.diff(table["t_ns"].to_numpy()) / 1e6
    assert np.median(steps) == pytest.approx(1000 / 30, abs=2)
    assert (out / table["rgb_path"].iloc[-1]).is_file()
    assert summary.untrimmed_trials == 2


def test_untrimmed_splits_add_whole_trials_of_other_splits(small_synced, tmp_path):
    options = dataclasses.replace(SMALL, untrimmed_splits=("test", "train"), transitions_s=0)
    summary = build_balanced(
        small_synced, tmp_path / "dataset", options=options, jobs=1, show_progress=False
    )
    out = tmp_path / "dataset"
    assert summary.untrimmed_trials == 4
    train = pd.read_parquet(out / "untrimmed/S01/T13/frames.parquet")
    test = pd.read_parquet(out / "untrimmed/S02/T13/frames.parquet")
    assert set(train["split"]) == {"train"} and set(test["split"]) == {"test"}
    assert (out / train["rgb_path"].iloc[0]).is_file()
    info = json.loads((out / "meta/info.json").read_text())
    assert info["untrimmed"]["splits"] == ["test", "train"]
    assert "S01/T13" in info["untrimmed"]["trials_list"]
    verify_dataset(out)
    with pytest.raises(ValueError, match="untrimmed_splits"):
        dataclasses.replace(SMALL, untrimmed_splits=("tset",))


def test_card_and_plot_are_written(built):
    _, out, _ = built
    card = (out / "README.md").read_text()
    assert "| train | S01 | 4 | 160 | 148 | 1 | 1 | 1 | 1 |" in card
    assert "load_dataset" in card and "WalkitFrames" in card
    assert cv2.imread(str(out / "meta/counts.png")) is not None


def test_verify_passes_then_names_the_changed_image(built, tmp_path):
    _, out, _ = built
    report = verify_dataset(out)
    assert report.files > 0 and report.images_decoded > 0
    copy = tmp_path / "copy"
    shutil.copytree(out, copy)
    frames = pd.read_parquet(copy / "data")
    victim = copy / frames["rgb_path"].iloc[5]
    data = bytearray(victim.read_bytes())
    data[len(data) // 2] ^= 0x01
    victim.write_bytes(bytes(data))
    with pytest.raises(VerifyError) as error:
        verify_dataset(copy)
    assert frames["rgb_path"].iloc[5] in str(error.value)


def test_verify_finds_an_extra_file_and_a_missing_manifest(built, tmp_path):
    _, out, _ = built
    copy = tmp_path / "copy"
    shutil.copytree(out, copy)
    (copy / "images" / "stray.png").write_bytes(b"x")
    with pytest.raises(VerifyError, match=r"stray\.png"):
        verify_dataset(copy, decode=False)
    (copy / "manifest.json").unlink()
    with pytest.raises(VerifyError, match="no manifest"):
        verify_dataset(copy, decode=False)


def test_rerun_reuses_every_trial_and_changes_nothing(built):
    synced, out, _ = built
    before = (out / "manifest.json").read_bytes()
    again = build_balanced(synced, out, options=SMALL, jobs=1, show_progress=False)
    assert again.trials_written == 0 and again.trials_reused == 4
    assert (out / "manifest.json").read_bytes() == before


def test_missing_synced_says_which_command_makes_it(tmp_path):
    with pytest.raises(InputMissingError, match="walkit-data sync"):
        build_balanced(tmp_path / "synced", tmp_path / "dataset", show_progress=False)


def test_killing_the_build_midway_then_rerunning_gives_the_same_dataset(built, tmp_path):
    synced, reference, _ = built
    out = tmp_path / "dataset"
    script = (
        "from pathlib import Path\n"
        "from walkit_data.dataset.build import build_balanced\n"
        "from walkit_data.dataset.options import BuildOptions\n"
        f"build_balanced(Path({str(synced)!r}), Path({str(out)!r}), "
        "options=BuildOptions(test_subjects=(2,), val_subjects=()), jobs=1, show_progress=False)\n"
    )
    process = subprocess.Popen([sys.executable, "-c", script])
    deadline = time.monotonic() + 120
    try:
        while time.monotonic() < deadline and not list((out / "meta/trials").glob("*.json")):
            time.sleep(0.02)
        assert process.poll() is None, "the build ended before it could be killed"
        process.kill()
    finally:
        process.wait()
    assert not (out / "manifest.json").exists()
    assert len(list((out / "meta/trials").glob("*.json"))) < 4
    resumed = build_balanced(synced, out, options=SMALL, jobs=1, show_progress=False)
    assert resumed.trials_reused >= 1 and resumed.trials_written >= 1
    assert (out / "manifest.json").read_bytes() == (reference / "manifest.json").read_bytes()
    assert not list(out.rglob("*.tmp"))


def test_a_trial_with_corrupt_frames_fails_and_the_others_keep_the_balance(small_synced, tmp_path):
    root = tmp_path / "copy"
    shutil.copytree(small_synced.parent, root)
    for png in sorted((root / "raw/S01/T01/depth").glob("*.png"))[::10]:
        png.write_bytes(b"not a png")
    options = dataclasses.replace(SMALL, untrimmed=False)
    summary = build_balanced(
        root / "synced", tmp_path / "dataset", options=options, jobs=1, show_progress=False
    )
    [line] = summary.failed
    assert re.match(r"S01/T01: .*depth frame (\d+) \(png:depth/0*\1\.png\) cannot be decoded", line)
    assert summary.sequences == 4 and set(summary.per_class.values()) == {40}
    frames = pd.read_parquet(tmp_path / "dataset/data")
    assert set(frames["subject"]) == {"S02"}
    assert not (tmp_path / "dataset/images/S01").exists()
    info = json.loads((tmp_path / "dataset/meta/info.json").read_text())
    assert info["failed"] == [line]


def test_transitions_hold_the_train_frames_around_every_label_change(built):
    synced, out, summary = built
    info = json.loads((out / "meta/info.json").read_text())
    files = sorted((out / "transitions").glob("*/*/frames.parquet"))
    assert [f.parent.parent.name for f in files] == ["S01", "S01"]  # train only, not test S02
    for file in files:
        table = pd.read_parquet(file)
        trial = file.parent.name
        labels = pd.read_parquet(synced / "S01" / trial / "labels.parquet")
        labelled = labels[labels["label"] >= 0]
        change_ns = labelled["t_ns"].to_numpy()[1:][np.diff(labelled["label"].to_numpy()) != 0]
        assert len(change_ns) >= 3
        by_index = labels.set_index("frame_index")["label"]
        np.testing.assert_array_equal(
            table["label"].to_numpy(), by_index.loc[table["frame_index"]].to_numpy()
        )
        for at in change_ns:  # every change lies inside a span, with frames either side
            near = table[np.abs(table["t_ns"] - at) <= 2 * 10**9]
            assert near["label"].nunique() == 2 and len(near) >= 55
        for _, span in table.groupby("sequence_id"):
            steps = np.diff(span["t_ns"].to_numpy()) / 1e6
            assert (span["position"].to_numpy() == np.arange(len(span))).all()
            assert np.median(steps) == pytest.approx(1000 / 15, abs=2) and steps.min() >= 50
        assert all((out / path).is_file() for path in table["rgb_path"])
    assert info["transitions"]["frames"] == summary.transition_frames > 0
    assert info["transitions"]["frames_per_split"]["train"] == summary.transition_frames


def test_the_trials_are_those_the_index_lists_and_hidden_folders_never(small_synced, tmp_path):
    root = tmp_path / "copy"
    shutil.copytree(small_synced.parent, root)
    synced = root / "synced"
    shutil.copytree(synced / "S01/T01", synced / "S01/.T04.old")  # a crash leftover
    shutil.copytree(synced / "S01/T01", synced / "S02/.T02.x.tmp")
    shutil.rmtree(synced / "S01/T13")  # listed, but gone
    summary = build_balanced(synced, tmp_path / "d", options=SMALL, plan_only=True)
    assert summary.failed == [
        f"S01/T13: {synced / 'S01/T13'}: trial folder missing (listed in index.parquet)"
    ]
    assert summary.trials_ok == 3 and summary.sequences == 4  # S02 only: S01 has no TL
    (synced / "index.parquet").unlink()  # without an index: S<n>/T<n> folders only
    unlisted = build_balanced(synced, tmp_path / "d", options=SMALL, plan_only=True)
    assert unlisted.failed == [] and unlisted.trials_ok == 3


def test_a_trial_without_labels_fails_naming_label_qc_and_the_others_build(small_synced, tmp_path):
    root = tmp_path / "copy"
    shutil.copytree(small_synced.parent, root)
    labels = root / "synced/S01/T01/labels.parquet"
    labels.unlink()  # label-qc never ran on this trial
    options = dataclasses.replace(SMALL, untrimmed=False)
    summary = build_balanced(
        root / "synced", tmp_path / "dataset", options=options, jobs=1, show_progress=False
    )
    assert summary.failed == [f"S01/T01: {labels}: missing (run `walkit-data label-qc synced/`)"]
    assert not labels.exists()  # build-balanced labelled nothing itself
    assert summary.trials_ok == 3 and summary.sequences == 4
    assert set(pd.read_parquet(tmp_path / "dataset/data")["subject"]) == {"S02"}
    info = json.loads((tmp_path / "dataset/meta/info.json").read_text())
    assert info["failed"] == summary.failed and info["source"]["labels_computed"] == []


def test_the_decoder_reads_the_walking_speeds_from_the_dataset_alone(built, tmp_path):
    from walkit_data.decoder.data import untrimmed_trials

    synced, out, _ = built
    info = json.loads((out / "meta/info.json").read_text())
    index = pd.read_parquet(synced / "index.parquet").set_index(["subject", "trial"])
    expected = {
        f"{subject}/{trial}": float(index.loc[(subject, trial), "speed_mps"])
        for subject, trial in (("S02", "T01"), ("S02", "T13"))
    }
    assert info["untrimmed"]["speed_mps"] == expected
    alone = tmp_path / "elsewhere" / "dataset"  # no synced/ beside it
    shutil.copytree(out, alone)
    trials = untrimmed_trials(alone)
    assert {t.name: t.speed_mps for t in trials} == expected
