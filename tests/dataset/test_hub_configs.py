"""--embed-images for every config: transitions/ and untrimmed/ shards, the card, push, rebuilds."""

from __future__ import annotations

import dataclasses
import re
import shutil
from pathlib import Path

import cv2
import numpy as np
import pandas as pd
import pyarrow.parquet as pq
import pytest

from walkit_data.contracts import CLASS_NAMES
from walkit_data.dataset import hub
from walkit_data.dataset.build import build_balanced
from walkit_data.dataset.files import (
    IMAGE_KINDS,
    TRANSITIONS_DIR,
    UNTRIMMED_DIR,
    read_frame_tables,
    trial_tables,
)
from walkit_data.dataset.manifest import read_manifest, verify_dataset

from .conftest import SMALL
from .test_hub import _cli, _Recorder, uploaded_files

CONFIG_SHARD = re.compile(
    r"^(transitions|untrimmed)/(train|validation|test)-(\d{5})-of-(\d{5})\.parquet$"
)
HUB = {"train": "train", "val": "validation", "test": "test"}
EMBEDDED = dataclasses.replace(SMALL, embed_images=True)


def _bound(synced_frame_bytes: int) -> int:
    """A shard bound of a dozen frames: every split of the small build gets several shards."""
    return 12 * synced_frame_bytes


@pytest.fixture(scope="module")
def sharded(small_synced: Path, built, tmp_path_factory: pytest.TempPathFactory):
    """An image-embedded build with a tiny MAX_SHARD_BYTES; returns (out, bound, summary)."""
    _, plain, _ = built
    table = read_frame_tables(plain)
    one = sum((plain / table[f"{k}_path"].iloc[0]).stat().st_size for k in IMAGE_KINDS)
    bound = _bound(one + hub.ROW_OVERHEAD_BYTES)
    out = tmp_path_factory.mktemp("sharded") / "dataset"
    with pytest.MonkeyPatch.context() as patch:
        patch.setattr(hub, "MAX_SHARD_BYTES", bound)
        summary = build_balanced(small_synced, out, options=EMBEDDED, jobs=2, show_progress=False)
    return out, bound, summary


def _config_shards(out: Path, config: str) -> dict[str, list[str]]:
    """Hub split -> the shard names of `config` at the top of its folder, in name order."""
    found: dict[str, list[str]] = {}
    for path in sorted((out / config).glob("*.parquet")):
        relative = path.relative_to(out).as_posix()
        match = CONFIG_SHARD.match(relative)
        assert match, relative
        found.setdefault(match[2], []).append(relative)
    return found


def _trial_rows(out: Path, config: str) -> dict[str, pd.DataFrame]:
    """Hub split -> the per-trial tables of `config` concatenated (sorted by subject, trial)."""
    parts: dict[str, list[pd.DataFrame]] = {}
    for path in trial_tables(out, config):
        table = pd.read_parquet(path)
        parts.setdefault(HUB[str(table["split"].iloc[0])], []).append(table)
    return {hub: pd.concat(tables, ignore_index=True) for hub, tables in parts.items()}


@pytest.mark.parametrize("config", [TRANSITIONS_DIR, UNTRIMMED_DIR])
def test_config_shards_hold_the_trial_tables_rows_in_order_with_their_pngs(sharded, config):
    out, bound, _ = sharded
    shards = _config_shards(out, config)
    expected = _trial_rows(out, config)
    assert set(shards) == set(expected) and shards
    for split, names in shards.items():
        assert len(names) >= 2  # the tiny bound cuts every split
        assert [int(CONFIG_SHARD.match(n)[3]) for n in names] == list(range(len(names)))
        assert {int(CONFIG_SHARD.match(n)[4]) for n in names} == {len(names)}
        tables = []
        for name in names:
            path = out / name
            assert path.stat().st_size <= bound, name
            metadata = pq.ParquetFile(path).metadata
            for group in range(metadata.num_row_groups):
                assert metadata.row_group(group).num_rows <= hub.ROW_GROUP_ROWS
            features = hub.hf_features(pq.read_schema(path))
            assert features["label"]["_type"] == "ClassLabel"
            assert all(features[kind] == {"_type": "Image"} for kind in IMAGE_KINDS)
            tables.append(pq.read_table(path))
        whole = pd.concat([t.to_pandas() for t in tables], ignore_index=True)
        rows = expected[split]
        assert list(whole.columns) == [*rows.columns, *IMAGE_KINDS]
        pd.testing.assert_frame_equal(whole[list(rows.columns)], rows, check_dtype=False)
        for kind in IMAGE_KINDS:
            for value, relative in zip(whole[kind], rows[f"{kind}_path"], strict=True):
                if pd.isna(relative):
                    assert value is None
                else:
                    assert value["path"] == relative
                    assert value["bytes"] == (out / relative).read_bytes()


