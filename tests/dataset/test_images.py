"""The dataset's PNGs: standard files (cv2 and Pillow decode them to the frame), each frame's
images written once and hard-linked into its other folders, and a rebuild after one trial's
labels changed rewriting that trial only."""

from __future__ import annotations

import errno
import io
import os
import shutil
from pathlib import Path

import cv2
import numpy as np
import numpy.typing as npt
import pandas as pd
import pytest
from PIL import Image

from walkit_data.dataset.build import build_balanced
from walkit_data.dataset.images import encode_png
from walkit_data.dataset.manifest import verify_dataset
from walkit_data.sync.frames import FrameReader

from .conftest import SMALL
from .synced_factory import restamp


def _decoded(data: bytes) -> tuple[npt.NDArray[np.generic], npt.NDArray[np.generic]]:
    """The image as cv2 decodes it (RGB order) and as Pillow does."""
    by_cv2 = cv2.imdecode(np.frombuffer(data, np.uint8), cv2.IMREAD_UNCHANGED)
    if by_cv2.ndim == 3:
        by_cv2 = by_cv2[:, :, ::-1]
    return by_cv2, np.asarray(Image.open(io.BytesIO(data)))


def _images(seed: int, height: int, width: int) -> dict[str, npt.NDArray[np.generic]]:
    rng = np.random.default_rng(seed)
    depth = rng.integers(0, 65536, (height, width), dtype=np.uint16)
    depth[0, 0], depth[-1, -1] = 0, 65535
    return {
        "rgb": rng.integers(0, 256, (height, width, 3), dtype=np.uint8),
        "depth": depth,
        "mask": (rng.random((height, width)) < 0.3).astype(np.uint8) * np.uint8(255),
        "grey": rng.integers(0, 256, (height, width), dtype=np.uint8),
    }


@pytest.mark.parametrize("compression", [0, 1, 6, 9])
@pytest.mark.parametrize(("height", "width"), [(1, 1), (1, 37), (29, 1), (48, 64), (61, 83)])
def test_png_decodes_bit_exactly_with_cv2_and_pillow(
    compression: int, height: int, width: int
) -> None:
    for kind, image in _images(height * 100 + width, height, width).items():
        by_cv2, by_pillow = _decoded(encode_png(image, compression))
        assert by_cv2.dtype == image.dtype and np.array_equal(by_cv2, image), kind
        assert by_pillow.shape == image.shape and np.array_equal(by_pillow, image), kind


def test_png_of_a_view_is_that_of_the_copy() -> None:
    image = _images(3, 40, 50)["rgb"]
    view = image[5:35:2, ::-1]  # neither contiguous nor in memory order
    assert encode_png(view, 1) == encode_png(np.ascontiguousarray(view), 1)
    by_cv2, by_pillow = _decoded(encode_png(view, 1))
    assert np.array_equal(by_cv2, view) and np.array_equal(by_pillow, view)


@pytest.mark.parametrize(
    "image",
    [np.zeros((4, 4, 4), np.uint8), np.zeros((4, 4), np.float32), np.zeros((0, 4), np.uint8)],
)
def test_png_refuses_what_it_cannot_write(image: npt.NDArray[np.generic]) -> None:
    with pytest.raises(Exception, match="PNG encoding failed"):
        encode_png(image, 1)


def _pngs(out: Path) -> list[Path]:
    return sorted(p for p in out.glob("*/S*/T*/*/*.png"))


def test_every_png_of_a_build_decodes_to_its_frame_with_cv2_and_pillow(built):
    synced, out, _ = built
    tables = [pd.read_parquet(out / "data")]
    tables += [pd.read_parquet(p) for p in sorted(out.glob("*/S*/T*/frames.parquet"))]
    frames = pd.concat(tables, ignore_index=True).dropna(subset=["rgb_path"])
    checked = 0
    for (subject, trial), group in frames.groupby(["subject", "trial"]):
        source = pd.read_parquet(synced / subject / trial / "frames.parquet")
        refs = source.set_index("frame_index")
        paths: dict[str, list[str]] = {}
        for row in group.itertuples():
            paths.setdefault(refs.loc[row.frame_index, "rgb_ref"], []).append(row.rgb_path)
            paths.setdefault(refs.loc[row.frame_index, "depth_ref"], []).append(row.depth_path)
        with FrameReader(synced / subject / trial) as reader:
            for ref, image in reader.read(list(paths)):
                for relative in paths[ref]:
                    by_cv2, by_pillow = _decoded((out / relative).read_bytes())
                    assert np.array_equal(by_cv2, image) and by_cv2.dtype == image.dtype
                    assert np.array_equal(by_pillow, image), relative
                    checked += 1
    for mask in frames["mask_path"]:
        by_cv2, by_pillow = _decoded((out / mask).read_bytes())
        assert by_cv2.dtype == np.uint8 and set(np.unique(by_cv2)) <= {0, 255}
        assert np.array_equal(by_pillow, by_cv2)
    assert checked == 2 * len(frames) > 0


