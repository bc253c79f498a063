"""`export lerobot` read by the real `lerobot` package: its dataset class and DataLoader, its
stats check, its episode editor and its viewer's `--save`.

LeRobot 0.4.x needs torchvision, which does not import beside the project's CPU torch 2.13.0
file: these tests run in the locked environment that `make lerobot-venv` makes (README, "export
lerobot"; `make test` runs them there), and skip, saying so, where lerobot is not installed.
"""

from __future__ import annotations

import json
import os
import shutil
import subprocess
import sys
from pathlib import Path

import cv2
import numpy as np
import pandas as pd
import pytest

from shared_acquisition import Acquisition
from walkit_data.exports.common import Splits
from walkit_data.exports.lerobot import DEPTH_KEY, RGB_KEY, depth_visual, export_lerobot

pytest.importorskip(
    "lerobot",
    reason="lerobot is not installed: `make lerobot-venv` makes the environment these "
    "tests need (`make test-lerobot` runs them there)",
)

REPO = "walkit/demo"


@pytest.fixture(scope="module")
def lerobot_home(labelled: Acquisition, tmp_path_factory: pytest.TempPathFactory) -> Path:
    """An export at HF_LEROBOT_HOME/walkit/demo (where LeRobot's tools find a repo id)."""
    home = tmp_path_factory.mktemp("lerobot-home")
    train_only = Splits(test_subjects=(), val_subjects=())  # S01 alone: every episode train
    summary = export_lerobot(labelled.synced, home / REPO, splits=train_only, show_progress=False)
    assert summary.exit_code == 0 and summary.episodes == 2, summary.errors
    return home


@pytest.fixture
def offline(lerobot_home: Path, monkeypatch: pytest.MonkeyPatch) -> dict[str, str]:
    """The environment of LeRobot's tools: no hub, caches in the test's folder."""
    env = {
        "HF_HUB_OFFLINE": "1",
        "HF_HOME": str(lerobot_home / "hf-home"),
        "HF_LEROBOT_HOME": str(lerobot_home),
    }
    for key, value in env.items():
        monkeypatch.setenv(key, value)
    return {**os.environ, **env}


def _dataset(root: Path):  # type: ignore[no-untyped-def]
    from lerobot.datasets.lerobot_dataset import LeRobotDataset

    return LeRobotDataset(REPO, root=root)


