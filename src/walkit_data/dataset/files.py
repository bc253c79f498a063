"""Reading dataset/ (docs/contracts.md): the one reader of what build-balanced writes.

The loaders, `dataset verify`, the hub upload and the decoder open a dataset's files here:
meta/info.json and manifest.json (shapes checked), the split shards under data/, the
untrimmed/ and transitions/ trial tables, meta/sequences.parquet, the PNGs they point to, and
the walking speed of every untrimmed trial (info.json's `untrimmed.speed_mps`). A missing,
unreadable or malformed file is a `DatasetError` naming the file (and the command that writes
it); a consumer may give it as its own error, never as an empty result.
"""

from __future__ import annotations

from collections.abc import Iterable, Sequence
from pathlib import Path
from typing import Final, cast

import cv2
import numpy as np
import numpy.typing as npt
import pandas as pd
import pyarrow as pa  # type: ignore[import-untyped]
import pyarrow.parquet as pq  # type: ignore[import-untyped]

from walkit_data.dataset.errors import DatasetError, VerifyError
from walkit_data.formats import dataset as dataset_format
from walkit_data.formats.dataset import DatasetInfo, is_number, json_kind

BUILD_COMMAND: Final = dataset_format.WRITTEN_BY
MANIFEST_FILE: Final = dataset_format.MANIFEST_FILE
INFO_FILE: Final = dataset_format.INFO_FILE
SEQUENCES_FILE: Final = "meta/sequences.parquet"
DATA_DIR: Final = "data"
UNTRIMMED_DIR: Final = "untrimmed"
TRANSITIONS_DIR: Final = "transitions"
TRIAL_TABLE: Final = "frames.parquet"  # untrimmed/SXX/TYY/ and transitions/SXX/TYY/
IMAGE_KINDS: Final[tuple[str, ...]] = ("rgb", "depth", "mask")

# The metadata records are walkit_data.formats.dataset's; here they are read with this stage's
# errors (DatasetError, VerifyError for the manifest).
Manifest = dataset_format.Manifest
ManifestEntry = dataset_format.ManifestEntry


def read_manifest(root: Path) -> Manifest:
    """Read and check the shape of a dataset's manifest.json.

    Args:
        root: the dataset folder.

    Returns:
        The manifest.

    Raises:
        VerifyError: missing, not JSON, or of the wrong shape (the message names the field).
    """
    try:
        return dataset_format.load_manifest(root)
    except dataset_format.FormatError as exc:
        raise VerifyError(exc.reason, path=exc.path) from exc


def read_info(root: Path) -> DatasetInfo:
    """Read meta/info.json and check the shape of the fields the contract defines.

    Args:
        root: the dataset folder.

    Returns:
        The record; the fields of docs/contracts.md are there with the right types.

    Raises:
        DatasetError: missing (the message names build-balanced), unreadable, not JSON or of the
            wrong shape (the message names the field).
    """
    try:
        return dataset_format.load_info(root)
    except dataset_format.FormatError as exc:
        raise DatasetError(exc.reason, path=exc.path) from exc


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


def untrimmed_speeds(root: Path, info: DatasetInfo) -> dict[tuple[str, str], float | None]:
    """info.json's `untrimmed.speed_mps`: (subject, trial) -> the walking speed in m/s (None when
    the schedule did not give one), for every untrimmed trial.

    Raises:
        DatasetError: the field is absent (a dataset of an older build-balanced) or malformed.
    """
    path = Path(root) / INFO_FILE
    speeds = None if info.untrimmed is None else info.untrimmed.speed_mps
    if speeds is None:
        raise DatasetError(
            "field 'untrimmed.speed_mps' is missing: rebuild the dataset with "
            f"`{BUILD_COMMAND}` (or name the synced/ folder with --synced)",
            path=path,
        )
    if not isinstance(speeds, dict):
        raise DatasetError(
            f"field 'untrimmed.speed_mps' is {json_kind(speeds)}, expected an object", path=path
        )
    found: dict[tuple[str, str], float | None] = {}
    for name, speed in speeds.items():
        subject, _, trial = str(name).partition("/")
        if not trial or not (speed is None or is_number(speed)):
            raise DatasetError(
                f"field 'untrimmed.speed_mps' holds {name!r}: {speed!r}, expected "
                '"SXX/TYY": a number or null',
                path=path,
            )
        found[subject, trial] = None if speed is None else float(cast(float, speed))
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
