"""The decoder checks the dataset against manifest.json before use; its caches follow content."""

from __future__ import annotations

import json
import os
import shutil
import sys
import time
from pathlib import Path

import numpy as np
import pandas as pd
import pytest

from walkit_data.dataset.manifest import write_manifest
from walkit_data.decoder.data import (
    HASHES_FILE,
    DatasetFiles,
    load_inputs,
    read_frames,
    window_index,
)
from walkit_data.decoder.errors import DecoderError
from walkit_data.decoder.evaluate import evaluate

from .conftest import TINY_SPEC

CHANGED = "the dataset changed since it was built; rebuild it or pass --no-verify"
QUICK = {"threads": 1, "splits": ("val", "test"), "gradcam_splits": ()}
TINY_TRAIN = ["--size", "32", "--width", "8", "--max-epochs", "1", "--batch-size", "16"]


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


def _copy(tiny_dataset, tmp_path: Path, trained: Path | None = None) -> Path:
    """tmp_path/dataset (a copy of the tiny dataset) and, given a trained folder, its checkpoints
    in tmp_path/results; the tests run in tmp_path, so messages say `dataset/…`."""
    shutil.copytree(tiny_dataset.root, tmp_path / "dataset")
    if trained is not None:
        shutil.copytree(trained / "checkpoints", tmp_path / "results" / "checkpoints")
    return Path("dataset")


def _settle(root: Path) -> None:
    # Files changed less than a second before they are hashed are not remembered (a change in
    # the same clock tick would keep their stat): wait until the newest one is older.
    newest = max(p.stat().st_ctime_ns for p in root.rglob("*") if p.is_file())
    wait = (newest + 1_200_000_000 - time.time_ns()) / 1e9
    if wait > 0:
        time.sleep(wait)


