"""The dataset as the Hugging Face hub expects it: split files, ClassLabel, configs, card, push."""

from __future__ import annotations

import json
import os
import re
import shutil
import socket
import subprocess
import sys
import time
from pathlib import Path

import cv2
import numpy as np
import pandas as pd
import pyarrow.parquet as pq
import pytest

from walkit_data.contracts import CLASS_NAMES
from walkit_data.dataset.build import build_balanced
from walkit_data.dataset.files import read_frame_tables, read_info
from walkit_data.dataset.hub import plan_split_shards
from walkit_data.dataset.manifest import verify_dataset
from walkit_data.decoder.data import read_frames as decoder_read_frames
from walkit_data.extras import MissingExtraError, install_command, require

from .conftest import SMALL

SHARD_NAME = re.compile(r"^(train|validation|test)-(\d{5})-of-(\d{5})\.parquet$")


def _cli(argv: list[str], monkeypatch, capsys) -> tuple[int, str, str]:
    from walkit_data.cli import main

    monkeypatch.setattr(sys, "argv", ["walkit-data", *argv])
    code = 0
    try:
        main()
    except SystemExit as exc:
        code = int(exc.code or 0)
    captured = capsys.readouterr()
    return code, captured.out, captured.err


def _hf_env(tmp_path: Path) -> dict[str, str]:
    """A subprocess environment whose Hugging Face caches live in tmp_path, offline."""
    src = Path(__file__).resolve().parents[2] / "src"
    return {
        **os.environ,
        "HF_HOME": str(tmp_path / "hf-home"),
        "HF_DATASETS_CACHE": str(tmp_path / "hf-cache"),
        "HF_HUB_OFFLINE": "1",
        "PYTHONPATH": os.pathsep.join([str(src), os.environ.get("PYTHONPATH", "")]),
    }


def test_data_folder_holds_one_file_per_split_named_as_the_hub_expects(built):
    _, out, summary = built
    names = sorted(p.name for p in (out / "data").iterdir())
    # SMALL has no validation subject: an empty split gets no file (datasets cannot read one).
    assert names == ["test-00000-of-00001.parquet", "train-00000-of-00001.parquet"]
    assert summary.splits["val"]["frames"] == 0
    for name in names:
        split = {"validation": "val"}.get(name.split("-")[0], name.split("-")[0])
        table = pd.read_parquet(out / "data" / name)
        assert set(table["split"]) <= {split}
        assert len(table) == summary.splits[split]["frames"]
    features = json.loads(pq.read_schema(out / "data" / names[1]).metadata[b"huggingface"])
    assert features["info"]["features"]["label"] == {
        "names": list(CLASS_NAMES),
        "_type": "ClassLabel",
    }
    assert verify_dataset(out, decode=False).files > 0


def test_load_dataset_gives_three_splits_with_named_labels(built, tmp_path):
    import datasets

    _, out, summary = built
    started = time.perf_counter()
    splits = datasets.load_dataset(str(out), cache_dir=str(tmp_path / "cache"))
    elapsed = time.perf_counter() - started
    assert set(splits) == {"train", "test"}  # SMALL has no validation subject
    for hub, split in (("train", "train"), ("test", "test")):
        assert splits[hub].num_rows == summary.splits[split]["frames"]
    label = splits["train"].features["label"]
    assert isinstance(label, datasets.ClassLabel) and label.names == list(CLASS_NAMES)
    assert splits["train"].features["rgb_path"].dtype in ("string", "large_string")
    row = splits["test"][0]
    assert (out / row["rgb_path"]).is_file()  # a path, not a decoded image
    table = read_frame_tables(out)
    first = table[table["split"] == "test"].iloc[0]
    assert row["label"] == int(first["label"]) and row["rgb_path"] == first["rgb_path"]
    untrimmed = datasets.load_dataset(str(out), "untrimmed", cache_dir=str(tmp_path / "cache"))
    assert set(untrimmed) == {"test"} and untrimmed["test"].num_rows == summary.untrimmed_frames
    assert untrimmed["test"].features["label"].names == list(CLASS_NAMES)
    transitions = datasets.load_dataset(str(out), "transitions", cache_dir=str(tmp_path / "cache"))
    assert sum(part.num_rows for part in transitions.values()) == summary.transition_frames
    print(f"load_dataset: {elapsed:.2f} s, {len(list(out.rglob('*')))} files")


