"""The dataset as the Hugging Face hub expects it: per-split Parquet shards, features, card YAML.

`data/{train,validation,test}-NNNNN-of-NNNNN.parquet` hold the balanced frames (the contract's
split `val` is the hub's `validation`). Every frame table carries its `datasets` features in the
Parquet schema's `huggingface` metadata, so `datasets.load_dataset` gives `label` as a
ClassLabel without reading the card. With `embed_images` the shards also hold the PNG bytes as
the hub's `Image` feature (struct {bytes, path}), cut into shards of at most `MAX_SHARD_BYTES`
and streamed in bounded row groups; the transitions and untrimmed configs then get shards of
their own, `transitions/<hub split>-NNNNN-of-NNNNN.parquet` and `untrimmed/...` (beside the
per-trial `SXX/TYY/frames.parquet`, which stay for the tool's readers), so the card's three
configs need no PNG file. `hub_push.push_dataset` uploads a built folder with
`huggingface_hub`: only the shards, card and meta files (built at push time for a build
without embedded images).
"""

from __future__ import annotations

import bisect
import itertools
import json
import math
import re
from collections.abc import Iterable, Iterator
from dataclasses import dataclass
from pathlib import Path
from typing import Any, Final

import pandas as pd
import pyarrow as pa  # type: ignore[import-untyped]
import pyarrow.parquet as pq  # type: ignore[import-untyped]

from walkit_data.atomic import atomic_path
from walkit_data.contracts import CLASS_NAMES, HUB_SPLIT_NAMES, HUB_SPLITS, SPLITS
from walkit_data.dataset.errors import DatasetError
from walkit_data.dataset.files import DATA_DIR, IMAGE_KINDS, INFO_FILE, SEQUENCES_FILE, read_info
from walkit_data.extras import require

# The hub's guidance keeps Parquet shards of image data under about 500 MB.
MAX_SHARD_BYTES: Final = 500 * 1024 * 1024
HF_METADATA_KEY: Final = b"huggingface"
LICENSE: Final = "cc-by-4.0"
TAGS: Final[tuple[str, ...]] = ("robotics", "smart-walker", "rgb-d", "gait", "human-motion")
TASK_CATEGORIES: Final[tuple[str, ...]] = ("image-classification", "video-classification")
CONFIGS: Final[tuple[str, ...]] = ("balanced", "transitions", "untrimmed")
# Files of the folder that are the tool's bookkeeping, not the dataset (never uploaded).
PRIVATE_PATTERNS: Final[tuple[str, ...]] = (".walkit-data*", "**/.*.tmp", ".*.tmp")
CARD_FILE: Final = "README.md"
# Besides the shards, what an image-embedded build uploads (the rest is for local use).
HUB_FILES: Final[tuple[str, ...]] = (
    CARD_FILE,
    INFO_FILE,
    SEQUENCES_FILE,
    "meta/counts.png",
)

# Row groups of embedded shards: bounded bytes, so a shard is written (and read) in pieces.
ROW_GROUP_BYTES: Final = 64 * 1024 * 1024
ROW_GROUP_ROWS: Final = 256
# What a row adds to a shard besides its PNGs (paths twice, the other columns, page headers):
# counted when planning, so a shard file stays under its bound, not only its PNG bytes.
ROW_OVERHEAD_BYTES: Final = 1024

_IMAGE_TYPE: Final = pa.struct([("bytes", pa.binary()), ("path", pa.string())])


def data_file_name(split: str, shard: int, shards: int) -> str:
    """`data/<hub split>-NNNNN-of-NNNNN.parquet` for contract split `split` (train|val|test)."""
    return f"{DATA_DIR}/{HUB_SPLIT_NAMES[split]}-{shard:05d}-of-{shards:05d}.parquet"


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
    out: Path, frames: pd.DataFrame, *, embed_images: bool, max_bytes: int | None = None
) -> list[tuple[str, pd.DataFrame]]:
    """The data/<split>-*.parquet files of the balanced table and the rows of each.

    Every split with frames gets one file (an empty split none: `datasets` cannot read an
    empty Parquet file); with `embed_images`, as many as keep each file's PNG bytes under
    `max_bytes` (`MAX_SHARD_BYTES` when None; whole rows, in order).

    Raises:
        DatasetError: a PNG to embed is missing.
    """
    limit = MAX_SHARD_BYTES if max_bytes is None else max_bytes
    planned: list[tuple[str, pd.DataFrame]] = []
    for split in SPLITS:
        part = frames[frames["split"] == split].reset_index(drop=True)
        if part.empty:
            continue
        groups = _shard_rows(out, part, limit) if embed_images else [part]
        planned.extend(
            (data_file_name(split, shard, len(groups)), rows) for shard, rows in enumerate(groups)
        )
    return planned


