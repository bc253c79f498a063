"""label-qc on factory trials: outputs, rerun, exit codes, isolation, and the HTML in Chromium."""

from __future__ import annotations

import json
from pathlib import Path

import pandas as pd
import pytest
from typer.testing import CliRunner

from walkit_data.cli import app
from walkit_data.errors import InputMissingError
from walkit_data.labelling.pipeline import label_qc

from .browser import console_errors, headless_chrome
from .synced_factory import FactorySpec, build_synced_trial

SPECS = {
    ("S01", "T01"): FactorySpec(direction="right", speed_mps=0.5, seed=1),
    ("S01", "T02"): FactorySpec(direction="left", speed_mps=1.0, seed=2, joy_faults={2: "missed"}),
    ("S02", "T01"): FactorySpec(direction="left", speed_mps=0.7, seed=3, dropout=(-0.5, 1.5)),
    ("S02", "T02"): FactorySpec(direction="right", speed_mps=0.7, seed=4, dropped_frames=(50, 51)),
}


@pytest.fixture(scope="module")
def synced(tmp_path_factory: pytest.TempPathFactory) -> Path:
    root = tmp_path_factory.mktemp("synced")
    for (subject, trial), spec in SPECS.items():
        build_synced_trial(root, subject, trial, spec)
    return root


@pytest.fixture(scope="module")
def report(synced: Path, tmp_path_factory: pytest.TempPathFactory) -> Path:
    out = tmp_path_factory.mktemp("reports")
    summary = label_qc(synced, out, jobs=1, show_progress=False)
    assert summary.trials == 4 and summary.errors == []
    return out


def _findings(report: Path) -> dict[str, dict[str, dict[str, object]]]:
    data = json.loads((report / "qc.json").read_text())
    assert data["schema_version"] == 1
    return {
        f"{t['subject']}/{t['trial']}": {f["check"]: f for f in t["findings"]}
        for t in data["trials"]
    }


def test_outputs_written_per_trial_and_report(synced: Path, report: Path) -> None:
    for subject, trial in SPECS:
        labels = pd.read_parquet(synced / subject / trial / "labels.parquet")
        assert labels["label"].isin([0, 1, 2, 3]).all()
        tr = pd.read_parquet(synced / subject / trial / "transitions.parquet")
        assert set(tr["stream"]) == {"joy", "vel", "xsens", "final"}
        assert (report / "trials" / f"{subject}_{trial}.html").is_file()
        assert (report / "trials" / f"{subject}_{trial}.png").stat().st_size > 10_000
    assert (
        "| S01/T02 | WARN | joy_presses | missing press at turn end |"
        in (report / "summary.md").read_text()
    )


def test_findings_name_the_injected_problems(report: Path) -> None:
    f = _findings(report)
    assert f["S01/T02"]["joy_presses"]["verdict"] == "WARN"
    assert f["S01/T02"]["joy_presses"]["measurements"]["missing"] == ["turn end"]
    drop = f["S02/T01"]["xsens_dropouts"]
    assert drop["verdict"] == "WARN"
    assert drop["measurements"]["transitions_unusable"] == ["turn start"]
    assert f["S02/T01"]["transition_sources"]["measurements"]["origins"]["turn start"] == (
        "kinematics"
    )
    assert f["S02/T02"]["dropped_frames"]["measurements"]["dropped"] == 2
    assert f["S01/T01"]["dropped_frames"]["verdict"] == "PASS"
    balance = f["S01/T01"]["class_balance"]["measurements"]
    assert set(balance["frames_per_class"]) == {"STOP", "WALK", "TR"}


def test_rerun_reuses_unchanged_trials_and_force_redoes(synced: Path, report: Path) -> None:
    again = label_qc(synced, report, show_progress=False)
    assert again.reused == 4
    build_synced_trial(synced, "S01", "T01", SPECS[("S01", "T01")])  # rewritten: new mtimes
    third = label_qc(synced, report, show_progress=False)
    assert third.reused == 3
    forced = label_qc(synced, report, show_progress=False, force=True)
    assert forced.reused == 0


def test_broken_trial_costs_only_itself(tmp_path: Path) -> None:
    synced = tmp_path / "synced"  # the report may not lie inside its input
    build_synced_trial(synced, "S01", "T01", FactorySpec(seed=5))
    build_synced_trial(synced, "S01", "T02", FactorySpec(seed=6))
    (synced / "S01" / "T02" / "events.parquet").write_bytes(b"not parquet")
    summary = label_qc(synced, tmp_path / "reports", show_progress=False)
    assert summary.trials == 2
    assert len(summary.errors) == 1 and "S01/T02" in summary.errors[0]
    assert "events.parquet" in summary.errors[0]
    assert (synced / "S01" / "T01" / "labels.parquet").is_file()
    assert summary.verdicts.get("FAIL") == 1
    assert summary.exit_code("fail") == 1


def test_exit_codes_follow_fail_on(synced: Path, report: Path, tmp_path: Path) -> None:
    runner = CliRunner()
    warn = runner.invoke(app, ["label-qc", str(synced), "--out", str(report), "--fail-on", "warn"])
    assert warn.exit_code == 1, warn.output
    fail = runner.invoke(app, ["label-qc", str(synced), "--out", str(report), "--fail-on", "fail"])
    assert fail.exit_code == 0, fail.output
    lenient = tmp_path / "lenient.toml"
    lenient.write_text("[missing_presses]\nwarn = 5\nfail = 9\n")
    res = runner.invoke(
        app, ["label-qc", str(synced), "--out", str(tmp_path / "r"), "--thresholds", str(lenient)]
    )
    assert res.exit_code == 0, res.output
    data = json.loads((tmp_path / "r" / "qc.json").read_text())
    s01t02 = next(t for t in data["trials"] if t["trial"] == "T02" and t["subject"] == "S01")
    assert {f["check"]: f["verdict"] for f in s01t02["findings"]}["joy_presses"] == "PASS"


def test_missing_synced_says_run_sync(tmp_path: Path) -> None:
    with pytest.raises(InputMissingError, match="run `walkit-data sync`"):
        label_qc(tmp_path / "nope", tmp_path / "reports", show_progress=False)


def test_report_pages_load_in_headless_chromium(report: Path) -> None:
    with headless_chrome() as driver:
        driver.get((report / "index.html").resolve().as_uri())
        rows = driver.find_elements("css selector", "#trials tbody tr")
        assert sorted(
            r.get_attribute("data-subject")
            + "/"
            + r.find_element("css selector", "td a").text.split("/")[1]
            for r in rows
        ) == sorted(f"{s}/{t}" for s, t in SPECS)
        assert console_errors(driver) == []
        # filter by subject, then sort by a numeric column
        driver.execute_script(
            "var s=document.querySelector('select[data-filter=subject]');"
            "s.value='S02'; s.dispatchEvent(new Event('change'));"
        )
        shown = [r for r in rows if r.is_displayed()]
        assert {r.get_attribute("data-subject") for r in shown} == {"S02"}
        assert driver.find_element("id", "shown").text == "2 of 4 trials"
        header = driver.find_elements("css selector", "#trials thead th")[8]  # dropouts (s)
        header.click()
        assert "sorted-asc" in header.get_attribute("class")
        link = driver.find_element("css selector", "#trials tbody tr td a").get_attribute("href")
        driver.get(link)
        assert driver.find_element("css selector", "h1").text.startswith(("S01/", "S02/"))
        img = driver.find_element("css selector", "img[alt^=timeline]")
        assert driver.execute_script("return arguments[0].naturalWidth", img) > 500
        assert console_errors(driver) == []
