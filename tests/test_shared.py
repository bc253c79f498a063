"""Shared mechanisms: atomic writes leave nothing half-written; run_all isolates failures."""

from __future__ import annotations

import json
from pathlib import Path

import pandas as pd
import pytest

from walkit_data.atomic import atomic_dir, atomic_path, write_json, write_parquet
from walkit_data.errors import WalkitError
from walkit_data.parallel import run_all


def test_atomic_path_keeps_old_file_when_writer_fails(tmp_path: Path) -> None:
    target = tmp_path / "out.txt"
    target.write_text("old")
    with pytest.raises(RuntimeError), atomic_path(target) as tmp:
        tmp.write_text("half")
        raise RuntimeError("interrupted")
    assert target.read_text() == "old"
    assert sorted(p.name for p in tmp_path.iterdir()) == ["out.txt"]


def test_atomic_dir_replaces_whole_folder_or_nothing(tmp_path: Path) -> None:
    target = tmp_path / "trial"
    with atomic_dir(target) as tmp:
        (tmp / "a.txt").write_text("1")
    with pytest.raises(ValueError), atomic_dir(target) as tmp:
        (tmp / "b.txt").write_text("2")
        raise ValueError("broken trial")
    assert sorted(p.name for p in target.iterdir()) == ["a.txt"]
    assert sorted(p.name for p in tmp_path.iterdir()) == ["trial"]
    with atomic_dir(target) as tmp:
        (tmp / "c.txt").write_text("3")
    assert sorted(p.name for p in target.iterdir()) == ["c.txt"]


def test_write_json_requires_schema_version(tmp_path: Path) -> None:
    with pytest.raises(ValueError, match="schema_version"):
        write_json(tmp_path / "x.json", {"a": 1})
    write_json(tmp_path / "x.json", {"schema_version": 1, "n": pd.Series([1, 2]).to_numpy()})
    assert json.loads((tmp_path / "x.json").read_text()) == {"schema_version": 1, "n": [1, 2]}


def test_write_parquet_round_trip(tmp_path: Path) -> None:
    frame = pd.DataFrame({"t_ns": [1, 2], "label": [0, 1]})
    write_parquet(tmp_path / "f.parquet", frame)
    pd.testing.assert_frame_equal(pd.read_parquet(tmp_path / "f.parquet"), frame)


def _square_or_fail(value: int) -> int:
    if value == 3:
        raise WalkitError("broken input", path="raw/S01/T03/walker.bag", trial="S01/T03")
    if value == 4:
        raise KeyError("surprise")
    return value * value


@pytest.mark.parametrize("jobs", [1, 2])
def test_run_all_isolates_failures_and_keeps_order(jobs: int) -> None:
    outcomes = run_all(_square_or_fail, [1, 2, 3, 4, 5], jobs=jobs, show_progress=False)
    assert [o.item for o in outcomes] == [1, 2, 3, 4, 5]
    assert [o.value for o in outcomes if o.ok] == [1, 4, 25]
    assert outcomes[2].error == "S01/T03: raw/S01/T03/walker.bag: broken input"
    assert outcomes[3].error is not None and outcomes[3].error.startswith("KeyError")
    assert outcomes[3].traceback is not None and "surprise" in outcomes[3].traceback


def test_atomic_outputs_get_umask_permissions(tmp_path: Path) -> None:
    import os

    old = os.umask(0o022)
    try:
        write_json(tmp_path / "a.json", {"schema_version": 1})
        with atomic_dir(tmp_path / "d") as tmp:
            (tmp / "x").write_text("1")
    finally:
        os.umask(old)
    assert (tmp_path / "a.json").stat().st_mode & 0o777 == 0o644
    assert (tmp_path / "d").stat().st_mode & 0o777 == 0o755