def write_split_shards(
    out: Path,
    planned: list[tuple[str, pd.DataFrame]],
    *,
    embed_images: bool,
    target: Path | None = None,
) -> None:
    """Write the files of `plan_split_shards` atomically, with their Hugging Face features.

    With `embed_images` each file is streamed in row groups of bounded bytes
    (`ROW_GROUP_BYTES`, `ROW_GROUP_ROWS`): a shard's image bytes are never all in memory.
    The PNGs are read from `out`; the shards go to `target` (`out` when None).

    Raises:
        DatasetError: a PNG to embed is missing.
    """
    for name, rows in planned:
        table = pa.Table.from_pandas(rows, preserve_index=False)
        if embed_images:
            _write_embedded(out, name, [table], _embedded_schema(table.schema), target=target)
            continue
        with atomic_path((target or out) / name) as tmp:
            pq.write_table(with_hf_metadata(table), tmp)


def planned_bytes(out: Path, rows: pd.DataFrame) -> int:
    """What an embedded shard of `rows` holds as planned: their PNG bytes and row overheads."""
    return sum(_row_sizes(out, rows))


def _row_sizes(out: Path, part: pd.DataFrame) -> list[int]:
    return [
        ROW_OVERHEAD_BYTES + sum(_size(out, part[f"{kind}_path"].iloc[row]) for kind in IMAGE_KINDS)
        for row in range(len(part))
    ]


def _shard_rows(out: Path, part: pd.DataFrame, max_bytes: int) -> list[pd.DataFrame]:
    """`part` cut into consecutive row ranges whose PNGs (and row overhead) stay under
    `max_bytes` (one range at least)."""
    sizes = _row_sizes(out, part)
    return [part.iloc[start:stop].reset_index(drop=True) for start, stop in _cut(sizes, max_bytes)]


def _cut(sizes: list[int], max_bytes: int) -> list[tuple[int, int]]:
    """Consecutive [start, stop) row ranges of near-equal bytes, each at most `max_bytes`.

    The fewest ranges cut where the running total crosses each multiple of the mean (no range
    off by more than a row) that keep every range under the bound; where rows are too uneven
    for that, ranges filled greedily up to the bound. A row above the bound is a range alone.
    """
    greedy = _greedy_cut(sizes, max_bytes)
    starts = list(itertools.accumulate(sizes, initial=0))  # bytes before each row
    total = starts[-1]
    for count in range(max(1, math.ceil(total / max_bytes)), len(greedy) + 1):
        cuts = {bisect.bisect_right(starts, k * total / count) - 1 for k in range(count)}
        edges = [0, *sorted(cut for cut in cuts if 0 < cut < len(sizes)), len(sizes)]
        ranges = list(itertools.pairwise(edges))
        if all(starts[stop] - starts[start] <= max_bytes for start, stop in ranges):
            return ranges
    return greedy


def _greedy_cut(sizes: list[int], max_bytes: int) -> list[tuple[int, int]]:
    """Ranges filled in order up to `max_bytes` (the fewest ranges that keep the bound)."""
    ranges: list[tuple[int, int]] = []
    start, running = 0, 0
    for row, size in enumerate(sizes):
        if row > start and running + size > max_bytes:
            ranges.append((start, row))
            start, running = row, 0
        running += size
    ranges.append((start, len(sizes)))
    return ranges


def _size(out: Path, relative: object) -> int:
    if not isinstance(relative, str) or not relative:
        return 0
    try:
        return (out / relative).stat().st_size
    except FileNotFoundError as exc:
        raise DatasetError("image to embed is missing", path=out / relative) from exc


def _image_value(out: Path, relative: object) -> dict[str, Any] | None:
    """The hub's Image struct of one PNG (None for a frame without image)."""
    if not isinstance(relative, str) or not relative:
        return None
    path = out / relative
    try:
        return {"bytes": path.read_bytes(), "path": relative}
    except FileNotFoundError as exc:
        raise DatasetError("image to embed is missing", path=path) from exc


