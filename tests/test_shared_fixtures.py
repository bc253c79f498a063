"""The shared fixtures of tests/conftest.py are what they claim, and sharing them stays safe."""

from __future__ import annotations

import stat
from pathlib import Path

import pytest

from shared_acquisition import Acquisition, Shared, digest, make_read_only, signature
from walkit_data.acquisition.simulate import simulate


def _files(folder: Path) -> dict[str, bytes]:
    return {
        p.relative_to(folder).as_posix(): p.read_bytes() for p in folder.rglob("*") if p.is_file()
    }


def test_one_trial_raw_is_what_simulate_writes_for_one_trial(
    one_trial_raw: Acquisition, small_protocol: Path, tmp_path: Path
) -> None:
    simulate(
        tmp_path / "raw", subjects=1, seed=0, trials=1, protocol_path=small_protocol,
        show_progress=False,
    )  # fmt: skip
    assert _files(one_trial_raw.raw) == _files(tmp_path / "raw")


def test_the_tiny_acquisition_has_its_two_trials_at_every_stage(
    tiny_labelled: Acquisition, small_protocol: Path
) -> None:
    assert "width = 64\nheight = 48" in small_protocol.read_text()
    assert tiny_labelled.camera == (64, 48)
    for folder in (tiny_labelled.raw, tiny_labelled.synced):
        assert sorted(p.name for p in (folder / "S01").iterdir() if p.is_dir()) == ["T01", "T02"]
    assert (tiny_labelled.synced / "S01/T02/labels.parquet").is_file()
    assert sorted(p.name for p in (tiny_labelled.reports / "trials").glob("*.html")) == [
        "S01_T01.html",
        "S01_T02.html",
    ]


def test_shared_trees_are_read_only_and_their_copies_writable(
    tiny_synced: Acquisition, tmp_path: Path
) -> None:
    shared = [tiny_synced.root, *tiny_synced.root.rglob("*")]
    assert not any(p.stat().st_mode & (stat.S_IWUSR | stat.S_IWGRP | stat.S_IWOTH) for p in shared)
    copy = tiny_synced.copy(tmp_path)
    assert sorted(p.name for p in copy.root.iterdir()) == ["raw", "synced"]
    (copy.synced / "S01/T01/frames.parquet").write_bytes(b"changed in the copy")
    (copy.raw / "S01/T02/new.txt").write_text("a new file")
    assert _files(copy.raw) != _files(tiny_synced.raw)


@pytest.mark.parametrize("change", ["write", "replace", "add", "remove", "add-folder"])
def test_a_change_to_a_shared_tree_is_seen(tmp_path: Path, change: str) -> None:
    tree = tmp_path / "tree"
    (tree / "S01").mkdir(parents=True)
    (tree / "S01" / "a.txt").write_text("a")
    (tree / "b.txt").write_text("b")
    make_read_only(tree)
    kept = Shared(tree, signature(tree), digest(tree))
    assert kept.changes() == []
    (tree / "S01").chmod(0o755)  # as root can, whatever the mode says
    if change == "write":
        (tree / "S01" / "a.txt").chmod(0o644)
        (tree / "S01" / "a.txt").write_text("A")
    elif change == "replace":
        (tree / "S01" / "new").write_text("a")
        (tree / "S01" / "new").replace(tree / "S01" / "a.txt")
    elif change == "add":
        (tree / "S01" / "c.txt").write_text("c")
    elif change == "remove":
        (tree / "S01" / "a.txt").unlink()
    else:
        (tree / "S01" / "T01").mkdir()
    assert kept.changes() != []
    if change != "replace":  # same bytes under the same name: the digest cannot tell
        assert digest(tree) != kept.sha256