def test_a_frame_in_several_folders_is_one_file(built):
    _, out, _ = built
    untrimmed = pd.concat(pd.read_parquet(p) for p in sorted(out.glob("untrimmed/*/*/*.parquet")))
    balanced = pd.read_parquet(out / "data")
    both = balanced.merge(untrimmed, on=["subject", "trial", "frame_index"], suffixes=("", "_u"))
    assert len(both) > 0
    for column in ("rgb_path", "depth_path", "mask_path"):
        for first, second in zip(both[column], both[f"{column}_u"], strict=True):
            assert first != second and os.path.samefile(out / first, out / second)
    transitions = pd.concat(pd.read_parquet(p) for p in out.glob("transitions/*/*/*.parquet"))
    linked = balanced.merge(transitions, on=["subject", "trial", "frame_index"])
    assert len(linked) > 0
    assert all(os.path.samefile(out / a, out / b) for a, b in
               zip(linked["rgb_path_x"], linked["rgb_path_y"], strict=True))  # fmt: skip


def test_without_hard_links_every_name_is_a_copy_of_the_same_bytes(
    small_synced, built, tmp_path, monkeypatch
):
    def refuse(source: object, target: object) -> None:
        raise OSError(errno.EXDEV, "Invalid cross-device link", str(target))

    monkeypatch.setattr(os, "link", refuse)
    out = tmp_path / "dataset"
    build_balanced(small_synced, out, options=SMALL, jobs=1, show_progress=False)
    reference = built[1]
    assert (out / "manifest.json").read_bytes() == (reference / "manifest.json").read_bytes()
    names = _pngs(out)
    assert len({p.stat().st_ino for p in names}) == len(names)  # no two names share a file
    assert [p.read_bytes() for p in names] == [(reference / p.relative_to(out)).read_bytes()
                                               for p in names]  # fmt: skip
    verify_dataset(out)


def _snapshot(out: Path) -> dict[str, tuple[int, int]]:
    """Inode and mtime of every image: a rewritten file gets a new inode (temp name, rename)."""
    return {p.relative_to(out).as_posix(): (p.stat().st_ino, p.stat().st_mtime_ns)
            for p in _pngs(out)}  # fmt: skip


def _delay_turn(labels_path: Path, frames: int) -> None:
    """Move the start of the trial's turn `frames` frames later (the WALK before it grows)."""
    labels = pd.read_parquet(labels_path)
    turn = int(labels["label"].max())  # TR or TL (the largest class numbers)
    first = int(np.flatnonzero(labels["label"].to_numpy() == turn)[0])
    walk = int(labels["label"].iloc[first - 1])
    for column in ("label_joy", "label_vel", "label"):
        labels.loc[first : first + frames - 1, column] = walk
    labels.to_parquet(labels_path, index=False)
    restamp(labels_path.parent)  # label-qc relabelled it: build-balanced trusts only that


def test_a_rebuild_after_one_trials_labels_changed_rewrites_that_trial_only(small_synced, tmp_path):
    shutil.copytree(small_synced.parent, tmp_path / "copy")  # synced/ and the raw/ beside it
    synced = tmp_path / "copy" / small_synced.name
    out = tmp_path / "dataset"
    build_balanced(synced, out, options=SMALL, jobs=1, show_progress=False)
    before = _snapshot(out)
    _delay_turn(synced / "S01" / "T01" / "labels.parquet", 20)
    again = build_balanced(synced, out, options=SMALL, jobs=1, show_progress=False)
    assert again.trials_written == 1 and again.trials_reused == 3
    after = _snapshot(out)
    changed = {name for name in after if before.get(name) != after[name]}
    assert changed and all("/S01/T01/" in name for name in changed)

    clean = tmp_path / "clean"
    build_balanced(synced, clean, options=SMALL, jobs=1, show_progress=False)
    assert (out / "manifest.json").read_bytes() == (clean / "manifest.json").read_bytes()
    for parquet in sorted(clean.rglob("*.parquet")):
        relative = parquet.relative_to(clean)
        assert (out / relative).read_bytes() == parquet.read_bytes(), relative
    verify_dataset(out)


@pytest.mark.parametrize("damage", ["[]", '{"key": null}', "{"])
def test_a_damaged_trial_record_is_rewritten_with_its_trial_only(small_synced, tmp_path, damage):
    out = tmp_path / "dataset"
    build_balanced(small_synced, out, options=SMALL, jobs=1, show_progress=False)
    manifest = (out / "manifest.json").read_bytes()
    record = out / "meta" / "trials" / "S01_T13.json"
    kept = record.read_bytes()
    record.write_text(damage)
    again = build_balanced(small_synced, out, options=SMALL, jobs=1, show_progress=False)
    assert again.trials_written == 1 and again.trials_reused == 3
    assert record.read_bytes() == kept  # the same images, so the same record
    assert (out / "manifest.json").read_bytes() == manifest
