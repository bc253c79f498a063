"""synced/ as DuckDB and polars query it as it stands: key columns, nulls, label names, README."""

from __future__ import annotations

import re
import subprocess
import sys
from pathlib import Path

import numpy as np
import pandas as pd
import pyarrow.parquet as pq
import pytest

from shared_acquisition import Acquisition
from walkit_data import contracts
from walkit_data.sync.readme import README_FILE, TITLE

PER_TRIAL = (
    contracts.FRAMES_FILE,
    contracts.EVENTS_FILE,
    contracts.XSENS_FILE,
    contracts.LABELS_FILE,
    contracts.TRANSITIONS_FILE,
)


@pytest.fixture(scope="module")
def labelled(tiny_labelled: Acquisition) -> Path:
    """The shared tiny acquisition (read-only): raw/, synced/ labelled, reports/."""
    return tiny_labelled.root


def _trials(synced: Path) -> list[Path]:
    return sorted(p for p in synced.glob("S*/T*") if (p / contracts.SYNC_FILE).is_file())


def test_every_per_trial_file_names_its_subject_and_trial(labelled: Path) -> None:
    trials = _trials(labelled / "synced")
    assert len(trials) == 2
    for folder in trials:
        for name in PER_TRIAL:
            table = pd.read_parquet(folder / name)
            assert list(table.columns[:2]) == ["subject", "trial"], name
            assert set(table["subject"]) == {folder.parent.name}, name
            assert set(table["trial"]) == {folder.name}, name


def test_labels_carry_their_names_beside_the_ids(labelled: Path) -> None:
    folder = _trials(labelled / "synced")[0]
    labels = pd.read_parquet(folder / contracts.LABELS_FILE)
    schema = pq.read_schema(folder / contracts.LABELS_FILE)
    for column in ("label", "label_joy", "label_vel", "label_xsens"):
        names = labels[f"{column}_name"]
        assert str(schema.field(f"{column}_name").type).startswith("dictionary")
        known = labels[column] >= 0
        expected = [contracts.CLASS_NAMES[i] for i in labels.loc[known, column]]
        assert names[known].astype(str).tolist() == expected
        assert names[~known].isna().all()  # -1: null, not a name
    transitions = pd.read_parquet(folder / contracts.TRANSITIONS_FILE)
    final = transitions[transitions["stream"] == "final"]
    assert len(final) > 0
    assert final["to_label_name"].astype(str).tolist() == [
        contracts.CLASS_NAMES[i] for i in final["to_label"]
    ]


def test_missing_values_are_nulls_not_nan(labelled: Path) -> None:

    for folder in _trials(labelled / "synced"):
        for name in PER_TRIAL:
            table = pq.read_table(folder / name)
            for column in table.columns:
                if str(column.type) in ("double", "float"):
                    values = column.to_numpy(zero_copy_only=False)
                    assert not np.isnan(values[column.is_valid().to_numpy(False)]).any()


def test_sync_writes_nan_as_null_so_avg_skips_it(tmp_path: Path) -> None:
    import duckdb
    import pyarrow as pa

    from walkit_data.sync import columns
    from walkit_data.sync.pipeline import _write_parquet

    v_odom = np.array([0.5, np.nan, 1.5, np.nan], dtype=np.float64)  # odometry not yet received
    table = pa.table({"frame_index": columns.from_numpy(np.arange(4)), "v_odom": v_odom})
    target = tmp_path / contracts.FRAMES_FILE
    _write_parquet(columns.for_queries(table, "S03", "T07"), target)
    ((subject, trial, nulls, mean),) = duckdb.sql(
        f"SELECT subject, trial, count(*) - count(v_odom), avg(v_odom) FROM '{target}' GROUP BY ALL"
    ).fetchall()
    assert (subject, trial, nulls, mean) == ("S03", "T07", 2, 1.0)
    back = pd.read_parquet(target)
    assert back["v_odom"].isna().tolist() == [False, True, False, True]  # pandas: NaN as before
    assert back["frame_index"].tolist() == [0, 1, 2, 3]


def test_duckdb_groups_frames_by_subject_and_label_without_filenames(labelled: Path) -> None:
    import duckdb

    synced = labelled / "synced"
    rows = duckdb.sql(
        f"""
        SELECT f.subject, l.label_name, count(*) AS frames
        FROM read_parquet('{synced}/*/*/frames.parquet') AS f
        JOIN read_parquet('{synced}/*/*/labels.parquet') AS l USING (subject, trial, frame_index)
        GROUP BY ALL ORDER BY ALL
        """
    ).fetchall()
    expected: dict[tuple[str, str | None], int] = {}
    for folder in _trials(synced):
        labels = pd.read_parquet(folder / contracts.LABELS_FILE)
        for label, count in labels["label"].value_counts().items():
            key = (folder.parent.name, contracts.CLASS_NAMES[label] if label >= 0 else None)
            expected[key] = expected.get(key, 0) + int(count)
    assert {(s, n): c for s, n, c in rows} == expected
    assert {n for _, n, _ in rows} >= {"STOP", "WALK"}


def test_readme_examples_run_verbatim(labelled: Path) -> None:
    text = (labelled / "synced" / README_FILE).read_text()
    assert text.startswith(TITLE)
    blocks = re.findall(r"```python\n(.*?)```", text, flags=re.DOTALL)
    assert len(blocks) == 2 and "import duckdb" in blocks[0] and "import polars" in blocks[1]
    for block in blocks:
        result = subprocess.run(
            [sys.executable, "-c", block],
            cwd=labelled,
            capture_output=True,
            text=True,
            timeout=120,
        )
        assert result.returncode == 0, f"{block}\n{result.stderr}"
        for name in ("STOP", "WALK", "S01"):
            assert name in result.stdout


def test_a_readme_a_person_wrote_is_left_alone(labelled: Path, tmp_path: Path) -> None:
    from walkit_data.sync.readme import write_readme

    own = "# our notes on this acquisition\n"
    (tmp_path / README_FILE).write_text(own)
    assert write_readme(tmp_path) is False
    assert (tmp_path / README_FILE).read_text() == own
