"""Loading a built dataset: the torch-style map dataset and Hugging Face datasets."""

from __future__ import annotations

from pathlib import Path

import numpy as np
import pandas as pd
import pytest

from walkit_data.dataset.inputs import (
    REFERENCE_ROI_480,
    add_input,
    dif_input,
    preprocess,
    scale_roi,
)
from walkit_data.dataset.loaders import WalkitFrames, load_hf, read_rgb


@pytest.fixture(scope="module")
def dataset_dir(built) -> Path:
    return built[1]


def test_windows_never_cross_sequences_and_count_37_per_sequence(dataset_dir):
    data = WalkitFrames(dataset_dir, split="train", unit="window", kind="add")
    assert len(data) == 4 * 37
    for index in range(len(data)):
        rows = data.rows(index)
        assert rows["sequence_id"].nunique() == 1
        assert rows["position"].tolist() == list(
            range(rows["position"].iloc[0], rows["position"].iloc[0] + 4)
        )


def test_window_item_is_the_preprocessed_add_input_and_its_label(dataset_dir):
    data = WalkitFrames(dataset_dir, split="test", unit="window", kind="add", roi="reference")
    x, y = data[40]
    rows = data.rows(40)
    stack = np.stack([read_rgb(dataset_dir / p) for p in rows["rgb_path"]])
    expected = preprocess(
        add_input(stack), kind="add", roi=scale_roi(REFERENCE_ROI_480, stack.shape[1:])
    )
    np.testing.assert_array_equal(x, expected)
    assert x.shape == (224, 224, 3) and x.dtype == np.float32
    assert x.min() >= 0.0 and x.max() <= 1.0
    assert y == int(rows["label"].iloc[0])


def test_dif_windows_and_frames_and_tensors(dataset_dir):
    dif = WalkitFrames(dataset_dir, unit="window", kind="dif", size=64)
    x, _ = dif[3]
    stack = np.stack([read_rgb(dataset_dir / p) for p in dif.rows(3)["rgb_path"]])
    np.testing.assert_array_equal(x, preprocess(dif_input(stack), kind="dif", size=64))
    frames = WalkitFrames(dataset_dir, unit="frame", kind="rgb", size=32, tensors=True)
    assert len(frames) == 8 * 40
    tensor, label = frames[0]
    import torch

    assert tuple(tensor.shape) == (3, 32, 32) and tensor.dtype == torch.float32
    assert label.dtype == torch.int64
    loader = torch.utils.data.DataLoader(frames, batch_size=5)
    batch, labels = next(iter(loader))
    assert tuple(batch.shape) == (5, 3, 32, 32) and tuple(labels.shape) == (5,)
    with pytest.raises(ValueError, match="windows"):
        WalkitFrames(dataset_dir, unit="window", kind="rgb")


def test_hugging_face_datasets_loads_the_frames(dataset_dir):
    import datasets

    table = pd.read_parquet(dataset_dir / "data")
    direct = datasets.load_dataset(
        "parquet",
        data_files=str(dataset_dir / "data/*.parquet"),
        split="train",
        cache_dir=str(dataset_dir.parent / "hf-cache"),
    )
    assert direct.num_rows == len(table)
    assert direct[0]["rgb_path"] == table["rgb_path"].iloc[0]
    train = load_hf(
        dataset_dir, split="train", images=True, cache_dir=dataset_dir.parent / "hf-cache"
    )
    assert train.num_rows == int((table["split"] == "train").sum())
    image = train[0]["rgb"]
    assert (
        np.asarray(image).shape
        == read_rgb(dataset_dir / table[table["split"] == "train"]["rgb_path"].iloc[0]).shape
    )