def test_card_front_matter_declares_configs_license_and_class_label(built):
    _, out, _ = built
    text = (out / "README.md").read_text()
    assert text.startswith("---\n")
    header = text.split("---\n", 2)[1]
    import yaml  # datasets' own dependency

    meta = yaml.safe_load(header)
    assert meta["license"] and meta["tags"] and meta["task_categories"]
    configs = {c["config_name"]: c for c in meta["configs"]}
    assert set(configs) == {"balanced", "transitions", "untrimmed"}
    assert configs["balanced"]["default"] is True
    assert {f["split"] for f in configs["balanced"]["data_files"]} == {"train", "test"}
    for info in meta["dataset_info"]:
        (label,) = [f for f in info["features"] if f["name"] == "label"]
        names = label["dtype"]["class_label"]["names"]
        assert names == {str(i): name for i, name in enumerate(CLASS_NAMES)}


def _card_blocks(card: Path) -> list[str]:
    return re.findall(r"```python\n(.*?)```", card.read_text(), flags=re.DOTALL)


def test_card_examples_run_verbatim(built, tmp_path):
    _, out, _ = built
    shutil.copytree(out, tmp_path / "dataset")
    blocks = _card_blocks(tmp_path / "dataset" / "README.md")
    assert len(blocks) == 4
    joined = "\n".join(blocks)
    for tool in ("pandas", "torch", "datasets", "duckdb"):
        assert f"import {tool}" in joined or f"from {tool}" in joined
    for block in blocks:
        result = subprocess.run(
            [sys.executable, "-c", block],
            cwd=tmp_path,
            env=_hf_env(tmp_path),
            capture_output=True,
            text=True,
            timeout=300,
        )
        assert result.returncode == 0, f"{block}\n{result.stderr}"
        assert result.stdout.strip()
    duckdb_out = subprocess.run(
        [sys.executable, "-c", blocks[3]],
        cwd=tmp_path,
        env=_hf_env(tmp_path),
        capture_output=True,
        text=True,
        timeout=120,
    ).stdout
    assert "train" in duckdb_out and "test" in duckdb_out


def test_embedded_images_are_the_png_bytes_in_shards(small_synced, tmp_path):
    import datasets

    out = tmp_path / "dataset"
    options = SMALL.__class__(**{**SMALL.__dict__, "embed_images": True})
    summary = build_balanced(small_synced, out, options=options, jobs=2, show_progress=False)
    assert (out / "images").is_dir()  # the PNG files stay
    splits = datasets.load_dataset(str(out), cache_dir=str(tmp_path / "cache"))
    assert isinstance(splits["train"].features["rgb"], datasets.Image)
    row = splits["train"][3]
    png = cv2.imread(str(out / row["rgb_path"]), cv2.IMREAD_COLOR)[:, :, ::-1]
    assert np.array_equal(np.asarray(row["rgb"].convert("RGB")), png)
    depth = np.asarray(row["depth"])
    assert np.array_equal(depth, cv2.imread(str(out / row["depth_path"]), cv2.IMREAD_UNCHANGED))
    assert splits["train"].num_rows == summary.splits["train"]["frames"]
    assert verify_dataset(out, decode=False).files > 0
    frames = decoder_read_frames(out)  # the decoder reads the shards without the image bytes
    assert "rgb" not in frames.columns and len(frames) == summary.frames
    # Shards of a bounded size: a small bound cuts the train split into several files.
    table = read_frame_tables(out)
    one_frame = sum((out / table[f"{k}_path"].iloc[0]).stat().st_size for k in ("rgb", "depth"))
    planned = plan_split_shards(out, table, embed_images=True, max_bytes=40 * one_frame)
    train = [name for name, _ in planned if "/train-" in name]
    assert len(train) > 1
    assert all(SHARD_NAME.match(Path(name).name) for name, _ in planned)
    assert sum(len(rows) for _, rows in planned) == len(table)
    assert train[-1].endswith(f"-of-{len(train):05d}.parquet")


def test_decoder_refuses_a_lost_shard(built, tmp_path):
    from walkit_data.decoder.data import DatasetFiles
    from walkit_data.decoder.errors import DecoderError

    _, out, _ = built
    copy = tmp_path / "dataset"
    shutil.copytree(out, copy)
    (copy / "data" / "test-00000-of-00001.parquet").unlink()
    with pytest.raises(DecoderError, match=r"test-00000-of-00001\.parquet"):
        decoder_read_frames(copy, DatasetFiles(copy))