def _embedded_schema(plain: pa.Schema) -> pa.Schema:
    """`plain` (a frame table's columns) plus the Image columns, with the HF features."""
    schema = plain
    for kind in IMAGE_KINDS:
        schema = schema.append(pa.field(kind, _IMAGE_TYPE))
    return with_hf_metadata(schema.empty_table()).schema


class _RowGroups:
    """Frame rows and their PNG bytes, written to a ParquetWriter a bounded row group at a time."""

    def __init__(self, out: Path, writer: pq.ParquetWriter, schema: pa.Schema) -> None:
        self.out, self.writer, self.schema = out, writer, schema
        self.pending: list[pa.Table] = []
        self.images: dict[str, list[dict[str, Any] | None]] = {kind: [] for kind in IMAGE_KINDS}
        self.rows = self.bytes = 0

    def add(self, part: pa.Table) -> None:
        """Append `part`'s rows (flushing whenever the pending group reaches its bound)."""
        paths = {kind: part.column(f"{kind}_path").to_pylist() for kind in IMAGE_KINDS}
        start = 0
        for row in range(part.num_rows):
            for kind in IMAGE_KINDS:
                value = _image_value(self.out, paths[kind][row])
                self.images[kind].append(value)
                self.bytes += len(value["bytes"]) if value is not None else 0
            self.rows += 1
            if self.rows >= ROW_GROUP_ROWS or self.bytes >= ROW_GROUP_BYTES:
                self.pending.append(part.slice(start, row + 1 - start))
                start = row + 1
                self.flush()
        if start < part.num_rows:
            self.pending.append(part.slice(start))

    def flush(self) -> None:
        if not self.rows:
            return
        plain = pa.concat_tables(self.pending)
        arrays = [
            *plain.columns,
            *(pa.array(self.images[kind], type=_IMAGE_TYPE) for kind in IMAGE_KINDS),
        ]
        self.writer.write_table(pa.Table.from_arrays(arrays, schema=self.schema))
        self.pending = []
        self.images = {kind: [] for kind in IMAGE_KINDS}
        self.rows = self.bytes = 0


def _write_embedded(
    out: Path,
    name: str,
    parts: Iterable[pa.Table],
    schema: pa.Schema,
    *,
    target: Path | None = None,
) -> None:
    """Stream `parts` (frame rows, no image bytes) into shard `name` (under `target`, else
    `out`) with their PNG bytes (read from `out`).

    Raises:
        DatasetError: a PNG to embed is missing, or a part's columns differ from `schema`'s.
    """
    # No min/max statistics of the image columns: they would copy two PNGs per page and row
    # group into the headers and footer.
    plain = [field.name for field in schema if field.name not in IMAGE_KINDS]
    with (
        atomic_path((target or out) / name) as tmp,
        pq.ParquetWriter(tmp, schema, write_statistics=plain) as writer,
    ):
        groups = _RowGroups(out, writer, schema)
        for part in parts:
            groups.add(part)
        groups.flush()


@dataclass(frozen=True)
class ConfigShard:
    """One image-embedded shard of the transitions or untrimmed config: its name and rows.

    `pieces` are (per-trial table, first row, end row) in the order the shard holds them.
    """

    config: str
    split: str  # the hub's split name
    name: str
    pieces: tuple[tuple[str, int, int], ...]
    planned_bytes: int = 0  # its PNG bytes and row overheads, as planned


@dataclass(frozen=True)
class ConfigFiles:
    """What the card lists for the transitions and untrimmed configs.

    `tables`: config -> hub split -> the per-trial tables (`SXX/TYY/frames.parquet`);
    `shards`: the embedded shards written of them (none without `embed_images`).
    """

    tables: dict[str, dict[str, list[str]]]
    shards: tuple[ConfigShard, ...] = ()

    @property
    def shard_names(self) -> set[str]:
        return {shard.name for shard in self.shards}

    def files(self, config: str) -> dict[str, list[str]]:
        """Hub split -> the files the card's `config` lists: its shards, else its tables."""
        if not self.shards:
            return self.tables.get(config, {})
        listed: dict[str, list[str]] = {}
        for shard in self.shards:
            if shard.config == config:
                listed.setdefault(shard.split, []).append(shard.name)
        return listed


