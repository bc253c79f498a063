"""synced/index.parquet's reader: the one trial list of label-qc and build-balanced."""

from __future__ import annotations

import json
from pathlib import Path

import pandas as pd
import pytest

from walkit_data.errors import InputMissingError
from walkit_data.sync.errors import SyncError
from walkit_data.sync.index import read_synced_index


def _trial(synced: Path, subject: str, trial: str) -> None:
    folder = synced / subject / trial
    folder.mkdir(parents=True)
    schedule = {"circuit": "left-wide", "direction": "left", "speed_mps": 0.7}
    (folder / "sync.json").write_text(json.dumps({"schedule": schedule}))


def _index(synced: Path, rows: list[dict[str, object]]) -> None:
    pd.DataFrame(rows).to_parquet(synced / "index.parquet", index=False)


def _row(trial: str, status: str = "ok", reasons: str = "") -> dict[str, object]:
    return {"subject": "S01", "trial": trial, "circuit": "right-wide", "direction": "right",
            "speed_mps": 0.5, "status": status, "reasons": reasons}  # fmt: skip


def test_listed_trials_carry_status_schedule_and_what_is_missing(tmp_path: Path) -> None:
    _trial(tmp_path, "S01", "T01")
    _trial(tmp_path, "S01", "T10")
    (tmp_path / "S01/T10/sync.json").unlink()
    _trial(tmp_path, "S01", ".T02.x.tmp")  # not listed: not a trial
    _index(tmp_path, [_row("T10"), _row("T03", "failed", "bag truncated"), _row("T02"),
                      _row("T01"), _row("T04", "skipped", "no raw trial folder")])  # fmt: skip
    listed = read_synced_index(tmp_path)
    assert [(t.name, t.status) for t in listed] == [
        ("S01/T01", "ok"), ("S01/T02", "ok"), ("S01/T03", "failed"),
        ("S01/T04", "skipped"), ("S01/T10", "ok"),
    ]  # fmt: skip
    problems = {t.trial: t.problem() for t in listed}
    assert problems["T01"] is None and problems["T03"] is None and problems["T04"] is None
    assert (
        problems["T02"] == f"{tmp_path / 'S01/T02'}: trial folder missing (listed in index.parquet)"
    )
    assert problems["T10"] == f"{tmp_path / 'S01/T10/sync.json'}: missing"
    first = listed[0]
    assert (first.circuit, first.direction, first.speed_mps) == ("right-wide", "right", 0.5)
    assert listed[2].reasons == "bag truncated"


@pytest.mark.parametrize(
    ("rows", "message"),
    [
        ([_row("T01"), _row("T01")], "row 1: S01/T01 listed twice"),
        ([_row(".T04.old")], "row 0: not a trial name"),
        ([_row("T01", "done")], "unknown status 'done'"),
        ([{"subject": "S01", "trial": "T01"}], "lacks column"),
    ],
)
def test_a_malformed_index_is_refused_naming_the_row(
    tmp_path: Path, rows: list[dict[str, object]], message: str
) -> None:
    _index(tmp_path, rows)
    with pytest.raises(SyncError, match=message) as error:
        read_synced_index(tmp_path)
    assert str(tmp_path / "index.parquet") in str(error.value)


def test_a_corrupt_index_is_an_error_not_an_empty_list(tmp_path: Path) -> None:
    (tmp_path / "index.parquet").write_bytes(b"PAR1 half written")
    with pytest.raises(SyncError, match=r"index\.parquet: unreadable Parquet"):
        read_synced_index(tmp_path)


def test_without_an_index_only_s_t_folders_count(tmp_path: Path) -> None:
    for subject, trial in [("S01", "T01"), ("S01", ".T04.old"), ("S01", "T02.x.tmp"),
                           ("S02", "T01"), (".S03", "T01"), ("notes", "T01")]:  # fmt: skip
        _trial(tmp_path, subject, trial)
    listed = read_synced_index(tmp_path)
    assert [t.name for t in listed] == ["S01/T01", "S02/T01"]
    assert listed[0].direction == "left" and listed[0].status == "ok"


def test_a_missing_synced_folder_names_sync(tmp_path: Path) -> None:
    with pytest.raises(InputMissingError, match="run `walkit-data sync`"):
        read_synced_index(tmp_path / "nope")
