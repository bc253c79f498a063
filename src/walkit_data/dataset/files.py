"""Reading dataset/ (docs/contracts.md): the one reader of what build-balanced writes.

The loaders, `dataset verify`, the hub upload and the decoder open a dataset's files here:
meta/info.json and manifest.json (shapes checked), the split shards under data/, the
untrimmed/ and transitions/ trial tables, meta/sequences.parquet, the PNGs they point to, and
the walking speed of every untrimmed trial (info.json's `untrimmed.speed_mps`). A missing,
unreadable or malformed file is a `DatasetError` naming the file (and the command that writes
it); a consumer may give it as its own error, never as an empty result.
"""

from __future__ import annotations

import json
import re
from collections.abc import Iterable, Sequence
from dataclasses import dataclass
from pathlib import Path
from typing import Any, Final

import cv2
import numpy as np
import numpy.typing as npt
import pandas as pd
import pyarrow as pa  # type: ignore[import-untyped]
import pyarrow.parquet as pq  # type: ignore[import-untyped]

from walkit_data.dataset.errors import DatasetError, VerifyError

BUILD_COMMAND: Final = "walkit-data build-balanced"
MANIFEST_FILE: Final = "manifest.json"
INFO_FILE: Final = "meta/info.json"
SEQUENCES_FILE: Final = "meta/sequences.parquet"
DATA_DIR: Final = "data"
UNTRIMMED_DIR: Final = "untrimmed"
TRANSITIONS_DIR: Final = "transitions"
TRIAL_TABLE: Final = "frames.parquet"  # untrimmed/SXX/TYY/ and transitions/SXX/TYY/
IMAGE_KINDS: Final[tuple[str, ...]] = ("rgb", "depth", "mask")

_SHA256: Final = re.compile(r"[0-9a-f]{64}")


@dataclass(frozen=True)
class ManifestEntry:
    """What manifest.json records of one file."""

    sha256: str
    bytes: int


@dataclass(frozen=True)
class Manifest:
    """A dataset's manifest.json: relative posix path -> sha256 and size."""

    path: Path
    files: dict[str, ManifestEntry]


def _kind(value: Any) -> str:
    if value is None:
        return "null"
    if isinstance(value, bool):
        return "a boolean"
    if isinstance(value, int | float):
        return "a number"
    if isinstance(value, str):
        return "a string"
    if isinstance(value, list):
        return "a list"
    return "an object" if isinstance(value, dict) else type(value).__name__


_EXPECTED: Final = {
    "non-negative integer": lambda v: isinstance(v, int) and not isinstance(v, bool) and v >= 0,
    "positive integer": lambda v: isinstance(v, int) and not isinstance(v, bool) and v >= 1,
    "number": lambda v: isinstance(v, int | float) and not isinstance(v, bool),
    "string": lambda v: isinstance(v, str),
    "list": lambda v: isinstance(v, list),
    "object": lambda v: isinstance(v, dict),
}


def _field(document: dict[str, Any], name: str, expected: str, where: str, path: Path) -> Any:
    """`document[name]`, which must be of the `expected` kind (a key of _EXPECTED)."""
    label = f"{where}.{name}" if where else name
    if name not in document:
        raise DatasetError(f"field {label!r} is missing", path=path)
    value = document[name]
    if not _EXPECTED[expected](value):
        shown = f"{_kind(value)} ({value!r})" if isinstance(value, int | float) else _kind(value)
        article = "an" if expected[0] in "aeiou" else "a"
        raise DatasetError(f"field {label!r} is {shown}, expected {article} {expected}", path=path)
    return value


def _json_object(path: Path, what: str, error: type[DatasetError]) -> dict[str, Any]:
    try:
        payload = json.loads(path.read_text(encoding="utf-8"))
    except FileNotFoundError:
        raise
    except OSError as exc:
        raise error(f"cannot read {what}: {exc.strerror or exc}", path=path) from exc
    except ValueError as exc:
        raise error(f"{what} is not JSON: {exc}", path=path) from exc
    if not isinstance(payload, dict):
        raise error(f"{what} is {_kind(payload)}, expected a JSON object", path=path)
    return payload


def read_manifest(root: Path) -> Manifest:
    """Read and check the shape of a dataset's manifest.json.

    Args:
        root: the dataset folder.

    Returns:
        The manifest.

    Raises:
        VerifyError: missing, not JSON, or of the wrong shape (the message names the field).
    """
    path = root / MANIFEST_FILE
    try:
        payload = _json_object(path, "the manifest", VerifyError)
    except FileNotFoundError as exc:
        raise VerifyError(
            "no manifest.json: `walkit-data build-balanced` did not finish", path=path
        ) from exc
    try:
        listed = _field(payload, "files", "object", "", path)
        files = {relative: _entry(relative, entry, path) for relative, entry in listed.items()}
    except VerifyError:
        raise
    except DatasetError as exc:
        raise VerifyError(exc.reason, path=path) from exc
    return Manifest(path, files)


