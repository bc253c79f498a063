"""Every export refuses an --out inside an input tree (synced/, and the raw/ it was made from),
with the same one line, and writes nothing there."""

from __future__ import annotations

from pathlib import Path

import pytest

from shared_acquisition import Acquisition

from .conftest import copy_synced, run_cli


@pytest.mark.parametrize("export", ["mcap", "lerobot", "elan"])
@pytest.mark.parametrize("tree", ["raw", "synced"])
def test_an_export_into_an_input_tree_is_refused(
    labelled: Acquisition, tmp_path: Path, export: str, tree: str
) -> None:
    synced = copy_synced(labelled, tmp_path)
    inside = tmp_path / tree / export
    before = sorted(p.relative_to(tmp_path) for p in tmp_path.rglob("*"))
    # lerobot checks its split subjects first: the simulated subject is S01
    splits = ("--test-subjects", "1", "--val-subjects", "") if export == "lerobot" else ()
    done = run_cli("export", export, str(synced), "--out", str(inside), *splits)
    assert done.returncode == 2, done.stdout + done.stderr
    lines = [line for line in done.stderr.splitlines() if line.strip()]
    assert lines == [
        f"error: {inside}: the output folder lies inside the input folder "
        f"{tmp_path / tree}; choose a folder outside it"
    ]
    assert not inside.exists()
    assert sorted(p.relative_to(tmp_path) for p in tmp_path.rglob("*")) == before