def config_shard_name(config: str, hub_split: str, shard: int, shards: int) -> str:
    """`<config>/<hub split>-NNNNN-of-NNNNN.parquet`: beside the per-trial SXX/ folders."""
    return f"{config}/{hub_split}-{shard:05d}-of-{shards:05d}.parquet"


def plan_config_shards(
    out: Path,
    tables: dict[str, dict[str, list[str]]],
    *,
    embed_images: bool,
    max_bytes: int | None = None,
) -> ConfigFiles:
    """Plan the image-embedded shards of the transitions and untrimmed configs.

    Args:
        out: the dataset folder.
        tables: config -> hub split -> the per-trial tables already written (relative paths);
            read back one at a time, only their path columns.
        embed_images: plan shards; without it none (the card lists the tables).
        max_bytes: the PNG bytes a shard may hold (`MAX_SHARD_BYTES` when None).

    Returns:
        The tables and, with `embed_images`, every split's shards (rows sorted by subject,
        trial, then table order; shard count from the PNG sizes, as for data/).

    Raises:
        DatasetError: a table is unreadable or a PNG to embed is missing.
    """
    if not embed_images:
        return ConfigFiles(tables)
    limit = MAX_SHARD_BYTES if max_bytes is None else max_bytes
    shards: list[ConfigShard] = []
    for config, by_split in tables.items():
        for hub in HUB_SPLITS:
            paths = sorted(by_split.get(hub, []))
            if paths:
                shards.extend(_plan_split(out, config, hub, paths, limit))
    return ConfigFiles(tables, tuple(shards))


def _plan_split(
    out: Path, config: str, hub: str, paths: list[str], max_bytes: int
) -> list[ConfigShard]:
    """The shards of one config's split: PNG sizes by os.stat, cut as data/ is."""
    sizes: list[int] = []
    owner: list[tuple[str, int]] = []  # per row: its table and row in it
    columns = [f"{kind}_path" for kind in IMAGE_KINDS]
    for relative in paths:
        table = _read_trial_table(out, relative, columns)
        listed = [table.column(name).to_pylist() for name in columns]
        for row in range(table.num_rows):
            sizes.append(ROW_OVERHEAD_BYTES + sum(_size(out, values[row]) for values in listed))
            owner.append((relative, row))
    ranges = [item for item in _cut(sizes, max_bytes) if item[1] > item[0]]
    planned = []
    for shard, (start, stop) in enumerate(ranges):
        pieces: list[tuple[str, int, int]] = []
        for relative, row in owner[start:stop]:
            if pieces and pieces[-1][0] == relative:
                pieces[-1] = (relative, pieces[-1][1], row + 1)
            else:
                pieces.append((relative, row, row + 1))
        name = config_shard_name(config, hub, shard, len(ranges))
        planned.append(ConfigShard(config, hub, name, tuple(pieces), sum(sizes[start:stop])))
    return planned


def _read_trial_table(out: Path, relative: str, columns: list[str] | None = None) -> pa.Table:
    try:
        return pq.read_table(out / relative, columns=columns)
    except (OSError, pa.ArrowException) as exc:
        raise DatasetError(f"cannot read the frame table: {exc}", path=out / relative) from exc


def write_config_shards(out: Path, configs: ConfigFiles, *, target: Path | None = None) -> None:
    """Write the shards of `plan_config_shards`, streamed like the data/ shards (under
    `target`, else `out`; the tables and PNGs are read from `out`).

    Every shard of a config has the columns of its first table plus `rgb`, `depth`, `mask`
    (the hub's Image), with the Hugging Face features; each table is read once per shard.

    Raises:
        DatasetError: a table is unreadable, its columns differ from the config's first
            table's, or a PNG to embed is missing.
    """
    schemas: dict[str, pa.Schema] = {}
    for shard in configs.shards:
        if shard.config not in schemas:
            first = pq.read_schema(out / shard.pieces[0][0])
            schemas[shard.config] = _embedded_schema(first)
        schema = schemas[shard.config]
        plain = pa.schema([schema.field(name) for name in schema.names[: -len(IMAGE_KINDS)]])
        _write_embedded(out, shard.name, _pieces(out, shard, plain), schema, target=target)