def uploaded_files(root: Path, upload_args: dict[str, object]) -> list[str]:
    """The files upload_folder takes: huggingface_hub's own filter over the folder's files."""
    from huggingface_hub.utils import filter_repo_objects

    files = sorted(p.relative_to(root).as_posix() for p in root.rglob("*") if p.is_file())
    return sorted(
        filter_repo_objects(
            files,
            allow_patterns=upload_args.get("allow_patterns"),  # type: ignore[arg-type]
            ignore_patterns=upload_args.get("ignore_patterns"),  # type: ignore[arg-type]
        )
    )


class _Recorder:
    def __init__(self) -> None:
        self.calls: list[tuple[str, dict[str, object]]] = []


def _hub_recorder(monkeypatch, *, large_folder: bool = False) -> _Recorder:
    """HfApi's create_repo and uploads recorded, not sent (the hub client is not a reader)."""
    import huggingface_hub

    recorder = _Recorder()

    def create_repo(self, repo_id, **kwargs):
        recorder.calls.append(("create_repo", {"repo_id": repo_id, **kwargs}))
        return f"https://huggingface.co/datasets/{repo_id}"

    def upload_folder(self, **kwargs):
        recorder.calls.append(("upload_folder", kwargs))
        return "commit"

    def upload_large_folder(self, **kwargs):
        recorder.calls.append(("upload_large_folder", kwargs))

    monkeypatch.setattr(huggingface_hub.HfApi, "create_repo", create_repo)
    monkeypatch.setattr(huggingface_hub.HfApi, "upload_folder", upload_folder)
    if large_folder:  # the client of huggingface_hub 0.25 to 1.x (2.x resumes in upload_folder)
        monkeypatch.setattr(
            huggingface_hub.HfApi, "upload_large_folder", upload_large_folder, raising=False
        )
    else:
        monkeypatch.delattr(huggingface_hub.HfApi, "upload_large_folder", raising=False)
    return recorder


def _copy(built, tmp_path: Path) -> Path:
    _, out, _ = built
    copy = tmp_path / "dataset"
    shutil.copytree(out, copy)
    return copy


def test_dry_run_lists_the_embedded_upload_and_sends_nothing(built, tmp_path, monkeypatch, capsys):
    out = _copy(built, tmp_path)
    recorder = _hub_recorder(monkeypatch)
    png_files = sum(1 for p in out.rglob("*.png"))
    code, stdout, err = _cli(
        ["dataset", "push", str(out), "--repo", "lab/walkit", "--dry-run"], monkeypatch, capsys
    )
    assert code == 0, err
    assert recorder.calls == [] and not (out / ".walkit-data-push").exists()
    *listed, last = stdout.strip().splitlines()
    names = [line.split()[1] for line in listed]
    assert len(names) <= 100 < png_files  # the build holds a PNG per image, the push none
    assert "data/train-00000-of-00001.parquet" in names and "README.md" in names
    assert not [name for name in names if name.endswith(".png") and name != "meta/counts.png"]
    assert last.startswith(f"dry run: would push {len(names)} files, ")
    assert "embedded shards built from the PNGs, one commit to lab/walkit" in last
    sizes = [int(line.split()[0].replace(",", "")) for line in listed]
    assert f"{sum(sizes):,} bytes" in last


