"""bench/hub.py on small built datasets: what it reports agrees with the files themselves."""

from __future__ import annotations

import dataclasses
import json
import os
import re
import subprocess
import sys
from pathlib import Path

import pyarrow.parquet as pq
import pytest

from walkit_data.contracts import CLASS_NAMES
from walkit_data.dataset.build import build_balanced

from .conftest import SMALL

ROOT = Path(__file__).resolve().parents[2]
CONFIG_SHARD = re.compile(
    r"^(transitions|untrimmed)/(train|validation|test)-\d{5}-of-\d{5}\.parquet$"
)
BENCH = ROOT / "bench" / "hub.py"


@pytest.fixture(scope="module")
def embedded(small_synced: Path, tmp_path_factory: pytest.TempPathFactory) -> Path:
    out = tmp_path_factory.mktemp("embedded") / "dataset"
    options = dataclasses.replace(SMALL, embed_images=True)
    build_balanced(small_synced, out, options=options, jobs=2, show_progress=False)
    return out


def _run_bench(datasets: list[Path], tmp_path: Path) -> dict:
    report = tmp_path / "hub.json"
    env = {
        **os.environ,
        "PYTHONPATH": os.pathsep.join([str(ROOT / "src"), os.environ.get("PYTHONPATH", "")]),
    }
    argv = [
        str(BENCH),
        *map(str, datasets),
        "--out",
        str(report),
        "--cache",
        str(tmp_path / "cache"),
    ]
    result = subprocess.run(
        [sys.executable, *argv],
        env=env,
        capture_output=True,
        text=True,
        timeout=600,
    )
    assert result.returncode == 0, result.stdout + result.stderr
    assert "checks: all pass" in result.stdout
    assert not list((tmp_path / "cache").iterdir())  # the fresh HF caches are removed
    return json.loads(report.read_text())


def _parquet_rows(root: Path) -> dict[str, int]:
    rows: dict[str, int] = {}
    for path in (root / "data").glob("*.parquet"):
        split = path.name.split("-", 1)[0]
        rows[split] = rows.get(split, 0) + pq.read_metadata(path).num_rows
    return rows


def _check_consistent(result: dict, root: Path) -> None:
    rows = _parquet_rows(root)
    assert {name: part["rows"] for name, part in result["splits"].items()} == rows
    assert {s: n for s, n in result["parquet_rows"].items() if n} == rows
    assert sum(shard["rows"] for shard in result["shards"]) == sum(rows.values())
    for part in result["splits"].values():
        assert part["label_names"] == list(CLASS_NAMES)
    files = [p for p in root.rglob("*") if p.is_file()]
    assert result["files"]["all"]["files"] == len(files)
    assert result["files"]["all"]["bytes"] == sum(p.stat().st_size for p in files)
    assert result["files"]["png"]["files"] == sum(p.suffix == ".png" for p in files)
    assert result["files"]["shards"]["files"] == len(result["shards"])
    assert result["files"]["shards"]["bytes"] == sum(s["bytes"] for s in result["shards"])
    assert result["cold_s"] > 0 and result["warm_s"] > 0
    assert all(result["checks"].values())


def test_bench_reports_the_rows_files_and_shards_of_each_dataset(built, embedded, tmp_path):
    _, plain, summary = built
    report = _run_bench([plain, embedded], tmp_path)
    by_path = {Path(r["dataset"]): r for r in report["datasets"]}
    plain_result, embedded_result = by_path[plain.resolve()], by_path[embedded.resolve()]
    _check_consistent(plain_result, plain)
    _check_consistent(embedded_result, embedded)
    assert plain_result["splits"]["train"]["rows"] == summary.splits["train"]["frames"]
    assert not plain_result["embedded_images"] and embedded_result["embedded_images"]
    assert plain_result["splits"]["train"]["image_columns"] == []
    for part in embedded_result["splits"].values():
        assert sorted(part["image_columns"]) == ["depth", "mask", "rgb"]
        assert set(part["decoded_first_row"]) == {"depth", "mask", "rgb"}
    # The same frames either way; the embedded shards carry the PNG bytes.
    assert embedded_result["parquet_rows"] == plain_result["parquet_rows"]
    assert embedded_result["files"]["shards"]["bytes"] > plain_result["files"]["shards"]["bytes"]
    assert plain_result["configs"]["untrimmed"]["rows"]["test"] == summary.untrimmed_frames
    # Per config its files; push: the whole folder without --embed-images, a few files with it.
    assert set(plain_result["configs"]) == {"balanced", "transitions", "untrimmed"}
    for name in ("transitions", "untrimmed"):
        assert all(
            f["name"].endswith("/frames.parquet") for f in plain_result["config_files"][name]
        )
        assert all(CONFIG_SHARD.match(f["name"]) for f in embedded_result["config_files"][name])
        assert embedded_result["configs"][name]["rows"] == plain_result["configs"][name]["rows"]
    files = [p for p in plain.rglob("*") if p.is_file() and not p.name.startswith(".walkit-data")]
    assert plain_result["push"]["files"] == len(files)
    pushed = embedded_result["push"]
    assert pushed["png"] == 1  # meta/counts.png
    shards = sum(len(embedded_result["config_files"][name]) for name in embedded_result["configs"])
    assert pushed["files"] == shards + 4  # README.md, meta/info.json, sequences, counts.png
