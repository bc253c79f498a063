"""The dataset as the Hugging Face hub expects it: per-split Parquet shards, features, card YAML.

`data/{train,validation,test}-NNNNN-of-NNNNN.parquet` hold the balanced frames (the contract's
split `val` is the hub's `validation`). Every frame table carries its `datasets` features in the
Parquet schema's `huggingface` metadata, so `datasets.load_dataset` gives `label` as a
ClassLabel without reading the card. With `embed_images` the shards also hold the PNG bytes as
the hub's `Image` feature (struct {bytes, path}), cut into shards of at most `MAX_SHARD_BYTES`.
`push_dataset` uploads a built folder with `huggingface_hub`.
"""

from __future__ import annotations

import json
import math
from collections.abc import Iterable
from pathlib import Path
from typing import Any, Final

import pandas as pd
import pyarrow as pa  # type: ignore[import-untyped]
import pyarrow.parquet as pq  # type: ignore[import-untyped]

from walkit_data.atomic import atomic_path
from walkit_data.contracts import CLASS_NAMES, SPLITS
from walkit_data.dataset.errors import DatasetError
from walkit_data.dataset.files import DATA_DIR, IMAGE_KINDS
from walkit_data.extras import require

HF_SPLITS: Final[dict[str, str]] = {"train": "train", "val": "validation", "test": "test"}
# The hub's guidance keeps Parquet shards of image data under about 500 MB.
MAX_SHARD_BYTES: Final = 500 * 1024 * 1024
HF_METADATA_KEY: Final = b"huggingface"
LICENSE: Final = "cc-by-4.0"
TAGS: Final[tuple[str, ...]] = ("robotics", "smart-walker", "rgb-d", "gait", "human-motion")
TASK_CATEGORIES: Final[tuple[str, ...]] = ("image-classification", "video-classification")
CONFIGS: Final[tuple[str, ...]] = ("balanced", "transitions", "untrimmed")
# Files of the folder that are the tool's bookkeeping, not the dataset (never uploaded).
PRIVATE_PATTERNS: Final[tuple[str, ...]] = (".walkit-data*", "**/.*.tmp", ".*.tmp")

_IMAGE_TYPE: Final = pa.struct([("bytes", pa.binary()), ("path", pa.string())])


def data_file_name(split: str, shard: int, shards: int) -> str:
    """`data/<hub split>-NNNNN-of-NNNNN.parquet` for contract split `split` (train|val|test)."""
    return f"{DATA_DIR}/{HF_SPLITS[split]}-{shard:05d}-of-{shards:05d}.parquet"


def hf_features(schema: pa.Schema) -> dict[str, Any]:
    """The `datasets` features of a frame table: `label` a ClassLabel, images `Image`."""
    features: dict[str, Any] = {}
    for item in schema:
        if item.name == "label":
            features[item.name] = {"names": list(CLASS_NAMES), "_type": "ClassLabel"}
        elif item.name in IMAGE_KINDS:
            features[item.name] = {"_type": "Image"}
        else:
            features[item.name] = {"dtype": _value_dtype(item.type), "_type": "Value"}
    return features


def balanced_features(frames: pd.DataFrame, *, embed_images: bool) -> dict[str, Any]:
    """The features of the data/ shards that `write_split_shards` writes of `frames`."""
    features = hf_features(pa.Table.from_pandas(frames.head(0), preserve_index=False).schema)
    if embed_images:
        features.update({kind: {"_type": "Image"} for kind in IMAGE_KINDS})
    return features


def _value_dtype(kind: pa.DataType) -> str:
    if pa.types.is_boolean(kind):
        return "bool"
    return str(kind)  # int64, int32, string, large_string: the names `datasets` uses


def with_hf_metadata(table: pa.Table) -> pa.Table:
    """`table` with its features in the schema's `huggingface` metadata (as `datasets` writes)."""
    metadata = dict(table.schema.metadata or {})
    metadata[HF_METADATA_KEY] = json.dumps(
        {"info": {"features": hf_features(table.schema)}}
    ).encode()
    return table.replace_schema_metadata(metadata)


def write_frame_table(target: Path, frame: pd.DataFrame) -> None:
    """Write a frame table atomically as Parquet with its Hugging Face features."""
    table = with_hf_metadata(pa.Table.from_pandas(frame, preserve_index=False))
    with atomic_path(target) as tmp:
        pq.write_table(table, tmp)


