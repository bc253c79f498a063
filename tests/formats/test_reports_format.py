"""reports/qc.json as records (walkit_data.formats.reports): one load, one dump."""

from __future__ import annotations

import hashlib
import json
from pathlib import Path

import pytest

from walkit_data.formats import reports
from walkit_data.formats.reports import (
    AcquisitionFindings,
    QcCheck,
    QcFinding,
    QcOptions,
    QcReport,
    QcTrial,
)


def _trial(trial: str, state: str | None) -> QcTrial:
    return QcTrial(
        subject="S01",
        trial=trial,
        circuit="left-tight",
        direction="left",
        speed_mps=0.7,
        verdict="WARN",
        page=f"trials/S01_{trial}.html",
        transitions=({"index": 0, "name": "walk start", "t_lo_ms": -24.2},),
        findings=(QcFinding("sync_warnings", "WARN", "1 warning(s)", {"warnings": ["w"]}),),
        review={"status": None} if state is None else {"status": "accepted", "state": state},
        state=state,
    )


def _report() -> QcReport:
    return QcReport(
        schema_version=1,
        synced="/data/synced",
        thresholds="default",
        threshold_values={"limits": {"sync_warnings": {"warn": 0, "fail": 5}}},
        parameters={"debounce_s": 0.1},
        options=QcOptions(fail_on="fail", thumbnails=True),
        checks=(
            QcCheck("label_order", "trial", ()),
            QcCheck("pooled_clock", "acquisition", ("x",)),
        ),
        verdicts={"WARN": 2},
        acquisition=AcquisitionFindings("PASS", ()),
        trials=(_trial("T01", None), _trial("T02", "REVIEWED")),
    )


def test_dump_writes_label_qcs_bytes_and_load_reads_them_back(tmp_path: Path) -> None:
    report = _report()
    path = reports.dump(report, tmp_path)
    text = path.read_text()
    assert text == json.dumps(report.to_json(), indent=2) + "\n"
    data = json.loads(text)
    assert list(data) == [
        "schema_version", "synced", "thresholds", "threshold_values", "parameters", "options",
        "checks", "verdicts", "acquisition", "trials",
    ]  # fmt: skip
    assert "state" not in data["trials"][0] and data["trials"][1]["state"] == "REVIEWED"
    loaded, digest = reports.load_with_digest(tmp_path)
    assert loaded == report and reports.load(tmp_path) == report
    assert digest == hashlib.sha256(path.read_bytes()).hexdigest()
    assert loaded.by_trial()["S01/T02"].page == "trials/S01_T02.html"


@pytest.mark.parametrize(
    ("text", "reason"),
    [
        ("{}", "trials: missing: not label-qc's report"),
        ('{"trials": [{"subject": "S01"}]}', "trials[0].trial: missing"),
        ('{"trials": [{"subject": "S01", "trial": "T01", "findings": [{"check": 1}]}]}',
         "trials[0].findings[0].check: expected a string, got 1"),
        ("[]", "not a JSON object"),
    ],
)  # fmt: skip
def test_a_file_that_is_not_label_qcs_report_is_refused_naming_it(
    tmp_path: Path, text: str, reason: str
) -> None:
    (tmp_path / "qc.json").write_text(text)
    with pytest.raises(reports.FormatError) as error:
        reports.load(tmp_path)
    assert error.value.one_line() == f"{tmp_path / 'qc.json'}: {reason}"


def test_a_missing_report_names_label_qc(tmp_path: Path) -> None:
    with pytest.raises(reports.FormatError, match=r"missing \(run `walkit-data label-qc`\)"):
        reports.load(tmp_path)