def test_push_of_a_build_without_images_uploads_embedded_shards(
    built, tmp_path, monkeypatch, capsys
):
    datasets = pytest.importorskip("datasets")
    out = _copy(built, tmp_path)
    recorder = _hub_recorder(monkeypatch)
    code, stdout, err = _cli(
        ["dataset", "push", str(out), "--repo", "lab/walkit"], monkeypatch, capsys
    )
    assert code == 0, err
    assert stdout.startswith(f"pushed {out} to https://huggingface.co/datasets/lab/walkit")
    (create, create_args), (upload, upload_args) = recorder.calls
    assert create == "create_repo" and create_args["repo_type"] == "dataset"
    assert create_args["repo_id"] == "lab/walkit" and create_args["exist_ok"] is True
    staging = out / ".walkit-data-push" / "lab--walkit"
    assert upload == "upload_folder" and upload_args["folder_path"] == str(staging)
    assert upload_args["repo_id"] == "lab/walkit" and upload_args["repo_type"] == "dataset"
    sent = uploaded_files(staging, upload_args)
    assert len(sent) <= 100 and "README.md" in sent and "meta/info.json" in sent
    assert not [name for name in sent if name.endswith(".png") and name != "meta/counts.png"]
    verify_dataset(out, decode=False)  # the dataset folder itself is as built
    info = json.loads((staging / "meta/info.json").read_text())
    assert info["source"]["options"]["embed_images"] is True
    # The staged folder is what an embedded build holds: its configs load with the images.
    cache = str(tmp_path / "hf-cache")
    balanced = datasets.load_dataset(str(staging), cache_dir=cache)
    first = balanced["train"][0]
    png = (out / first["rgb_path"]).read_bytes()
    assert np.array_equal(
        np.asarray(first["rgb"]), cv2.cvtColor(cv2.imdecode(np.frombuffer(png, np.uint8), -1),
                                               cv2.COLOR_BGR2RGB)
    )  # fmt: skip
    assert sum(len(split) for split in balanced.values()) == len(read_frame_tables(out))
    for config in ("transitions", "untrimmed"):
        header = (staging / "README.md").read_text().split("---\n")[1]
        if f'"config_name": "{config}"' in header:
            loaded = datasets.load_dataset(str(staging), config, cache_dir=cache)
            assert "rgb" in next(iter(loaded.values())).features
    # A rerun reuses the staging (same manifest): the shards are not rewritten.
    shard = staging / "data/train-00000-of-00001.parquet"
    before = shard.stat().st_mtime_ns
    code, _, err = _cli(["dataset", "push", str(out), "--repo", "lab/walkit"], monkeypatch, capsys)
    assert code == 0, err
    assert shard.stat().st_mtime_ns == before


@pytest.mark.parametrize("large_folder", [True, False])
def test_a_large_push_goes_through_the_resumable_upload(
    built, tmp_path, monkeypatch, capsys, large_folder
):
    from walkit_data.dataset import hub_push

    out = _copy(built, tmp_path)
    recorder = _hub_recorder(monkeypatch, large_folder=large_folder)
    monkeypatch.setattr(hub_push, "LARGE_UPLOAD_FILES", 3)
    code, stdout, err = _cli(
        ["dataset", "push", str(out), "--repo", "lab/walkit", "--revision", "v1"],
        monkeypatch,
        capsys,
    )
    assert code == 0, err
    (_, _), (upload, args) = recorder.calls
    assert upload == ("upload_large_folder" if large_folder else "upload_folder")
    assert args["folder_path"] == str(out / ".walkit-data-push" / "lab--walkit--v1")
    assert args["revision"] == "v1" and args["repo_type"] == "dataset"
    assert "resumable large-folder upload" in stdout


def _refusing_port() -> int:
    with socket.socket() as probe:
        probe.bind(("127.0.0.1", 0))
        return int(probe.getsockname()[1])  # closed again: connections to it are refused


def test_push_to_an_endpoint_that_refuses_fails_in_one_line(built, tmp_path):
    out = _copy(built, tmp_path)
    endpoint = f"http://127.0.0.1:{_refusing_port()}"
    push = ["--repo", "lab/walkit", "--endpoint", endpoint]
    result = subprocess.run(
        [sys.executable, "-m", "walkit_data.cli", "dataset", "push", str(out), *push],
        env={**_hf_env(tmp_path), "HF_HUB_OFFLINE": "0", "HF_TOKEN": "hf_test"},
        capture_output=True,
        text=True,
        timeout=120,
    )
    assert result.returncode == 1
    (line,) = result.stderr.strip().splitlines()
    assert line.startswith(f"error: {out}: upload to lab/walkit failed")


def test_push_refuses_a_changed_dataset_before_uploading(built, tmp_path, monkeypatch, capsys):
    import huggingface_hub

    _, out, _ = built
    copy = tmp_path / "dataset"
    shutil.copytree(out, copy)
    table = copy / "data" / "train-00000-of-00001.parquet"
    frames = pd.read_parquet(table)
    frames["label"] = (frames["label"] + 1) % 4
    frames.to_parquet(table, index=False)
    calls: list[str] = []
    monkeypatch.setattr(
        huggingface_hub.HfApi, "create_repo", lambda self, *a, **k: calls.append("create")
    )
    code, _, err = _cli(["dataset", "push", str(copy), "--repo", "lab/walkit"], monkeypatch, capsys)
    assert code == 1 and calls == []
    (line,) = err.strip().splitlines()
    assert line.startswith(f"error: {table}: ") and "differs from manifest.json" in line