def _flip_a_byte(path: Path) -> None:
    data = bytearray(path.read_bytes())
    data[len(data) // 2] ^= 0xFF
    path.write_bytes(bytes(data))


def _images(root: Path) -> list[str]:
    return sorted(p.relative_to(root).as_posix() for p in (root / "images").rglob("*_rgb.png"))


def test_edited_frame_table_is_refused_and_no_verify_trains(
    tiny_dataset, tmp_path, monkeypatch, capsys
):
    monkeypatch.chdir(tmp_path)
    root = _copy(tiny_dataset, tmp_path)
    table = root / "data" / "train-00000-of-00001.parquet"
    frames = pd.read_parquet(table)
    frames["label"] = (frames["label"] + 1) % 4  # a user "fixes" the labels by hand
    frames.to_parquet(table, index=False)
    argv = ["decoder", "train", "dataset", "--out", "results", *TINY_TRAIN, "--threads", "1"]
    code, out, err = _cli(argv, monkeypatch, capsys)
    assert code == 1 and out == "" and "Traceback" not in err
    (line,) = err.strip().splitlines()
    assert line.startswith("error: dataset/data/train-00000-of-00001.parquet: ")
    assert "differs from manifest.json" in line and line.endswith(CHANGED)
    assert not Path("results/checkpoints").exists()
    code, out, err = _cli([*argv, "--no-verify"], monkeypatch, capsys)
    assert code == 0, err
    assert "best validation macro-F1" in out


def test_changed_image_is_refused_naming_it(tiny_dataset, trained, tmp_path, monkeypatch, capsys):
    monkeypatch.chdir(tmp_path)
    root = _copy(tiny_dataset, tmp_path, trained)
    victim = read_frames(root)["rgb_path"][0]  # a train image: the first split evaluated
    _flip_a_byte(root / victim)
    argv = ["decoder", "evaluate", "dataset", "--out", "results", "--threads", "1"]
    code, _, err = _cli(argv, monkeypatch, capsys)
    assert code == 1 and "Traceback" not in err
    assert err.strip() == f"error: dataset/{victim}: sha256 differs from manifest.json: {CHANGED}"
    assert not Path("results/metrics.json").exists()


def test_online_fails_the_changed_trial_and_exits_1(
    tiny_dataset, trained, tmp_path, monkeypatch, capsys
):
    monkeypatch.chdir(tmp_path)
    root = _copy(tiny_dataset, tmp_path, trained)
    (trial_table,) = (root / "untrimmed").rglob("frames.parquet")
    victim = pd.read_parquet(trial_table)["rgb_path"][40]
    _flip_a_byte(root / victim)
    argv = ["decoder", "online", "dataset", "--out", "results", "--threads", "1"]
    code, out, err = _cli(argv, monkeypatch, capsys)
    assert code == 1 and "Traceback" not in err + out
    expected = f"failed S08/T01: dataset/{victim}: sha256 differs from manifest.json: {CHANGED}"
    assert expected in " ".join(out.split())
    doc = json.loads(Path("results/metrics.json").read_text())
    assert doc["online"]["trials_failed"] == 1
    code, out, err = _cli([*argv, "--no-verify"], monkeypatch, capsys)
    assert code == 1  # unchecked, the damaged frame is read and does not decode
    assert f"dataset/{victim}: image is missing or does not decode" in " ".join(out.split())


def test_missing_manifest_and_wrong_shape_info_are_one_line(
    tiny_dataset, trained, tmp_path, monkeypatch, capsys
):
    monkeypatch.chdir(tmp_path)
    root = _copy(tiny_dataset, tmp_path)
    info = root / "meta" / "info.json"
    info.write_text(json.dumps([json.loads(info.read_text())]))
    argv = ["decoder", "train", "dataset", "--out", "results", *TINY_TRAIN, "--threads", "1"]
    code, _, err = _cli(argv, monkeypatch, capsys)
    assert code == 1  # refused: the file changed since the build
    assert err.strip().startswith("error: dataset/meta/info.json: ") and CHANGED in err
    shutil.copytree(trained / "checkpoints", tmp_path / "r_online" / "checkpoints")
    online = ["decoder", "online", "dataset", "--out", "r_online", "--threads", "1"]
    for run in ([*argv, "--no-verify"], None, online):
        if run is None:  # the manifest agrees with the file: its shape is what is wrong
            write_manifest(root)
            run = argv
        code, _, err = _cli(run, monkeypatch, capsys)  # online needs no field, yet refuses
        assert code == 1 and "Traceback" not in err
        assert err.strip() == (
            "error: dataset/meta/info.json: dataset metadata is a list, expected a JSON object"
        )
    (root / "manifest.json").unlink()
    code, _, err = _cli(argv, monkeypatch, capsys)
    assert code == 1 and err.strip() == (
        "error: dataset/manifest.json: no manifest.json: `walkit-data build-balanced` did not "
        "finish; rebuild it or pass --no-verify"
    )


def test_second_run_over_an_unchanged_dataset_hashes_nothing(tiny_dataset, tmp_path):
    _settle(tiny_dataset.root)
    images = _images(tiny_dataset.root)
    started = time.perf_counter()
    first = DatasetFiles(tiny_dataset.root, cache_dir=tmp_path)
    first.check(images)
    first_s = time.perf_counter() - started
    assert first.hashes.hashed == len(images) + 2  # and info.json, sequences.parquet
    started = time.perf_counter()
    second = DatasetFiles(tiny_dataset.root, cache_dir=tmp_path)
    second.check(images)
    second_s = time.perf_counter() - started
    assert second.hashes.hashed == 0 and second.hashes.reused == len(images) + 2
    print(f"verify {len(images)} images: first {first_s * 1e3:.1f} ms, again {second_s * 1e3:.1f}")


def test_an_edit_that_restores_the_mtime_is_still_caught(tiny_dataset, tmp_path, monkeypatch):
    monkeypatch.chdir(tmp_path)
    root = _copy(tiny_dataset, tmp_path)
    _settle(root)
    images = _images(root)
    DatasetFiles(root, cache_dir=tmp_path / "cache").check(images)
    victim = root / images[7]
    before = victim.stat()
    _flip_a_byte(victim)  # same size, same inode
    os.utime(victim, ns=(before.st_atime_ns, before.st_mtime_ns))
    assert victim.stat().st_mtime_ns == before.st_mtime_ns
    assert victim.stat().st_size == before.st_size and victim.stat().st_ino == before.st_ino
    files = DatasetFiles(root, cache_dir=tmp_path / "cache")
    with pytest.raises(DecoderError, match=f"{images[7]}: sha256 differs from manifest.json"):
        files.check(images)
    assert files.hashes.hashed == 1  # the others came from the cache


def test_replaced_images_never_get_stale_cached_inputs(
    tiny_dataset, trained, tmp_path, monkeypatch
):
    monkeypatch.chdir(tmp_path)
    root = _copy(tiny_dataset, tmp_path, trained)
    out = Path("results")
    first = evaluate(root, out, **QUICK, show_progress=False)
    index = window_index(read_frames(root), TINY_SPEC.window).split("val")
    before = load_inputs(root, index, TINY_SPEC, show_progress=False)

    # Every image replaced by another sequence's (one trial folder holds one sequence of ten
    # frames): same names, same frames.parquet, and even the old mtimes put back.
    images = _images(root)
    contents = [(root / rel).read_bytes() for rel in images]
    times = [(root / rel).stat() for rel in images]
    shift = tiny_dataset.sequence_length
    for i, rel in enumerate(images):
        (root / rel).write_bytes(contents[(i + shift) % len(images)])
        os.utime(root / rel, ns=(times[i].st_atime_ns, times[i].st_mtime_ns))

    with pytest.raises(DecoderError, match=r"differs from manifest\.json"):
        evaluate(root, out, **QUICK, show_progress=False)
    stale = evaluate(root, out, **QUICK, verify=False, show_progress=False)
    shutil.copytree(out / "checkpoints", tmp_path / "fresh" / "checkpoints")
    fresh = evaluate(root, tmp_path / "fresh", **QUICK, verify=False, show_progress=False)
    for split in QUICK["splits"]:
        assert stale["offline"][split]["confusion"] == fresh["offline"][split]["confusion"]
    assert any(
        first["offline"][s]["confusion"] != fresh["offline"][s]["confusion"]
        for s in QUICK["splits"]
    )
    cached = load_inputs(
        root,
        index,
        TINY_SPEC,
        cache_dir=out / "cache",
        files=DatasetFiles(root, verify=False, cache_dir=out / "cache"),
        show_progress=False,
    )
    recomputed = load_inputs(root, index, TINY_SPEC, show_progress=False)
    np.testing.assert_array_equal(cached, recomputed)
    assert not np.array_equal(recomputed, before)


def test_damaged_caches_are_computed_again(tiny_dataset, tmp_path):
    _settle(tiny_dataset.root)
    index = window_index(read_frames(tiny_dataset.root), TINY_SPEC.window).split("test")
    files = DatasetFiles(tiny_dataset.root, cache_dir=tmp_path)
    expected = load_inputs(tiny_dataset.root, index, TINY_SPEC, show_progress=False)
    load_inputs(
        tiny_dataset.root, index, TINY_SPEC, cache_dir=tmp_path, files=files, show_progress=False
    )
    (cached,) = tmp_path.glob("inputs-*.npy")
    cached.write_bytes(b"\x93NUMPY broken")
    (tmp_path / HASHES_FILE).write_text("[1, 2")
    again = DatasetFiles(tiny_dataset.root, cache_dir=tmp_path)
    got = load_inputs(
        tiny_dataset.root, index, TINY_SPEC, cache_dir=tmp_path, files=again, show_progress=False
    )
    np.testing.assert_array_equal(got, expected)
    assert again.hashes.hashed > 0  # the hash cache started afresh
