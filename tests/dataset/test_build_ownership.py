"""build-balanced owns its folder: a person's files are never removed, one build at a time."""

from __future__ import annotations

import dataclasses
import json
import os
import signal
import subprocess
import sys
import time
from pathlib import Path

import pytest

from walkit_data.dataset.build import build_balanced
from walkit_data.dataset.errors import VerifyError
from walkit_data.dataset.manifest import verify_dataset, write_manifest
from walkit_data.ownership import HOLDER_FILE

from .conftest import SMALL

CLI = [sys.executable, "-m", "walkit_data.cli"]
# The command line's spelling of SMALL: test subject 2, no validation subject.
SMALL_ARGS = ["--test-subjects", "2", "--val-subjects", "", "--jobs", "1", "--no-progress"]


def _tree(root: Path) -> dict[str, bytes]:
    return {p.relative_to(root).as_posix(): p.read_bytes() for p in root.rglob("*") if p.is_file()}


def _build(synced: Path, out: Path) -> subprocess.Popen[str]:
    return subprocess.Popen(
        [*CLI, "build-balanced", str(synced), "--out", str(out), *SMALL_ARGS],
        stdout=subprocess.PIPE,
        stderr=subprocess.PIPE,
        text=True,
    )


def test_a_folder_with_a_persons_files_is_refused_and_kept(
    small_synced: Path, tmp_path: Path
) -> None:
    out = tmp_path / "mine"
    (out / "data").mkdir(parents=True)
    (out / "meta").mkdir()
    (out / "data" / "notes.csv").write_text("trial,comment\nT01,fine\n")
    (out / "meta" / "n.txt").write_text("my notes\n")
    before = _tree(out)
    result = subprocess.run(
        [*CLI, "build-balanced", str(small_synced), "--out", str(out), *SMALL_ARGS],
        capture_output=True,
        text=True,
        check=False,
    )
    assert result.returncode == 2, result.stderr
    lines = result.stderr.splitlines()
    assert lines == [
        f"error: {out}: not empty and not written by walkit-data build-balanced "
        "(no .walkit-data marker); choose an empty or new folder"
    ]
    assert _tree(out) == before and sorted(p.name for p in out.iterdir()) == ["data", "meta"]


def test_a_rebuild_removes_only_its_own_stale_files(
    built: tuple[Path, Path, object], tmp_path: Path
) -> None:
    synced, reference, _ = built
    out = reference.parent / "rebuilt"  # beside the reference: the same relative input
    without_untrimmed = dataclasses.replace(SMALL, untrimmed=False, seed=5)
    build_balanced(synced, out, options=without_untrimmed, jobs=1, show_progress=False)
    stale = sorted(p.relative_to(out).as_posix() for p in (out / "images").rglob("*.png"))
    (out / "data" / "notes.csv").write_text("trial,comment\nT01,fine\n")  # a person's file
    (out / "images" / "S01" / "keep.txt").write_text("mine\n")
    build_balanced(synced, out, options=SMALL, jobs=1, show_progress=False)
    assert (out / "data" / "notes.csv").read_text() == "trial,comment\nT01,fine\n"
    assert (out / "images" / "S01" / "keep.txt").read_text() == "mine\n"
    wanted = json.loads((reference / "manifest.json").read_text())["files"]
    assert any(name not in wanted for name in stale)  # the seed moved some sequences
    assert not [name for name in stale if name not in wanted and (out / name).exists()]
    # Apart from the person's two files, the folder is the undisturbed build's, byte for byte.
    mine = {"data/notes.csv", "images/S01/keep.txt"}
    visible = {k: v for k, v in _tree(out).items() if k not in mine and not k.startswith(".")}
    assert visible == {k: v for k, v in _tree(reference).items() if not k.startswith(".")}
    with pytest.raises(
        VerifyError, match=r"(notes\.csv|keep\.txt): (file )?not in (the manifest|manifest\.json)"
    ):
        verify_dataset(out, decode=False)  # the manifest lists the build's files only


def test_a_second_build_into_the_same_folder_stops_naming_the_first(
    built: tuple[Path, Path, object],
) -> None:
    synced, reference, _ = built
    out = reference.parent / "contended"
    first = _build(synced, out)
    try:
        deadline = time.monotonic() + 60
        while not (out / HOLDER_FILE).exists() and first.poll() is None:
            assert time.monotonic() < deadline, "the first build never took the lock"
            time.sleep(0.02)
        os.kill(first.pid, signal.SIGSTOP)  # held mid-build while the second one starts
        second = subprocess.run(
            [*CLI, "build-balanced", str(synced), "--out", str(out), *SMALL_ARGS],
            capture_output=True,
            text=True,
            check=False,
            timeout=60,  # the first is stopped: a second that waited for the lock would hang here
        )
        os.kill(first.pid, signal.SIGCONT)
        assert second.returncode == 1, second.stderr
        assert second.stderr.splitlines() == [
            f"error: {out}: another walkit-data build-balanced run (pid {first.pid}) is writing "
            "this folder; wait for it to end or stop it"
        ]
        _, errors = first.communicate(timeout=300)
        assert first.returncode == 0, errors
    finally:
        if first.poll() is None:
            os.kill(first.pid, signal.SIGCONT)
            first.kill()
            first.wait()
    verified = subprocess.run(
        [*CLI, "dataset", "verify", str(out)], capture_output=True, text=True, check=False
    )
    assert verified.returncode == 0, verified.stdout + verified.stderr
    assert (out / "manifest.json").read_bytes() == (reference / "manifest.json").read_bytes()


def test_an_earlier_versions_dataset_is_adopted_and_its_stale_files_removed(
    built: tuple[Path, Path, object],
) -> None:
    synced, reference, _ = built
    out = reference.parent / "earlier"
    build_balanced(
        synced, out, options=dataclasses.replace(SMALL, seed=7), jobs=1, show_progress=False
    )
    # What an earlier walkit-data left: no marker, a manifest listing every file present then
    # (a person's file in the top folder included), the person's later file in data/.
    for name in (".walkit-data", ".walkit-data.lock"):
        (out / name).unlink()
    (out / "my-notes.txt").write_text("kept\n")
    write_manifest(out)
    (out / "data" / "notes.csv").write_text("trial\nT01\n")
    stale = {p.relative_to(out).as_posix() for p in (out / "images").rglob("*.png")}
    build_balanced(synced, out, options=SMALL, jobs=1, show_progress=False)
    assert json.loads((out / ".walkit-data").read_text())["stage"] == "build-balanced"
    assert (out / "my-notes.txt").read_text() == "kept\n"
    assert (out / "data" / "notes.csv").read_text() == "trial\nT01\n"
    mine = {"my-notes.txt", "data/notes.csv"}
    visible = {k: v for k, v in _tree(out).items() if k not in mine and not k.startswith(".")}
    assert visible == {k: v for k, v in _tree(reference).items() if not k.startswith(".")}
    assert stale - set(visible)  # the earlier build's own stale images are gone
