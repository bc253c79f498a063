"""build-balanced on the real upstream output: simulate → sync → label-qc → build."""

from __future__ import annotations

import json

import cv2
import numpy as np
import pandas as pd
import pytest

from shared_acquisition import Acquisition
from walkit_data.dataset.build import build_balanced
from walkit_data.dataset.manifest import verify_dataset
from walkit_data.dataset.masks import dice
from walkit_data.dataset.options import BuildOptions

from .sim_truth import true_camera
from .synced_factory import truth_labels

pytestmark = pytest.mark.slow


@pytest.fixture(scope="module")
def pipeline(tiny_labelled: Acquisition, tmp_path_factory: pytest.TempPathFactory):
    # A copy of the shared tiny acquisition (simulate, sync, label-qc), built here.
    root = tiny_labelled.copy(tmp_path_factory.mktemp("pipeline")).root
    options = BuildOptions(test_subjects=(1,), val_subjects=(), untrimmed=False)
    summary = build_balanced(
        root / "synced", root / "dataset", options=options, jobs=2, show_progress=False
    )
    return root, summary


def test_real_trials_give_a_balanced_set_from_label_qc_labels(pipeline):
    root, summary = pipeline
    info = json.loads((root / "dataset/meta/info.json").read_text())
    assert summary.sequences == 4 and set(summary.per_class.values()) == {40}
    assert info["source"]["labels_computed"] == []  # build-balanced never labels
    assert set(info["source"]["trials"]["S01/T01"]) == {"frames", "sync", "labels"}
    assert verify_dataset(root / "dataset").images_decoded == 4 * 40 * 3


def test_no_frame_disagrees_with_truth_json(pipeline):
    root, _ = pipeline
    frames = pd.read_parquet(root / "dataset/data")
    for (subject, trial), group in frames.groupby(["subject", "trial"]):
        truth = json.loads((root / "raw" / subject / trial / "truth.json").read_text())
        intervals = [(i["label"], i["start_ns"], i["end_ns"]) for i in truth["intervals"]]
        assert np.array_equal(truth_labels(intervals, group["t_ns"].to_numpy()), group["label"])


def test_masks_match_the_simulator_true_foreground(pipeline, small_protocol):
    root, _ = pipeline
    frames = pd.read_parquet(root / "dataset/data")
    scores = []
    for (subject, trial), group in frames.groupby(["subject", "trial"]):
        camera = true_camera(1, int(subject[1:]), trial, protocol_path=small_protocol)
        truth = json.loads((root / "raw" / subject / trial / "truth.json").read_text())
        valid = group[group["mask_valid"]]
        assert len(valid) == (0 if truth["depth_corrupted"] else len(group))
        for row, rendered in zip(
            valid.itertuples(), camera.frames(valid["t_ns"].to_numpy()), strict=True
        ):
            mask = cv2.imread(str(root / "dataset" / row.mask_path), cv2.IMREAD_UNCHANGED) > 0
            scores.append(dice(mask, rendered.mask)[0])
    assert np.mean(scores) >= 0.9