def test_push_rejects_a_repo_that_is_not_org_name(built, monkeypatch, capsys):
    _, out, _ = built
    for bad in ("walkit", "lab/", "lab/wal kit", "a/b/c"):
        code, _, err = _cli(["dataset", "push", str(out), "--repo", bad], monkeypatch, capsys)
        assert code == 2, (bad, err)  # a usage error
        assert "--repo" in err and "ORG/NAME" in err and repr(bad) in err


def test_a_missing_extra_names_it(monkeypatch):
    monkeypatch.setitem(sys.modules, "huggingface_hub", None)  # import raises ImportError
    with pytest.raises(MissingExtraError) as caught:
        require("huggingface_hub", "hf", "pushing a dataset")
    assert str(caught.value) == (
        "pushing a dataset needs huggingface_hub: install the extra with " + install_command("hf")
    )


def test_rebuild_removes_the_single_frame_table_of_the_old_layout(small_synced, built, tmp_path):
    _, out, _ = built
    copy = tmp_path / "dataset"
    shutil.copytree(out, copy)
    old = copy / "data" / "frames.parquet"  # what a build before the split files wrote
    read_frame_tables(copy).to_parquet(old, index=False)
    marker = json.loads((copy / ".walkit-data").read_text())
    marker["files"] = sorted({*marker.get("files", []), "data/frames.parquet"})
    (copy / ".walkit-data").write_text(json.dumps(marker))
    mine = copy / "data" / "notes.txt"  # a person's file: kept
    mine.write_text("ours")
    build_balanced(small_synced, copy, options=SMALL, jobs=1, show_progress=False, force=True)
    assert not old.exists() and mine.read_text() == "ours"
    assert sorted(p.name for p in (copy / "data").glob("*.parquet")) == [
        "test-00000-of-00001.parquet",
        "train-00000-of-00001.parquet",
    ]


def test_frame_tables_name_the_label_and_null_a_valid_masks_reason(built):
    _, out, _ = built
    frames = read_frame_tables(out)
    names = frames["label"].map(dict(enumerate(CLASS_NAMES)))
    assert list(frames["label_name"]) == list(names)
    assert frames["mask_reason"][frames["mask_valid"]].isna().all()
    assert frames["mask_reason"][~frames["mask_valid"]].notna().all()
    untrimmed = pd.concat(
        pd.read_parquet(p) for p in (out / "untrimmed").glob("*/*/frames.parquet")
    )
    unlabelled = untrimmed["label"] == -1
    assert untrimmed.loc[unlabelled, "label_name"].isna().all()
    assert list(untrimmed.loc[~unlabelled, "label_name"]) == list(
        untrimmed.loc[~unlabelled, "label"].map(dict(enumerate(CLASS_NAMES)))
    )
    import duckdb  # the card's query, by name

    shards = str(out / "data" / "*.parquet")
    by_name = duckdb.sql(f"SELECT label_name, count(*) FROM '{shards}' GROUP BY ALL").fetchall()
    assert dict(by_name) == frames["label_name"].value_counts().to_dict()


def test_card_text_names_only_the_configs_its_front_matter_declares(built, tmp_path):
    from walkit_data.dataset.card import write_card
    from walkit_data.dataset.hub import ConfigFiles, balanced_features, card_front_matter

    _, out, summary = built
    info = read_info(out)
    frames = read_frame_tables(out)
    names = [p.relative_to(out).as_posix() for p in sorted((out / "data").glob("*.parquet"))]
    tables = {"transitions": {"train": ["transitions/S01/T01/frames.parquet"]}}  # no untrimmed
    front = card_front_matter(balanced_features(frames, embed_images=False), names,
                              ConfigFiles(tables))  # fmt: skip
    write_card(tmp_path / "README.md", info, summary, front_matter=front)
    text = (tmp_path / "README.md").read_text()
    loading = text.split("## Loading")[1].split("## Skipped")[0]
    assert "two configs: `balanced` (the default: `data/`) and `transitions`" in loading
    assert "untrimmed" not in loading
    full = (out / "README.md").read_text()
    assert "declares three configs" in full and '"config_name": "untrimmed"' in full