def test_readers_do_not_take_the_config_shards_for_trial_tables(sharded):
    out, _, summary = sharded
    for config in (TRANSITIONS_DIR, UNTRIMMED_DIR):
        assert all(p.name == "frames.parquet" for p in trial_tables(out, config))
    assert len(read_frame_tables(out)) == summary.frames
    assert verify_dataset(out, decode=False).files > 0
    listed = set(read_manifest(out).files)
    assert set(_config_shards(out, TRANSITIONS_DIR)["train"]) <= listed


def _decoded_equals_png(row: dict, out: Path) -> None:
    for kind in IMAGE_KINDS:
        relative = row[f"{kind}_path"]
        if relative is None:
            assert row[kind] is None
            continue
        png = cv2.imread(str(out / relative), cv2.IMREAD_UNCHANGED)
        pixels = np.asarray(row[kind])
        if png.ndim == 3:
            png = png[:, :, ::-1]  # OpenCV's BGR
        assert pixels.dtype == png.dtype and np.array_equal(pixels, png), relative


def _load(out: Path, tmp_path: Path, monkeypatch, config: str | None = None):
    import datasets

    monkeypatch.setenv("HF_DATASETS_OFFLINE", "1")
    monkeypatch.setenv("HF_HUB_OFFLINE", "1")
    monkeypatch.setattr(datasets.config, "HF_HUB_OFFLINE", True)
    return datasets.load_dataset(str(out), config, cache_dir=str(tmp_path / "cache"))


@pytest.mark.parametrize("config", [TRANSITIONS_DIR, UNTRIMMED_DIR])
def test_load_dataset_gives_each_config_with_labels_and_the_png_pixels(
    sharded, config, tmp_path, monkeypatch
):
    import datasets

    out, _, _ = sharded
    splits = _load(out, tmp_path, monkeypatch, config)
    expected = _trial_rows(out, config)
    assert set(splits) == set(expected)
    for split, part in splits.items():
        rows = expected[split]
        assert part.num_rows == len(rows)
        label = part.features["label"]
        assert isinstance(label, datasets.ClassLabel) and label.names == list(CLASS_NAMES)
        assert all(isinstance(part.features[kind], datasets.Image) for kind in IMAGE_KINDS)
        assert part["frame_index"] == rows["frame_index"].tolist()
        assert part["label"] == rows["label"].tolist()
        for row in part:
            _decoded_equals_png(row, out)


def test_the_balanced_config_is_unchanged_by_the_other_configs_shards(
    sharded, built, tmp_path, monkeypatch
):
    import datasets

    out, _, summary = sharded
    _, plain, _ = built
    assert len(list((out / "data").glob("train-*.parquet"))) >= 2
    pd.testing.assert_frame_equal(read_frame_tables(out), read_frame_tables(plain))
    splits = _load(out, tmp_path, monkeypatch)
    assert {name: part.num_rows for name, part in splits.items()} == {
        HUB[s]: summary.splits[s]["frames"] for s in ("train", "test")
    }
    assert isinstance(splits["train"].features["label"], datasets.ClassLabel)
    for row in splits["test"].select(range(5)):
        _decoded_equals_png(row, out)


def test_card_points_every_config_at_its_shards(sharded):
    out, _, _ = sharded
    import yaml

    header = yaml.safe_load((out / "README.md").read_text().split("---\n", 2)[1])
    configs = {c["config_name"]: c["data_files"] for c in header["configs"]}
    assert configs["transitions"] == [{"split": "train", "path": "transitions/train-*.parquet"}]
    assert configs["untrimmed"] == [{"split": "test", "path": "untrimmed/test-*.parquet"}]
    for info in header["dataset_info"]:
        images = [f["name"] for f in info["features"] if f["dtype"] == "image"]
        assert images == list(IMAGE_KINDS), info["config_name"]


