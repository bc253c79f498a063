"""Every failure counted: build-balanced on a real simulate → sync run with one trial broken.

One simulated subject (a copy of the shared tiny raw/: two trials, a 64×48 camera) is copied as
a second subject, so the broken subject's loss leaves the other's sequences whole. Each case
breaks one thing in a copy, checks the exit code, the reason line and the other subject's files,
then repairs it and checks that a rerun gives files identical to an undisturbed build.
"""

from __future__ import annotations

import os
import re
import shutil
import subprocess
import sys
from pathlib import Path

import pandas as pd
import pytest

from shared_acquisition import Acquisition
from walkit_data.labelling.pipeline import label_qc
from walkit_data.sync import sync_acquisition

from .frame_faults import corrupt_bag_frame

pytestmark = pytest.mark.slow

# Both subjects train (no test or validation subject asked), no untrimmed trials: 4 sequences
# per subject, a few seconds per build.
BUILD = [
    "--no-untrimmed",
    "--transitions-s",
    "0",
    "--test-subjects",
    "",
    "--val-subjects",
    "",
    "-j",
    "2",
]


def _cli(*args: str) -> subprocess.CompletedProcess[str]:
    return subprocess.run(
        [sys.executable, "-m", "walkit_data.cli", *args],
        capture_output=True,
        text=True,
        check=False,
        env={**os.environ, "COLUMNS": "250"},
    )


def _build(root: Path, out: Path) -> subprocess.CompletedProcess[str]:
    return _cli("build-balanced", str(root / "synced"), "--out", str(out), "--no-progress", *BUILD)


def _files(folder: Path) -> dict[str, bytes]:
    return {
        p.relative_to(folder).as_posix(): p.read_bytes() for p in folder.rglob("*") if p.is_file()
    }


@pytest.fixture(scope="module")
def acquisition(tiny_raw: Acquisition, tmp_path_factory: pytest.TempPathFactory) -> Path:
    root = tiny_raw.copy(tmp_path_factory.mktemp("failures")).root
    shutil.copytree(root / "raw/S01", root / "raw/S02")
    subjects = (root / "raw/subjects.csv").read_text().splitlines()
    (root / "raw/subjects.csv").write_text(
        "\n".join([*subjects, subjects[1].replace("S01", "S02")]) + "\n"
    )
    sync_acquisition(root / "raw", root / "synced", jobs=2, show_progress=False)
    label_qc(root / "synced", root / "reports", jobs=2, thumbnails=False, show_progress=False)
    reference = _build(root, root / "reference")
    assert reference.returncode == 0, reference.stdout + reference.stderr
    assert reference.stdout.startswith(
        "build-balanced: 4 trials ok (4 written, 0 already done), 0 failed"
    )
    return root


@pytest.fixture
def broken(acquisition: Path, tmp_path: Path) -> Path:
    root = tmp_path / "copy"
    for name in ("raw", "synced"):
        shutil.copytree(acquisition / name, root / name)
    return root


def _used_frame(acquisition: Path, column: str) -> tuple[int, str]:
    """A frame of S01/T01 in the undisturbed dataset, and its rgb or depth reference."""
    data = pd.read_parquet(acquisition / "reference/data")
    index = int(data[(data["subject"] == "S01") & (data["trial"] == "T01")]["frame_index"].iloc[5])
    frames = pd.read_parquet(acquisition / "synced/S01/T01/frames.parquet")
    return index, str(frames.loc[frames["frame_index"] == index, column].iloc[0])


def _assert_s02_whole(acquisition: Path, out: Path) -> None:
    """The other subject's sequences and images are those of the undisturbed build."""
    reference = acquisition / "reference"
    data = pd.read_parquet(out / "data")
    assert set(data["subject"]) == {"S02"} and len(data) == 4 * 40
    expected = {k: v for k, v in _files(reference).items() if k.startswith("images/S02/")}
    got = {k: v for k, v in _files(out).items() if k.startswith("images/S02/")}
    assert got == expected and len(got) == 4 * 40 * 3


def _assert_rerun_identical(acquisition: Path, root: Path, out: Path) -> None:
    rerun = _build(root, out)
    assert rerun.returncode == 0, rerun.stdout + rerun.stderr
    assert _files(out) == _files(acquisition / "reference")


def test_a_missing_parquet_fails_its_trial_and_exits_1(acquisition: Path, broken: Path):
    frames = broken / "synced/S01/T01/frames.parquet"
    saved = frames.read_bytes()
    frames.unlink()
    out = broken / "dataset"
    result = _build(broken, out)
    assert result.returncode == 1, result.stdout + result.stderr
    first = result.stdout.splitlines()[0]
    assert first == f"build-balanced: 3 trials ok (2 written, 0 already done), 1 failed -> {out}"
    assert f"failed S01/T01: {frames}: missing (run `walkit-data sync`)" in result.stdout
    _assert_s02_whole(acquisition, out)
    frames.write_bytes(saved)
    _assert_rerun_identical(acquisition, broken, out)