def _pieces(out: Path, shard: ConfigShard, plain: pa.Schema) -> Iterator[pa.Table]:
    """The rows of `shard`, one per-trial table at a time, in `plain`'s columns."""
    for relative, start, stop in shard.pieces:
        table = _read_trial_table(out, relative).replace_schema_metadata(None)
        if not table.schema.equals(plain):
            raise DatasetError(
                f"columns differ from the other {shard.config} tables: {table.schema.names}",
                path=out / relative,
            )
        yield table.slice(start, stop - start)


def card_front_matter(
    features: dict[str, Any],
    balanced: Iterable[str],
    configs: ConfigFiles,
    *,
    pretty_name: str = "WALKit smart-walker motion frames",
) -> str:
    """The YAML front matter of dataset/README.md: license, tags, configs, features.

    Args:
        features: `hf_features` of the balanced table (the other configs share its columns;
            its Image columns only where their shards embed the images too).
        balanced: the data/ files written (`plan_split_shards`): the splits they hold.
        configs: the transitions and untrimmed files (`plan_config_shards`): their embedded
            shards, else their per-trial tables.
        pretty_name: the card's title on the hub.
    """
    plain = {name: value for name, value in features.items() if name not in IMAGE_KINDS}
    present = {Path(name).name.split("-", 1)[0] for name in balanced}
    balanced_files = [
        {"split": hub, "path": f"{DATA_DIR}/{hub}-*.parquet"}
        for hub in HUB_SPLITS
        if hub in present
    ]
    listed_configs: list[dict[str, Any]] = [
        {"config_name": "balanced", "default": True, "data_files": balanced_files}
    ]
    infos = [{"config_name": "balanced", "features": _yaml_features(features)}]
    for name in ("transitions", "untrimmed"):
        files = configs.files(name)
        if configs.shards:  # one pattern per split, as for data/
            files = {hub: [f"{name}/{hub}-*.parquet"] for hub in files}
        listed = [
            {"split": hub, "path": paths[0] if configs.shards else paths}
            for hub, paths in files.items()
            if paths
        ]
        if listed:
            listed_configs.append({"config_name": name, "data_files": listed})
            shown = features if configs.shards else plain
            infos.append({"config_name": name, "features": _yaml_features(shown)})
    header = {
        "pretty_name": pretty_name,
        "license": LICENSE,
        "task_categories": list(TASK_CATEGORIES),
        "tags": list(TAGS),
        "configs": listed_configs,
        "dataset_info": infos,
    }
    return front_matter(header)


def config_names(front: str) -> list[str]:
    """The config names a front matter written by `front_matter` declares, in order (its
    top-level `configs` list; `dataset_info` names them again)."""
    names: list[str] = []
    inside = False
    for line in front.splitlines():
        if not line.startswith(" "):  # a top-level key (or the --- fences)
            inside = line.startswith('"configs":')
        elif inside and (found := re.match(r'^\s*- "config_name": "([^"]+)"$', line)):
            names.append(found.group(1))
    return names


def front_matter(header: dict[str, Any]) -> str:
    """A card's YAML front matter (between `---` lines) of dicts, lists and scalars."""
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


def upload_patterns(root: Path) -> tuple[list[str] | None, list[str]]:
    """`upload_folder`'s allow_patterns and ignore_patterns for a built dataset folder.

    An image-embedded build uploads what a hub user needs: every Parquet file the card's
    configs reference (their `data_files` patterns), the card, and meta/info.json,
    meta/sequences.parquet, meta/counts.png; not the PNG folders, per-trial tables, trial
    records or manifest.json (it lists the local PNGs and tables, so `dataset verify` of the
    hub copy could only fail; the hub keeps every file's sha256 itself). Any other build
    uploads the whole folder. The tool's own files stay behind either way.

    Raises:
        DatasetError: the card of an embedded build has no configs.
    """
    ignore = list(PRIVATE_PATTERNS)
    info = read_info(root)
    if not info.embed_images:
        return None, ignore
    hub = require("huggingface_hub", "hf", "pushing a dataset")
    header = hub.metadata_load(root / CARD_FILE) or {}
    patterns: list[str] = []
    for config in header.get("configs", []):
        for entry in config.get("data_files", []):
            paths = entry["path"]
            patterns.extend([paths] if isinstance(paths, str) else paths)
    if not patterns:
        raise DatasetError("the card declares no configs to upload", path=root / CARD_FILE)
    return sorted(set(patterns)) + list(HUB_FILES), ignore