def _entry(relative: str, entry: Any, path: Path) -> ManifestEntry:
    # One call per file of the dataset (tens of thousands): plain string and type tests.
    parts = relative.split("/")
    if not relative or relative.startswith("/") or ".." in parts or "" in parts or "\\" in relative:
        raise DatasetError(f"files[{relative!r}] is not a path inside the dataset", path=path)
    if type(entry) is dict:
        digest, size = entry.get("sha256"), entry.get("bytes")
        if type(digest) is str and _SHA256.fullmatch(digest) and type(size) is int and size >= 0:
            return ManifestEntry(digest, size)
    where = f"files[{relative!r}]"
    if not isinstance(entry, dict):
        raise DatasetError(f"{where} is {_kind(entry)}, expected an object", path=path)
    _field(entry, "sha256", "string", where, path)
    _field(entry, "bytes", "non-negative integer", where, path)
    raise DatasetError(f"{where}.sha256 is not a sha256 hex digest", path=path)


_INFO_FIELDS: Final = (
    ("schema_version", "non-negative integer"),
    ("fps", "number"),
    ("sequence_length", "positive integer"),
    ("window", "positive integer"),
    ("total_frames", "non-negative integer"),
    ("splits", "object"),
)
_SPLIT_FIELDS: Final = (
    ("subjects", "list"),
    ("sequences", "non-negative integer"),
    ("frames", "non-negative integer"),
    ("windows", "non-negative integer"),
)


def read_info(root: Path) -> dict[str, Any]:
    """Read meta/info.json and check the shape of the fields the contract defines.

    Args:
        root: the dataset folder.

    Returns:
        The document; the fields of docs/contracts.md are there with the right types.

    Raises:
        DatasetError: missing (the message names build-balanced), unreadable, not JSON or of the
            wrong shape (the message names the field).
    """
    path = root / INFO_FILE
    try:
        info = _json_object(path, "dataset metadata", DatasetError)
    except FileNotFoundError as exc:
        raise DatasetError(
            "dataset metadata is missing: build the dataset with `walkit-data build-balanced`",
            path=path,
        ) from exc
    for name, expected in _INFO_FIELDS:
        _field(info, name, expected, "", path)
    for split, entry in info["splits"].items():
        where = f"splits.{split}"
        if not isinstance(entry, dict):
            raise DatasetError(f"field {where!r} is {_kind(entry)}, expected an object", path=path)
        for name, expected in _SPLIT_FIELDS:
            _field(entry, name, expected, where, path)
    images = info.get("images", {})
    if not isinstance(images, dict):
        raise DatasetError(f"field 'images' is {_kind(images)}, expected an object", path=path)
    for kind, spec in images.items():
        where = f"images.{kind}"
        if not isinstance(spec, dict):
            raise DatasetError(f"field {where!r} is {_kind(spec)}, expected an object", path=path)
        shape = _field(spec, "shape", "list", where, path)
        if not all(_EXPECTED["positive integer"](side) for side in shape):
            raise DatasetError(f"field '{where}.shape' is not a list of sizes", path=path)
        _field(spec, "dtype", "string", where, path)
    return info


def data_files(root: Path) -> list[str]:
    """Every Parquet file of `root/data/`, relative posix paths, in name order.

    Raises:
        DatasetError: data/ holds no Parquet file.
    """
    folder = Path(root) / DATA_DIR
    found = sorted(p for p in folder.glob("*.parquet") if not p.name.startswith("."))
    if not found:
        raise DatasetError(
            "no data/*.parquet: build the dataset with `walkit-data build-balanced`", path=folder
        )
    return [p.relative_to(root).as_posix() for p in found]


def read_frame_tables(root: Path, columns: Sequence[str] | None = None) -> pd.DataFrame:
    """All rows of data/*.parquet, without the embedded image bytes (unless asked by `columns`).

    Raises:
        DatasetError: data/ holds no Parquet file, or one cannot be read (naming it).
    """
    tables = []
    for relative in data_files(root):
        path = Path(root) / relative
        try:
            names = pq.read_schema(path).names
            wanted = list(columns) if columns is not None else _plain_columns(names)
            table: pd.DataFrame = pq.read_table(path, columns=wanted).to_pandas()
            tables.append(table)
        except (OSError, pa.ArrowException, KeyError) as exc:
            raise DatasetError(f"cannot read the frame table: {exc}", path=path) from exc
    return pd.concat(tables, ignore_index=True) if len(tables) > 1 else tables[0]


def _plain_columns(names: Iterable[str]) -> list[str]:
    return [name for name in names if name not in IMAGE_KINDS]


