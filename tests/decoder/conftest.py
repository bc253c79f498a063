"""Fixtures of the decoder tests: a tiny generated dataset and a tiny model trained on it once."""

from __future__ import annotations

from pathlib import Path

import pytest

from walkit_data.decoder.data import InputSpec

from .dataset_factory import TinyDataset, make_dataset

TINY_SPEC = InputSpec(kind="add", crop=True, size=32)


def tiny_options(**changes):
    from walkit_data.decoder.train import TrainOptions

    base = {
        "width": 8,
        "input": TINY_SPEC,
        "max_epochs": 14,
        "batch_size": 16,
        "lr": 3e-3,
        "threads": 1,
        "patience": 50,
    }
    base.update(changes)
    return TrainOptions(**base)


@pytest.fixture(autouse=True)
def _one_torch_thread():
    # The test machine is shared: two OpenMP threads on two busy cores spin and crawl.
    import torch

    torch.set_num_threads(1)


@pytest.fixture(scope="session")
def tiny_dataset(tmp_path_factory: pytest.TempPathFactory) -> TinyDataset:
    return make_dataset(tmp_path_factory.mktemp("decoder") / "dataset")


@pytest.fixture(scope="session")
def trained(tiny_dataset: TinyDataset, tmp_path_factory: pytest.TempPathFactory) -> Path:
    from walkit_data.decoder.train import train

    out = tmp_path_factory.mktemp("results")
    train(tiny_dataset.root, out, tiny_options(), show_progress=False)
    return out
