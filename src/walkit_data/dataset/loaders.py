"""Loading a built dataset: a PyTorch-style map dataset of frames or windows, and Hugging Face.

`WalkitFrames` needs no torch: it implements `__len__` and `__getitem__`, which is all a
`torch.utils.data.DataLoader` asks of a map-style dataset; torch is imported only when tensors
are asked for. Windows never cross sequences: a window is `window` consecutive frames of one
sequence, labelled with the sequence's class. The files are read with `walkit_data.dataset.files`.
"""

from __future__ import annotations

from pathlib import Path
from typing import TYPE_CHECKING, Any, Literal

import numpy as np
import pandas as pd

from walkit_data.contracts import HUB_SPLIT_NAMES
from walkit_data.dataset.errors import DatasetError
from walkit_data.dataset.files import (
    DATA_DIR,
    data_files,
    read_depth,
    read_frames,
    read_info,
    read_rgb,
)
from walkit_data.dataset.inputs import (
    INPUT_SIZE,
    REFERENCE_ROI_480,
    Roi,
    add_input,
    dif_input,
    preprocess,
    scale_roi,
)

if TYPE_CHECKING:
    import datasets

__all__ = ["WalkitFrames", "load_hf", "read_depth", "read_frames", "read_rgb"]

Unit = Literal["frame", "window"]
Kind = Literal["add", "dif", "rgb"]


class WalkitFrames:
    """Map-style dataset of the balanced set: item i is (preprocessed input, class id).

    Args:
        root: the dataset folder.
        split: "train", "val", "test" or None for all.
        unit: "window" (DIF/ADD over `window` consecutive frames of one sequence, stride 1) or
            "frame" (one frame).
        kind: "add" or "dif" for windows; "rgb" (the frame scaled to [0, 1]) for frames.
        roi: None (whole frame), "reference" (the study's crop scaled to the frame) or a
            (row0, row1, col0, col1) region in pixels.
        size: side of the square input.
        tensors: return torch tensors (C×H×W float32, int64 label) instead of numpy (H×W×C).
        window: frames per window (default: info.json's).
    """

    def __init__(
        self,
        root: Path | str,
        *,
        split: str | None = None,
        unit: Unit = "window",
        kind: Kind = "add",
        roi: Roi | Literal["reference"] | None = None,
        size: int = INPUT_SIZE,
        tensors: bool = False,
        window: int | None = None,
    ) -> None:
        self.root = Path(root)
        info = read_info(self.root)
        self.window = int(window or info.window)
        if unit not in ("frame", "window"):
            raise ValueError(f"unit must be 'frame' or 'window', got {unit!r}")
        if unit == "window" and kind not in ("add", "dif"):
            raise ValueError(f"windows give 'add' or 'dif' inputs, got {kind!r}")
        if unit == "frame" and kind != "rgb":
            raise ValueError(f"frames give 'rgb' inputs, got {kind!r}")
        self.split, self.unit, self.kind, self.roi, self.size = split, unit, kind, roi, size
        self.tensors = tensors
        self.frames = read_frames(self.root, split=split)
        if unit == "frame":
            self._starts = np.arange(len(self.frames), dtype=np.int64)
        else:
            # A window starts at row r when the next window-1 rows belong to the same sequence.
            ids = self.frames["sequence_id"].to_numpy(np.int64)
            ok = np.zeros(len(ids), dtype=bool)
            if len(ids) >= self.window:
                ok[: len(ids) - self.window + 1] = (
                    ids[: len(ids) - self.window + 1] == ids[self.window - 1 :]
                )
            self._starts = np.flatnonzero(ok).astype(np.int64)

    def __repr__(self) -> str:
        return (
            f"WalkitFrames(root={str(self.root)!r}, split={self.split!r}, unit={self.unit!r}, "
            f"kind={self.kind!r}, roi={self.roi!r}, size={self.size}, items={len(self)})"
        )

    def __len__(self) -> int:
        return len(self._starts)

    def rows(self, index: int) -> pd.DataFrame:
        """The frame table rows item `index` is made of."""
        if not -len(self) <= index < len(self):
            raise IndexError(f"index {index} out of range for {len(self)} items")
        start = int(self._starts[index])
        count = 1 if self.unit == "frame" else self.window
        return self.frames.iloc[start : start + count]

    def _roi(self, shape: tuple[int, ...]) -> Roi | None:
        if self.roi == "reference":
            return scale_roi(REFERENCE_ROI_480, shape)
        return self.roi

    def __getitem__(self, index: int) -> tuple[Any, Any]:
        rows = self.rows(index)
        stack = np.stack([read_rgb(self.root / path) for path in rows["rgb_path"]])
        label = int(rows["label"].iloc[-1])
        if self.unit == "frame":
            image = stack[0].astype(np.float32)
            # One frame scales like ADD over a window of one: x / 255.
            data = preprocess(
                image, kind="add", window_length=1, roi=self._roi(image.shape), size=self.size
            )
        else:
            kind: Literal["add", "dif"] = "add" if self.kind == "add" else "dif"
            raw = add_input(stack) if kind == "add" else dif_input(stack)
            data = preprocess(
                raw,
                kind=kind,
                window_length=self.window,
                roi=self._roi(raw.shape),
                size=self.size,
            )
        if not self.tensors:
            return data, label
        import torch

        return torch.from_numpy(np.ascontiguousarray(data.transpose(2, 0, 1))), torch.tensor(
            label, dtype=torch.int64
        )


def load_hf(
    root: Path | str,
    *,
    split: str | None = None,
    images: bool = False,
    cache_dir: Path | str | None = None,
) -> datasets.Dataset:
    """The balanced frames (every data/*.parquet) as a Hugging Face `datasets.Dataset`.

    Args:
        root: the dataset folder.
        split: keep one split only (train, val or test; or the hub's name validation).
        images: add `rgb`, `depth` and `mask` columns of `datasets.Image` (absolute paths);
            a dataset built with --embed-images has them already.
        cache_dir: where `datasets` keeps its Arrow cache (its default when None).

    Returns:
        The dataset (one row per frame; `label` a ClassLabel).

    Raises:
        MissingExtraError: datasets is not installed.
        DatasetError: data/ holds no table.
    """
    from walkit_data.extras import require

    hf = require("datasets", "hf", "load_hf")
    root = Path(root).resolve()
    files = [str(root / name) for name in data_files(root)]
    if split is not None:
        hub = HUB_SPLIT_NAMES.get(split, split)
        files = [name for name in files if Path(name).name.startswith(f"{hub}-")]
        if not files:
            raise DatasetError(f"no split {split!r}", path=root / DATA_DIR)
    table = hf.Dataset.from_parquet(
        files, cache_dir=str(cache_dir) if cache_dir is not None else None
    )
    if images and "rgb" not in table.column_names:

        def absolute(row: dict[str, Any]) -> dict[str, Any]:
            return {kind: str(root / row[f"{kind}_path"]) for kind in ("rgb", "depth", "mask")}

        table = table.map(absolute)
        for kind in ("rgb", "depth", "mask"):
            table = table.cast_column(kind, hf.Image())
    return table