def plan_split_shards(
    out: Path, frames: pd.DataFrame, *, embed_images: bool, max_bytes: int = MAX_SHARD_BYTES
) -> list[tuple[str, pd.DataFrame]]:
    """The data/<split>-*.parquet files of the balanced table and the rows of each.

    Every split with frames gets one file (an empty split none: `datasets` cannot read an
    empty Parquet file); with `embed_images`, as many as keep each file's PNG bytes near or
    under `max_bytes` (whole rows, in order).

    Raises:
        DatasetError: a PNG to embed is missing.
    """
    planned: list[tuple[str, pd.DataFrame]] = []
    for split in SPLITS:
        part = frames[frames["split"] == split].reset_index(drop=True)
        if part.empty:
            continue
        groups = _shard_rows(out, part, max_bytes) if embed_images else [part]
        planned.extend(
            (data_file_name(split, shard, len(groups)), rows) for shard, rows in enumerate(groups)
        )
    return planned


def write_split_shards(
    out: Path, planned: list[tuple[str, pd.DataFrame]], *, embed_images: bool
) -> None:
    """Write the files of `plan_split_shards` atomically, with their Hugging Face features.

    Raises:
        DatasetError: a PNG to embed is missing.
    """
    for name, rows in planned:
        table = pa.Table.from_pandas(rows, preserve_index=False)
        if embed_images:
            for kind in IMAGE_KINDS:
                table = table.append_column(kind, _image_column(out, rows[f"{kind}_path"]))
        table = with_hf_metadata(table)
        with atomic_path(out / name) as tmp:
            pq.write_table(table, tmp)


def _shard_rows(out: Path, part: pd.DataFrame, max_bytes: int) -> list[pd.DataFrame]:
    """`part` cut into consecutive row groups whose PNGs stay under `max_bytes` (one at least)."""
    sizes = [
        sum(_size(out, part[f"{kind}_path"].iloc[row]) for kind in IMAGE_KINDS)
        for row in range(len(part))
    ]
    total = sum(sizes)
    count = max(1, math.ceil(total / max_bytes))
    target = total / count
    groups: list[pd.DataFrame] = []
    start, running = 0, 0
    for row, size in enumerate(sizes):
        if running and running + size > target and len(groups) < count - 1:
            groups.append(part.iloc[start:row].reset_index(drop=True))
            start, running = row, 0
        running += size
    groups.append(part.iloc[start:].reset_index(drop=True))
    return groups


def _size(out: Path, relative: object) -> int:
    if not isinstance(relative, str) or not relative:
        return 0
    try:
        return (out / relative).stat().st_size
    except FileNotFoundError as exc:
        raise DatasetError("image to embed is missing", path=out / relative) from exc


def _image_column(out: Path, paths: pd.Series) -> pa.Array:
    values: list[dict[str, Any] | None] = []
    for relative in paths.tolist():
        if not isinstance(relative, str) or not relative:
            values.append(None)
            continue
        path = out / relative
        try:
            values.append({"bytes": path.read_bytes(), "path": relative})
        except FileNotFoundError as exc:
            raise DatasetError("image to embed is missing", path=path) from exc
    return pa.array(values, type=_IMAGE_TYPE)


def card_front_matter(
    features: dict[str, Any],
    balanced: Iterable[str],
    transitions: dict[str, list[str]],
    untrimmed: dict[str, list[str]],
    *,
    pretty_name: str = "WALKit smart-walker motion frames",
) -> str:
    """The YAML front matter of dataset/README.md: license, tags, configs, features.

    Args:
        features: `hf_features` of the balanced table (the other configs share its columns but
            not the image bytes).
        balanced: the data/ files written (`plan_split_shards`): the splits they hold.
        transitions: hub split -> transitions/ frame tables of that split.
        untrimmed: hub split -> untrimmed/ frame tables of that split.
        pretty_name: the card's title on the hub.
    """
    plain = {name: value for name, value in features.items() if name not in IMAGE_KINDS}
    present = {Path(name).name.split("-", 1)[0] for name in balanced}
    balanced_files = [
        {"split": hub, "path": f"{DATA_DIR}/{hub}-*.parquet"}
        for hub in HF_SPLITS.values()
        if hub in present
    ]
    configs: list[dict[str, Any]] = [
        {"config_name": "balanced", "default": True, "data_files": balanced_files}
    ]
    infos = [{"config_name": "balanced", "features": _yaml_features(features)}]
    for name, files in (("transitions", transitions), ("untrimmed", untrimmed)):
        listed = [{"split": hub, "path": paths} for hub, paths in files.items() if paths]
        if listed:
            configs.append({"config_name": name, "data_files": listed})
            infos.append({"config_name": name, "features": _yaml_features(plain)})
    header = {
        "pretty_name": pretty_name,
        "license": LICENSE,
        "task_categories": list(TASK_CATEGORIES),
        "tags": list(TAGS),
        "configs": configs,
        "dataset_info": infos,
    }
    return "---\n" + _yaml(header, 0) + "---\n"