def read_table(
    path: Path, columns: Sequence[str], what: str, *, plain: bool = False
) -> pd.DataFrame:
    """A Parquet table of the dataset, checked for `columns`; `plain` leaves image bytes unread.

    Args:
        path: the file.
        columns: the columns it must have.
        what: what the table is, for the message ("the frame table").
        plain: skip the embedded image columns (`--embed-images` shards).

    Raises:
        DatasetError: missing (naming build-balanced), unreadable, or lacking a column.
    """
    if not path.is_file():
        raise DatasetError(
            f"{what} is missing: build the dataset with `{BUILD_COMMAND}`", path=path
        )
    try:
        if plain:
            keep = _plain_columns(pq.read_schema(path).names)
            table: pd.DataFrame = pq.read_table(path, columns=keep).to_pandas()
        else:
            table = pd.read_parquet(path)
    except Exception as exc:  # pyarrow raises several types for a damaged file
        raise DatasetError(f"cannot read {what}: {exc}", path=path) from exc
    missing = [name for name in columns if name not in table.columns]
    if missing:
        raise DatasetError(f"{what} lacks columns {', '.join(missing)}", path=path)
    return table


def sort_frames(frames: pd.DataFrame) -> pd.DataFrame:
    """Frames in the one order every reader gives: by sequence, then frame index."""
    return frames.sort_values(["sequence_id", "frame_index"], kind="stable").reset_index(drop=True)


def read_frames(
    root: Path, columns: Sequence[str] = (), *, split: str | None = None
) -> pd.DataFrame:
    """The balanced frames of every data/*.parquet (image bytes left out), sorted by sequence and
    frame index; optionally of one split.

    Args:
        root: the dataset folder.
        columns: contract columns the caller needs (checked in every shard).
        split: keep one split (train, val or test).

    Raises:
        DatasetError: data/ holds no table, one is unreadable or lacks a column, or the split
            is unknown.
    """
    tables = [
        read_table(Path(root) / name, columns, "the frame table", plain=True)
        for name in data_files(root)
    ]
    frames = pd.concat(tables, ignore_index=True) if len(tables) > 1 else tables[0]
    if split is not None:
        if split not in set(frames["split"]):
            known = ", ".join(sorted(set(frames["split"])))
            raise DatasetError(f"no split {split!r} (known: {known})", path=Path(root) / DATA_DIR)
        frames = frames[frames["split"] == split]
    return sort_frames(frames)


def trial_tables(root: Path, folder: str) -> list[Path]:
    """The per-trial frame tables of untrimmed/ or transitions/ (`SXX/TYY/frames.parquet`),
    sorted; none when the folder is absent."""
    base = Path(root) / folder
    return sorted(base.glob(f"*/*/{TRIAL_TABLE}")) if base.is_dir() else []


def untrimmed_speeds(root: Path, info: dict[str, Any]) -> dict[tuple[str, str], float | None]:
    """info.json's `untrimmed.speed_mps`: (subject, trial) -> the walking speed in m/s (None when
    the schedule did not give one), for every untrimmed trial.

    Raises:
        DatasetError: the field is absent (a dataset of an older build-balanced) or malformed.
    """
    path = Path(root) / INFO_FILE
    untrimmed = info.get("untrimmed")
    speeds = untrimmed.get("speed_mps") if isinstance(untrimmed, dict) else None
    if speeds is None:
        raise DatasetError(
            "field 'untrimmed.speed_mps' is missing: rebuild the dataset with "
            f"`{BUILD_COMMAND}` (or name the synced/ folder with --synced)",
            path=path,
        )
    if not isinstance(speeds, dict):
        raise DatasetError(
            f"field 'untrimmed.speed_mps' is {_kind(speeds)}, expected an object", path=path
        )
    found: dict[tuple[str, str], float | None] = {}
    for name, speed in speeds.items():
        subject, _, trial = str(name).partition("/")
        if not trial or not (speed is None or _EXPECTED["number"](speed)):
            raise DatasetError(
                f"field 'untrimmed.speed_mps' holds {name!r}: {speed!r}, expected "
                '"SXX/TYY": a number or null',
                path=path,
            )
        found[subject, trial] = None if speed is None else float(speed)
    return found


def read_rgb(path: Path) -> npt.NDArray[np.uint8]:
    """An RGB PNG of the dataset as H×W×3 uint8 in RGB order.

    Raises:
        DatasetError: the file is missing or does not decode.
    """
    image = cv2.imread(str(path), cv2.IMREAD_COLOR)
    if image is None:
        raise DatasetError("image is missing or does not decode", path=path)
    return np.ascontiguousarray(cv2.cvtColor(image, cv2.COLOR_BGR2RGB))


def read_depth(path: Path) -> npt.NDArray[np.uint16]:
    """A depth PNG of the dataset as H×W uint16 (mm).

    Raises:
        DatasetError: the file is missing or is not a 16-bit PNG.
    """
    image = cv2.imread(str(path), cv2.IMREAD_UNCHANGED)
    if image is None or image.dtype != np.uint16:
        raise DatasetError("depth image is missing or not a 16-bit PNG", path=path)
    return np.asarray(image, dtype=np.uint16)


def read_mask(path: Path) -> npt.NDArray[np.bool_]:
    """An 8-bit mask PNG as H×W bool (nonzero = human).

    Raises:
        DatasetError: the file is missing or does not decode.
    """
    image = cv2.imread(str(path), cv2.IMREAD_UNCHANGED)
    if image is None:
        raise DatasetError("mask is missing or does not decode", path=path)
    if image.ndim == 3:
        image = image.max(axis=2)
    return np.asarray(image > 0)
