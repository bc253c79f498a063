"""A protocol's camera size goes through every stage: simulate, sync and build-balanced."""

from __future__ import annotations

import json
from pathlib import Path

import cv2
import numpy as np
import pandas as pd
import pytest

from walkit_data.acquisition.simulate import simulate
from walkit_data.dataset.build import build_balanced
from walkit_data.dataset.inputs import REFERENCE_ROI_480
from walkit_data.dataset.manifest import verify_dataset
from walkit_data.dataset.masks import _roi_box
from walkit_data.dataset.options import BuildOptions, MaskOptions
from walkit_data.labelling.pipeline import label_qc
from walkit_data.sync import sync_acquisition

pytestmark = pytest.mark.slow

WIDTH, HEIGHT = 96, 72  # not square, so that rows and columns cannot be swapped unseen


@pytest.fixture(scope="module")
def non_square(tmp_path_factory: pytest.TempPathFactory) -> tuple[Path, BuildOptions]:
    root = tmp_path_factory.mktemp("camera_size")
    protocol = root / "lab.toml"
    protocol.write_text(
        f'extends = "walkit"\nname = "lab"\n[camera]\nwidth = {WIDTH}\nheight = {HEIGHT}\n'
    )
    simulate(root / "raw", subjects=1, seed=0, jobs=2, trials=2, protocol_path=protocol,
             show_progress=False)  # fmt: skip
    sync_acquisition(root / "raw", root / "synced", jobs=2, show_progress=False)
    label_qc(root / "synced", root / "reports", jobs=2, thumbnails=False, show_progress=False)
    options = BuildOptions(
        test_subjects=(1,), val_subjects=(), masks=MaskOptions(roi=REFERENCE_ROI_480)
    )
    build_balanced(root / "synced", root / "dataset", options=options, jobs=2,
                   show_progress=False)  # fmt: skip
    return root / "dataset", options


def test_every_image_has_the_protocol_size(non_square: tuple[Path, BuildOptions]) -> None:
    dataset, _ = non_square
    info = json.loads((dataset / "meta/info.json").read_text())
    assert info["images"]["rgb"]["shape"] == [HEIGHT, WIDTH, 3]
    assert info["images"]["depth"]["shape"] == [HEIGHT, WIDTH]
    assert info["images"]["mask"]["shape"] == [HEIGHT, WIDTH]
    assert verify_dataset(dataset).images_decoded > 0


def test_the_mask_roi_scales_per_axis(non_square: tuple[Path, BuildOptions]) -> None:
    dataset, options = non_square
    row0, row1, col0, col1 = _roi_box((HEIGHT, WIDTH), options.masks)
    # The study's 480×480 crop scaled by 72/480 on rows and 96/480 on columns.
    assert (row0, row1, col0, col1) == (9, 68, 17, 73)
    paths = sorted(dataset.glob("untrimmed/S01/*/frames.parquet"))
    tables = [pd.read_parquet(path) for path in paths]
    frames = pd.concat(tables).dropna(subset=["mask_path"])
    outside = 0
    for path in frames["mask_path"]:
        mask = cv2.imread(str(dataset / path), cv2.IMREAD_UNCHANGED)
        inside = np.zeros(mask.shape, dtype=bool)
        inside[row0:row1, col0:col1] = True
        outside += int(mask[~inside].sum())
    assert outside == 0 and len(frames) > 0


def test_the_reference_roi_at_the_real_camera_size() -> None:
    # 640×480: rows as the study's 60–450, columns scaled by 640/480.
    assert _roi_box((480, 640), MaskOptions(roi=REFERENCE_ROI_480)) == (60, 450, 113, 487)
    assert _roi_box((480, 480), MaskOptions(roi=REFERENCE_ROI_480)) == REFERENCE_ROI_480