def _yaml_features(features: dict[str, Any]) -> list[dict[str, Any]]:
    """Features in the card's form (`datasets.DatasetInfo._to_yaml_dict`)."""
    listed: list[dict[str, Any]] = []
    for name, feature in features.items():
        kind = feature["_type"]
        if kind == "ClassLabel":
            names = {str(i): label for i, label in enumerate(feature["names"])}
            listed.append({"name": name, "dtype": {"class_label": {"names": names}}})
        elif kind == "Image":
            listed.append({"name": name, "dtype": "image"})
        else:
            listed.append({"name": name, "dtype": feature["dtype"]})
    return listed


def _yaml(value: Any, indent: int) -> str:
    """Block YAML of dicts, lists and scalars (strings double-quoted, JSON escapes)."""
    pad = " " * indent
    lines: list[str] = []
    if isinstance(value, dict):
        for key, item in value.items():
            if isinstance(item, dict | list) and item:
                lines.append(f"{pad}{_scalar(key)}:\n{_yaml(item, indent + 2)}")
            else:
                lines.append(f"{pad}{_scalar(key)}: {_scalar(item)}\n")
    else:
        for item in value:
            body = _yaml(item, indent + 2) if isinstance(item, dict | list) and item else None
            if body is None:
                lines.append(f"{pad}- {_scalar(item)}\n")
            else:
                lines.append(f"{pad}- {body.lstrip()}")
    return "".join(lines)


def _scalar(value: Any) -> str:
    if isinstance(value, bool):
        return "true" if value else "false"
    if isinstance(value, int | float):
        return json.dumps(value)
    if isinstance(value, dict | list):
        return "{}" if isinstance(value, dict) else "[]"
    return json.dumps(str(value))


def push_dataset(
    root: Path,
    repo: str,
    *,
    private: bool = False,
    token: str | None = None,
    endpoint: str | None = None,
    revision: str | None = None,
) -> str:
    """Upload a built dataset folder to a hub dataset repository (created when missing).

    The folder is verified against its manifest first (no image decoding), so a changed or
    half-built folder is never published; the tool's own marker and lock files stay behind.

    Args:
        root: the dataset folder.
        repo: `ORG/NAME` of the dataset repository.
        private: create the repository private.
        token: the hub token (huggingface_hub's own lookup when None).
        endpoint: another hub endpoint (huggingface_hub's default when None).
        revision: the branch to upload to (the default branch when None).

    Returns:
        The URL of the repository (as the hub reports it).

    Raises:
        MissingExtraError: huggingface_hub is not installed.
        DatasetError: `repo` is not ORG/NAME, or the upload failed (with the hub's reason).
        VerifyError: the folder does not match its manifest.
    """
    from walkit_data.dataset.manifest import verify_dataset

    if repo.count("/") != 1 or not all(repo.split("/")):
        raise DatasetError(f"--repo must be ORG/NAME, got {repo!r}", path=root)
    hub = require("huggingface_hub", "hf", "pushing a dataset")
    verify_dataset(root, decode=False)
    api = hub.HfApi(endpoint=endpoint, token=token)
    try:
        url = api.create_repo(repo, repo_type="dataset", private=private, exist_ok=True)
        api.upload_folder(
            folder_path=str(root),
            repo_id=repo,
            repo_type="dataset",
            revision=revision,
            ignore_patterns=list(PRIVATE_PATTERNS),
            commit_message=f"walkit-data dataset push of {Path(root).name}/",
        )
    except Exception as exc:  # requests, hub HTTP errors and OSError: all a failed upload
        reason = str(exc).splitlines()[0] if str(exc) else type(exc).__name__
        raise DatasetError(f"upload to {repo} failed: {reason}", path=root) from exc
    return str(url)