def test_dataset_and_dataloader_give_float_images_without_wrapped_depth(
    lerobot_home, offline, labelled
):
    import torch

    width, height = labelled.camera  # as simulate wrote it into raw/acquisition.toml
    root = lerobot_home / REPO
    dataset = _dataset(root)
    assert dataset.meta.camera_keys == [RGB_KEY, DEPTH_KEY]
    assert dataset.num_episodes == 2
    info = json.loads((root / "meta/info.json").read_text())
    assert len(dataset) == info["total_frames"]
    exact = pd.read_parquet(root / "depth_mm/chunk-000/file-001.parquet")
    first = int(exact["index"].iloc[0])
    for row in (0, len(exact) // 2, len(exact) - 1):
        item = dataset[first + row]
        depth = item[DEPTH_KEY]
        assert depth.dtype == torch.float32 and tuple(depth.shape) == (3, height, width)
        assert float(depth.min()) >= 0.0 and float(depth.max()) <= 1.0
        mm = cv2.imdecode(np.frombuffer(exact["depth_mm"].iloc[row]["bytes"], np.uint8), -1)
        wanted = depth_visual(mm).transpose(2, 0, 1).astype(np.float32) / 255.0
        assert float(np.abs(depth.numpy() - wanted).mean()) < 2.0 / 255.0  # H.264, not wrapped
        assert int(item["episode_index"]) == 1 and int(item["frame_index"]) == row
        assert item[RGB_KEY].dtype == torch.float32
    loader = torch.utils.data.DataLoader(dataset, batch_size=64, shuffle=True, num_workers=1)
    batches = 0
    for batch in loader:
        assert (
            batch[RGB_KEY].shape[1:] == (3, height, width)
            and batch[DEPTH_KEY].dtype == torch.float32
        )
        state = batch["observation.state"]
        assert not torch.isnan(state).any() and not torch.isnan(batch["action"]).any()
        assert set(torch.unique(state[:, 2:]).tolist()) <= {0.0, 1.0}  # contacts: no -1
        batches += 1
        if batches == 3:
            break
    assert batches == 3


def test_stats_pass_lerobots_check_and_match_its_own(lerobot_home, offline):
    from lerobot.datasets.compute_stats import (
        _assert_type_and_shape,
        aggregate_stats,
        compute_episode_stats,
    )
    from lerobot.datasets.utils import load_stats

    root = lerobot_home / REPO
    dataset = _dataset(root)
    stats = load_stats(root)
    _assert_type_and_shape([stats])
    episodes = pd.read_parquet(root / "meta/episodes/chunk-000/file-000.parquet")
    per_episode = []
    for _, record in episodes.iterrows():
        episode: dict[str, dict[str, np.ndarray]] = {}
        for column, value in record.items():
            if str(column).startswith("stats/"):
                _, key, name = str(column).split("/")
                array = np.array(
                    value.tolist() if hasattr(value, "tolist") else value, dtype=object
                )
                episode.setdefault(key, {})[name] = np.array(
                    _nested(array), dtype=np.float64 if name != "count" else np.int64
                )
        per_episode.append(episode)
    _assert_type_and_shape(per_episode)  # what lerobot-edit-dataset checks
    merged = aggregate_stats(per_episode)
    for key, feature in stats.items():
        for name in ("min", "max", "mean", "std", "count"):
            assert np.allclose(merged[key][name], feature[name]), (key, name)
    # LeRobot's own per-episode stats of the numeric features (its quantiles are histogram
    # estimates: within a hundredth of the range of ours, which are exact)
    features = {k: v for k, v in dataset.meta.features.items() if v["dtype"] not in ("video",)}
    rows = dataset.hf_dataset.with_format(None).to_pandas()
    first = rows[rows["episode_index"] == 0]
    data = {key: np.stack(first[key].to_numpy()).astype(np.float64) for key in features}
    data = {key: value.reshape(len(first), -1) for key, value in data.items()}
    theirs = compute_episode_stats(data, features)
    ours = per_episode[0]
    for key in ("observation.state", "action", "label", "observation.state_valid"):
        span = np.maximum(ours[key]["max"] - ours[key]["min"], 1e-9)
        for name in ("min", "max", "mean", "std"):
            assert np.allclose(theirs[key][name], ours[key][name], atol=1e-5), (key, name)
        for name in ("q01", "q10", "q50", "q90", "q99"):
            assert (np.abs(theirs[key][name] - ours[key][name]) <= span / 100).all(), (key, name)


def _nested(value: object) -> object:
    """Object arrays of arrays (pandas' reading of nested lists) as plain nested lists."""
    if isinstance(value, np.ndarray):
        return [_nested(item) for item in value.tolist()] if value.dtype == object else value
    if isinstance(value, list):
        return [_nested(item) for item in value]
    return value


def _tool(name: str) -> str:
    return str(Path(sys.executable).with_name(name))


@pytest.mark.slow
def test_delete_episodes_writes_a_dataset_lerobot_loads(lerobot_home, offline, tmp_path):
    source = lerobot_home / REPO
    edited = "walkit/demo_edited"
    done = subprocess.run(
        [
            _tool("lerobot-edit-dataset"),
            "--repo_id",
            REPO,
            "--new_repo_id",
            edited,
            "--operation.type",
            "delete_episodes",
            "--operation.episode_indices",
            "[0]",
        ],
        env=offline,
        capture_output=True,
        text=True,
        timeout=600,
    )
    assert done.returncode == 0, done.stdout[-2000:] + done.stderr[-4000:]
    result = _dataset(lerobot_home / edited)
    assert result.num_episodes == 1
    kept = pd.read_parquet(source / "data/chunk-000/file-001.parquet")
    assert len(result) == len(kept)
    item = result[10]
    assert np.allclose(item["observation.state"].numpy(), kept["observation.state"].iloc[10])
    stats = json.loads((lerobot_home / edited / "meta/stats.json").read_text())
    assert np.asarray(stats[DEPTH_KEY]["mean"]).shape == (3, 1, 1)
    shutil.rmtree(lerobot_home / edited)


@pytest.mark.slow
def test_viewer_saves_an_episode_recording(lerobot_home, offline, tmp_path):
    done = subprocess.run(
        [
            _tool("lerobot-dataset-viz"),
            "--repo-id",
            REPO,
            "--root",
            str(lerobot_home / REPO),
            "--episode-index",
            "1",
            "--save",
            "1",
            "--output-dir",
            str(tmp_path),
            "--num-workers",
            "0",
        ],
        env=offline,
        capture_output=True,
        text=True,
        timeout=600,
    )
    assert done.returncode == 0, done.stdout[-2000:] + done.stderr[-4000:]
    (recording,) = tmp_path.glob("*.rrd")
    assert recording.read_bytes()[:4] == b"RRF2"  # rerun's recording file
    assert recording.stat().st_size > 100_000  # both cameras of every frame