def test_plain_card_lists_the_trial_tables_without_images(built):
    _, out, _ = built
    import yaml

    header = yaml.safe_load((out / "README.md").read_text().split("---\n", 2)[1])
    configs = {c["config_name"]: c["data_files"] for c in header["configs"]}
    for config in (TRANSITIONS_DIR, UNTRIMMED_DIR):
        listed = sorted(p for entry in configs[config] for p in entry["path"])
        assert listed == [p.relative_to(out).as_posix() for p in trial_tables(out, config)]
    for info in header["dataset_info"]:
        assert all(f["dtype"] != "image" for f in info["features"])
    assert not list((out / TRANSITIONS_DIR).glob("*.parquet"))
    assert not list((out / UNTRIMMED_DIR).glob("*.parquet"))


def test_rebuild_without_embed_images_removes_the_config_shards(small_synced, built, sharded):
    out, _, _ = sharded
    _, plain, _ = built
    copy = out.parent / "rebuilt"
    shutil.copytree(out, copy)
    mine = copy / TRANSITIONS_DIR / "notes.parquet"  # a person's file: kept
    mine.write_bytes(b"ours")
    build_balanced(small_synced, copy, options=SMALL, jobs=1, show_progress=False)
    assert [p.name for p in (copy / TRANSITIONS_DIR).glob("*.parquet")] == ["notes.parquet"]
    assert not list((copy / UNTRIMMED_DIR).glob("*.parquet"))
    assert sorted(p.name for p in (copy / "data").iterdir()) == sorted(
        p.name for p in (plain / "data").iterdir()
    )
    assert (copy / "README.md").read_bytes() == (plain / "README.md").read_bytes()
    listed = read_manifest(copy).files
    assert not any(CONFIG_SHARD.match(name) for name in listed)
    mine.unlink()
    verify_dataset(copy, decode=False)


def test_rebuild_with_another_bound_replaces_the_config_shards(small_synced, sharded):
    out, bound, _ = sharded
    copy = out.parent / "rebound"
    shutil.copytree(out, copy)
    before = set(_config_shards(copy, UNTRIMMED_DIR)["test"])
    with pytest.MonkeyPatch.context() as patch:
        patch.setattr(hub, "MAX_SHARD_BYTES", 2 * bound)
        build_balanced(small_synced, copy, options=EMBEDDED, jobs=1, show_progress=False)
    after = set(_config_shards(copy, UNTRIMMED_DIR)["test"])
    assert after and not after & before and len(after) < len(before)
    assert set(read_manifest(copy).files) >= after
    verify_dataset(copy, decode=False)


def _push(root: Path, monkeypatch, capsys) -> dict:
    import huggingface_hub

    recorder = _Recorder()
    monkeypatch.setattr(
        huggingface_hub.HfApi, "create_repo", lambda self, repo_id, **kwargs: repo_id
    )

    def upload_folder(self, **kwargs):
        recorder.calls.append(("upload_folder", kwargs))
        return "commit"

    monkeypatch.setattr(huggingface_hub.HfApi, "upload_folder", upload_folder)
    code, _, err = _cli(["dataset", "push", str(root), "--repo", "lab/walkit"], monkeypatch, capsys)
    assert code == 0, err
    ((_, upload_args),) = recorder.calls
    return upload_args


def test_push_of_an_embedded_build_uploads_only_shards_card_and_meta(sharded, monkeypatch, capsys):
    out, _, _ = sharded
    upload_args = _push(out, monkeypatch, capsys)
    # Many small shards: a large upload, from a staging folder of links (the client's resume
    # state must not go into the dataset folder).
    folder = Path(str(upload_args["folder_path"]))
    assert folder == out / ".walkit-data-push" / "lab--walkit"
    uploaded = uploaded_files(folder, upload_args)
    shards = sorted(
        p.relative_to(out).as_posix()
        for folder in ("data", TRANSITIONS_DIR, UNTRIMMED_DIR)
        for p in (out / folder).glob("*-of-*.parquet")
    )
    assert uploaded == sorted(
        [*shards, "README.md", "meta/info.json", "meta/sequences.parquet", "meta/counts.png"]
    )
    assert not any(name.endswith(".png") and name != "meta/counts.png" for name in uploaded)
    assert len(uploaded) < len(list(out.rglob("*.png"))) / 10