@pytest.mark.parametrize("column", ["rgb_ref", "depth_ref"])
def test_a_corrupt_frame_in_the_bag_fails_its_trial_naming_the_frame(
    acquisition: Path, broken: Path, column: str
):
    index, ref = _used_frame(acquisition, column)
    bag = broken / "raw/S01/T01/walker.bag"
    saved = bag.read_bytes()
    corrupt_bag_frame(bag.parent, ref)  # 16 bytes flipped in a JPEG (RGB) or PNG (depth)
    out = broken / "dataset"
    result = _build(broken, out)
    assert result.returncode == 1, result.stdout + result.stderr
    kind = "rgb" if column == "rgb_ref" else "depth"
    [line] = [x for x in result.stdout.splitlines() if x.strip().startswith("failed")]
    assert re.fullmatch(
        rf"\s*failed S01/T01: .*walker\.bag: {kind} frame {index} \({re.escape(ref)}\) "
        r"cannot be decoded: .*",
        line,
    ), line
    _assert_s02_whole(acquisition, out)
    bag.write_bytes(saved)
    _assert_rerun_identical(acquisition, broken, out)


def test_synced_moved_away_from_raw_names_the_missing_raw_file(acquisition: Path, broken: Path):
    (broken / "raw").rename(broken / "raw-elsewhere")
    out = broken / "dataset"
    result = _build(broken, out)
    assert result.returncode == 1, result.stdout + result.stderr
    assert result.stdout.splitlines()[0] == "build-balanced: 0 trials ok, 4 failed"
    for trial in ("S01/T01", "S01/T02", "S02/T01", "S02/T02"):
        bag = broken / "raw" / trial / "walker.bag"
        assert f"failed {trial}: {bag}: raw file not found" in result.stdout
    assert "no trial gives a sequence" not in result.stdout + result.stderr
    assert "nothing to build: 4 trial(s) failed" in result.stderr
    assert not out.exists()
    (broken / "raw-elsewhere").rename(broken / "raw")
    _assert_rerun_identical(acquisition, broken, out)


def _unshare_tmpfs() -> bool:
    probe = subprocess.run(
        [
            "unshare",
            "-rm",
            "sh",
            "-c",
            "mount -t tmpfs -o size=1m tmpfs /mnt || mount -t tmpfs -o size=1m tmpfs /tmp",
        ],
        capture_output=True,
        check=False,
    )
    return probe.returncode == 0


needs_tmpfs = pytest.mark.skipif(
    shutil.which("unshare") is None or not _unshare_tmpfs(),
    reason="needs unshare -rm to mount a small tmpfs (a real full disk)",
)


def _build_on_tmpfs(root: Path, disk: Path, options: str) -> subprocess.CompletedProcess[str]:
    """build-balanced into a fresh tmpfs mounted at `disk` in a private mount namespace."""
    disk.mkdir()
    command = [sys.executable, "-m", "walkit_data.cli", "build-balanced", str(root / "synced"),
               "--out", str(disk / "dataset"), "--no-progress", *BUILD]  # fmt: skip
    script = f'mount -t tmpfs -o {options} tmpfs "$0" && exec "$@"'
    return subprocess.run(
        ["unshare", "-rm", "sh", "-c", script, str(disk), *command],
        capture_output=True,
        text=True,
        check=False,
        env={**os.environ, "COLUMNS": "250"},
    )


@needs_tmpfs
def test_a_disk_too_small_for_the_images_is_refused_before_writing(acquisition: Path, tmp_path):
    result = _build_on_tmpfs(acquisition, tmp_path / "disk", "size=64k")
    assert result.returncode == 1, result.stdout + result.stderr
    error = [line for line in result.stderr.splitlines() if line.strip()]
    assert len(error) == 1 and "Traceback" not in result.stderr
    assert re.search(
        r"no space left on \S*dataset: [\d.]+ kB free, needs about [\d.]+ [kM]B for the images",
        error[0],
    )


@pytest.mark.serial  # workers stopped at ENOSPC: their teardown raced beside another test process
@needs_tmpfs
def test_a_disk_filling_up_in_a_worker_surfaces_as_no_space(acquisition: Path, tmp_path):
    # Plenty of bytes (the free-space check passes) but few inodes: the workers' PNGs hit ENOSPC.
    result = _build_on_tmpfs(acquisition, tmp_path / "disk", "size=64m,nr_inodes=40")
    assert result.returncode == 1, result.stdout + result.stderr
    error = [line for line in result.stderr.splitlines() if line.strip()]
    assert re.fullmatch(r"error: no space left on \S+/dataset/\S+: [\d.]+ [kMG]?B free", error[-1])
    assert "Traceback" not in result.stderr
    assert "no trial gives a sequence" not in result.stdout + result.stderr
    assert "failed S0" not in result.stdout  # not blamed on a trial
