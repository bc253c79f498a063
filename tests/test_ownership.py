"""`walkit_data.ownership`: the marker, the refusals and the lock, on folders built in tmp_path."""

from __future__ import annotations

import json
import os
import subprocess
import sys
from pathlib import Path

import pytest

from walkit_data import __version__
from walkit_data.atomic import atomic_dir
from walkit_data.errors import OutputBusyError, OutputRefusedError
from walkit_data.ownership import (
    HOLDER_FILE,
    MARKER_FILE,
    Stage,
    own_output,
    recorded_inputs,
)


def _tree(root: Path) -> dict[str, bytes]:
    return {p.relative_to(root).as_posix(): p.read_bytes() for p in root.rglob("*") if p.is_file()}


def _raw(tmp_path: Path) -> Path:
    raw = tmp_path / "raw"
    (raw / "S01" / "T01").mkdir(parents=True)
    (raw / "S01" / "T01" / "walker.bag").write_bytes(b"a recording")
    return raw


def test_the_marker_names_the_stage_the_version_and_the_inputs(tmp_path: Path) -> None:
    raw = _raw(tmp_path)
    with own_output(tmp_path / "synced", Stage.SYNC, inputs=[raw]) as claim:
        (claim.out / "index.parquet").write_bytes(b"x")
    marker = json.loads((tmp_path / "synced" / MARKER_FILE).read_text())
    assert marker == {
        "schema_version": 1,
        "stage": "sync",
        "tool": "walkit-data",
        "version": __version__,
        "inputs": ["../raw"],
    }
    assert recorded_inputs(tmp_path / "synced") == [raw]
    assert not (tmp_path / "synced" / HOLDER_FILE).exists()  # the pid goes with the run


@pytest.mark.parametrize(
    ("out", "reason"),
    [
        ("raw", "is the input folder"),
        ("raw/S01/T01", "lies inside the input folder"),
        (".", "contains the input folder"),
    ],
)
def test_an_output_overlapping_its_input_is_refused_and_the_input_kept(
    tmp_path: Path, out: str, reason: str
) -> None:
    raw = _raw(tmp_path)
    before = _tree(tmp_path)
    with (
        pytest.raises(OutputRefusedError, match=reason),
        own_output(tmp_path / out, Stage.SYNC, inputs=[raw]),
    ):
        pytest.fail("the claim should have been refused")
    assert _tree(tmp_path) == before


def test_a_folder_of_someone_else_is_refused_unless_the_stage_recognises_it(
    tmp_path: Path,
) -> None:
    user = tmp_path / "dataset"
    (user / "data").mkdir(parents=True)
    (user / "data" / "notes.csv").write_text("mine\n")
    before = _tree(user)
    with (
        pytest.raises(OutputRefusedError, match="not written by walkit-data build-balanced"),
        own_output(user, Stage.BUILD_BALANCED, force=True),
    ):
        pytest.fail("a person's folder must be refused, --force or not")
    assert _tree(user) == before
    # An earlier walkit-data's dataset (no marker yet) is adopted when the stage knows it.
    (user / "manifest.json").write_text("{}")
    with own_output(
        user, Stage.BUILD_BALANCED, recognise=lambda f: (f / "manifest.json").is_file()
    ) as claim:
        assert claim.adopted
    assert json.loads((user / MARKER_FILE).read_text())["stage"] == "build-balanced"


def test_another_stage_or_another_input_is_refused(tmp_path: Path) -> None:
    raw = _raw(tmp_path)
    other = _raw(tmp_path / "elsewhere")
    with own_output(tmp_path / "synced", Stage.SYNC, inputs=[raw]) as claim:
        (claim.out / "index.parquet").write_bytes(b"x")
    with (
        pytest.raises(OutputRefusedError, match="written by walkit-data sync, not build-balanced"),
        own_output(tmp_path / "synced", Stage.BUILD_BALANCED),
    ):
        pytest.fail("another stage's folder must be refused")
    with (
        pytest.raises(OutputRefusedError, match="pass --force"),
        own_output(tmp_path / "synced", Stage.SYNC, inputs=[other]),
    ):
        pytest.fail("a folder made from another input needs --force")
    with own_output(tmp_path / "synced", Stage.SYNC, inputs=[other], force=True):
        pass
    assert json.loads((tmp_path / "synced" / MARKER_FILE).read_text())["inputs"] == [
        "../elsewhere/raw"
    ]


def test_a_missing_input_is_left_to_the_stage_and_the_marker_kept(tmp_path: Path) -> None:
    raw = _raw(tmp_path)
    with own_output(tmp_path / "synced", Stage.SYNC, inputs=[raw]) as claim:
        (claim.out / "index.parquet").write_bytes(b"x")
    marker = (tmp_path / "synced" / MARKER_FILE).read_bytes()
    with own_output(tmp_path / "synced", Stage.SYNC, inputs=[tmp_path / "nope"]):
        pass  # the stage raises its own "run `walkit-data simulate`" here
    assert (tmp_path / "synced" / MARKER_FILE).read_bytes() == marker
    with own_output(tmp_path / "fresh", Stage.SYNC, inputs=[tmp_path / "nope"]):
        pass
    assert not (tmp_path / "fresh").exists()  # nothing written: the folder goes again


def test_a_second_writer_stops_at_once_naming_the_first_ones_pid(tmp_path: Path) -> None:
    out = tmp_path / "dataset"
    script = (
        "import sys, time\n"
        "from pathlib import Path\n"
        "from walkit_data.ownership import Stage, own_output\n"
        f"with own_output(Path({str(out)!r}), Stage.BUILD_BALANCED):\n"
        "    print('held', flush=True)\n"
        "    time.sleep(60)\n"
    )
    holder = subprocess.Popen([sys.executable, "-c", script], stdout=subprocess.PIPE, text=True)
    try:
        assert holder.stdout is not None and holder.stdout.readline().strip() == "held"
        with (
            pytest.raises(OutputBusyError, match=rf"pid {holder.pid}\b"),
            own_output(out, Stage.BUILD_BALANCED),
        ):
            pytest.fail("the second writer must not get the folder")
    finally:
        holder.kill()
        holder.wait()
    with own_output(out, Stage.BUILD_BALANCED):  # a killed holder's lock is free again
        assert json.loads((out / HOLDER_FILE).read_text())["pid"] == os.getpid()


def test_a_swap_killed_between_its_renames_is_put_back(tmp_path: Path) -> None:
    target = tmp_path / "T01"
    target.mkdir()
    (target / "sync.json").write_text("old")
    # What a kill between the two renames of atomic_dir leaves: the old folder moved aside.
    os.replace(target, tmp_path / ".T01.walkit-0badcafe.k1ll3d.old")
    with atomic_dir(target) as tmp:
        assert (target / "sync.json").read_text() == "old"  # back before anything else
        (tmp / "sync.json").write_text("new")
    assert (target / "sync.json").read_text() == "new"
    assert sorted(p.name for p in tmp_path.iterdir()) == ["T01"]
