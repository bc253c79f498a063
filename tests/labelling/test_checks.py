"""The QC registry (labelling/checks.py): what it lists is what qc.json, the report and the
thresholds file read; acquisition-wide findings are stated once, not in each trial's verdict."""

from __future__ import annotations

import dataclasses
import json
from pathlib import Path
from typing import Any

import pandas as pd
import pytest

from walkit_data.labelling import checks
from walkit_data.labelling.checks import CHECKS, Check, Scope, TrialEvidence
from walkit_data.labelling.errors import ThresholdsError
from walkit_data.labelling.findings import PASS, WARN, Finding
from walkit_data.labelling.labels import TRANSITION_RULES
from walkit_data.labelling.pipeline import label_qc
from walkit_data.labelling.qc import default_thresholds_path, load_thresholds
from walkit_data.labelling.sources import LabelSource

from .synced_factory import FactorySpec, build_synced_trial

# What sync writes into every trial's sync.json when its clock pooled over the acquisition
# cannot trust the recDate anchors (sync/clock.py `pool_evidence`).
NOT_TRUSTED = (
    "recDate anchors not trusted: median 71.6 ms after the trigger, 32/48 within 5 ms "
    "(the MVN PC's clock is not the walker's)"
)
FOLLOW_LAG = (
    "no trusted recDate anchor: the absolute latency rests on the assumed follow lag of the "
    "pelvis behind the walker (100 ms)"
)
BAD_ANCHOR = "recDate anchor disagrees with the pooled trigger latency; not used"
TRIALS = ("T01", "T02", "T03")


def _pool(trial_dir: Path, notes: list[str], extra: list[str] = []) -> None:  # noqa: B006
    """Give a factory trial the pooled clock's notes (and warnings of its own), as sync does."""
    path = trial_dir / "sync.json"
    sync = json.loads(path.read_text())
    sync["pooled_digest"] = "dc8f17acbd7b9008"
    sync["evidence"]["pooled"] = {
        "latency_ms": 18.8,
        "latency_source": "motion with an assumed follow lag of 100 ms",
        "anchors_trusted": False,
        "notes": notes,
    }
    sync["warnings"] = [*extra, *notes]
    path.write_text(json.dumps(sync, indent=2))


@pytest.fixture(scope="module")
def pooled(tmp_path_factory: pytest.TempPathFactory) -> dict[str, Any]:
    """Three clean trials sharing the acquisition's two notes; T02 also has a bad anchor."""
    root = tmp_path_factory.mktemp("acq")
    synced = root / "synced"
    for i, trial in enumerate(TRIALS):
        build_synced_trial(synced, "S01", trial, FactorySpec(seed=11 + i, speed_mps=0.7))
        _pool(synced / "S01" / trial, [NOT_TRUSTED, FOLLOW_LAG], [BAD_ANCHOR] if i == 1 else [])
    summary = label_qc(synced, root / "report", show_progress=False, thumbnails=False)
    assert summary.errors == []
    qc = json.loads((root / "report" / "qc.json").read_text())
    return {"root": root, "summary": summary, "qc": qc}


def _by_trial(qc: dict[str, Any]) -> dict[str, dict[str, dict[str, Any]]]:
    return {t["trial"]: {f["check"]: f for f in t["findings"]} for t in qc["trials"]}


def test_registry_names_are_qc_json_checks(pooled: dict[str, Any]) -> None:
    qc = pooled["qc"]
    assert [c["name"] for c in qc["checks"]] == [c.name for c in CHECKS]
    trial_checks = [c.name for c in CHECKS if c.scope == Scope.TRIAL]
    for findings in _by_trial(qc).values():
        assert list(findings) == trial_checks  # every trial check, in the registry's order
    assert [f["check"] for f in qc["acquisition"]["findings"]] == ["pooled_clock"]


def test_acquisition_findings_stated_once_not_in_trial_verdicts(pooled: dict[str, Any]) -> None:
    qc = pooled["qc"]
    acq = qc["acquisition"]
    assert acq["verdict"] == WARN
    (finding,) = acq["findings"]
    assert [n["note"] for n in finding["measurements"]["notes"]] == [NOT_TRUSTED, FOLLOW_LAG]
    assert all(
        n["trials"] == 3 and n["only_trials"] == [] for n in finding["measurements"]["notes"]
    )
    by_trial = _by_trial(qc)
    for trial in ("T01", "T03"):
        sync = by_trial[trial]["sync_warnings"]
        assert sync["verdict"] == PASS
        assert sync["measurements"]["warnings"] == []
        assert sync["measurements"]["acquisition_warnings"] == [NOT_TRUSTED, FOLLOW_LAG]
    # Clean trials: the acquisition's WARN no longer makes them WARN; T02 WARNs for itself.
    assert {t["trial"]: t["verdict"] for t in qc["trials"]} == {
        "T01": PASS,
        "T02": WARN,
        "T03": PASS,
    }
    assert qc["verdicts"] == {PASS: 2, WARN: 1}
    report = pooled["root"] / "report"
    index = (report / "index.html").read_text()
    summary = (report / "summary.md").read_text()
    # Once at the top of each, above the trials (the HTML escapes the apostrophe).
    assert summary.count(NOT_TRUSTED) == 1 and summary.count(FOLLOW_LAG) == 1
    assert summary.index(FOLLOW_LAG) < summary.index("| trial | verdict | check | message |")
    assert index.count(FOLLOW_LAG) == 2  # the message list and the measurements
    assert index.index('id="acquisition"') < index.index('id="trials"')
    assert FOLLOW_LAG not in (report / "trials" / "S01_T01.html").read_text().split("<pre>")[0]
    assert pooled["summary"].acquisition_verdict == WARN
    assert pooled["summary"].exit_code("warn") == 1  # the acquisition's WARN still counts


def test_trial_specific_anchor_problem_still_flags_that_trial(pooled: dict[str, Any]) -> None:
    qc = pooled["qc"]
    sync = _by_trial(qc)["T02"]["sync_warnings"]
    assert sync["verdict"] == WARN
    assert sync["measurements"]["warnings"] == [BAD_ANCHOR]
    flags = [c for c, f in _by_trial(qc)["T02"].items() if f["verdict"] != PASS]
    assert flags == ["sync_warnings"]  # the trial's own anchor, and only that
    assert (
        "| S01/T02 | WARN | sync_warnings |"
        in (pooled["root"] / "report" / "summary.md").read_text()
    )


def test_a_note_only_some_trials_carry_names_them(tmp_path: Path) -> None:
    synced = tmp_path / "synced"
    for i, trial in enumerate(("T01", "T02")):
        build_synced_trial(synced, "S01", trial, FactorySpec(seed=21 + i))
        _pool(synced / "S01" / trial, [FOLLOW_LAG] if i == 0 else [FOLLOW_LAG, NOT_TRUSTED])
    label_qc(synced, tmp_path / "report", show_progress=False, thumbnails=False)
    qc = json.loads((tmp_path / "report" / "qc.json").read_text())
    notes = {n["note"]: n for n in qc["acquisition"]["findings"][0]["measurements"]["notes"]}
    assert notes[FOLLOW_LAG]["only_trials"] == []
    assert notes[NOT_TRUSTED]["trials"] == 1 and notes[NOT_TRUSTED]["only_trials"] == ["S01/T02"]


def test_without_a_pooled_clock_there_is_no_acquisition_finding(tmp_path: Path) -> None:
    synced = tmp_path / "synced"
    build_synced_trial(synced, "S01", "T01", FactorySpec(seed=31))
    path = synced / "S01" / "T01" / "sync.json"
    sync = json.loads(path.read_text())
    sync["warnings"] = [FOLLOW_LAG]  # an older sync: no pooled section, so it is the trial's
    path.write_text(json.dumps(sync))
    summary = label_qc(synced, tmp_path / "report", show_progress=False, thumbnails=False)
    qc = json.loads((tmp_path / "report" / "qc.json").read_text())
    assert qc["acquisition"] == {"verdict": PASS, "findings": []}
    assert _by_trial(qc)["T01"]["sync_warnings"]["verdict"] == WARN
    assert summary.acquisition == []


def _stop_before_s(ev: TrialEvidence) -> list[Finding]:
    """An example check added at run time: how long the trial stands before walking."""
    t0 = int(ev.trial.frames["t_ns"].iloc[0])
    seconds = (ev.labels.estimates[0].final_ns - t0) / 1e9
    return [Finding("stop_before_s", PASS, f"{seconds:.1f} s", {"seconds": seconds})]


def test_a_check_added_to_the_registry_appears_in_qc_json(
    tmp_path: Path, monkeypatch: pytest.MonkeyPatch
) -> None:
    monkeypatch.setattr(
        checks, "CHECKS", (*CHECKS, Check("stop_before_s", Scope.TRIAL, _stop_before_s))
    )
    synced = tmp_path / "synced"
    build_synced_trial(synced, "S01", "T01", FactorySpec(seed=41))
    label_qc(synced, tmp_path / "report", show_progress=False, thumbnails=False)
    qc = json.loads((tmp_path / "report" / "qc.json").read_text())
    assert qc["checks"][-1] == {"name": "stop_before_s", "scope": "trial", "thresholds": []}
    finding = _by_trial(qc)["T01"]["stop_before_s"]
    assert 5.0 < finding["measurements"]["seconds"] < 15.0  # the factory walks off after 10 s
    assert "| stop_before_s | 1 | 0 | 0 |" in (tmp_path / "report" / "summary.md").read_text()


@pytest.mark.parametrize(
    ("text", "message"),
    [
        ("[joy_presses]\nwarn = 1\n", r"\[joy_presses\] is a check, not a thresholds table: its "
         r"thresholds are \[missing_presses\], \[extra_presses\], \[early_presses\]"),
        ("[label_order]\nwarn = 1\n", r"\[label_order\] is a check, not a thresholds table: it "
         "has no thresholds"),
        ("[pooled_clock_note]\nwarn = 1\n", "unknown key 'pooled_clock_note' in the QC "
         "thresholds \\(did you mean 'pooled_clock_notes'\\?\\)"),
    ],
)  # fmt: skip
def test_unknown_check_in_thresholds_is_a_clear_error(
    tmp_path: Path, text: str, message: str
) -> None:
    f = tmp_path / "mine.toml"
    f.write_text(text)
    with pytest.raises(ThresholdsError, match=message) as info:
        load_thresholds(f)
    assert str(f) in str(info.value) and "\n" not in str(info.value)


def test_thresholds_tables_are_the_registry_s(monkeypatch: pytest.MonkeyPatch) -> None:
    import tomllib

    shipped = tomllib.loads(default_thresholds_path().read_text())
    tables = [k for k, v in shipped.items() if isinstance(v, dict)]
    assert sorted(t for t in tables if t not in ("durations", "balance")) == sorted(
        checks.limit_names()
    )
    extra = Check("new_check", Scope.TRIAL, _stop_before_s, ("new_limit",))
    monkeypatch.setattr(checks, "CHECKS", (*CHECKS, extra))
    with pytest.raises(ThresholdsError, match=r"no \[new_limit\] table for the check new_check"):
        load_thresholds()


def test_label_sources_are_the_strings_the_files_carry(pooled: dict[str, Any]) -> None:
    synced = pooled["root"] / "synced"
    origins = set()
    for trial in TRIALS:
        tr = pd.read_parquet(synced / "S01" / trial / "transitions.parquet")
        origins |= set(tr["origin"].astype(str))
    assert origins <= {s.value for s in LabelSource}
    assert {"xsens", "vel", "joy"} <= origins
    assert [name for name, _ in TRANSITION_RULES] == [
        "xsens", "heading-rate", "joy-vel", "window-middle",
    ]  # fmt: skip


def test_evidence_is_frozen() -> None:
    assert dataclasses.is_dataclass(TrialEvidence)
    assert TrialEvidence.__dataclass_params__.frozen  # type: ignore[attr-defined]


def test_the_console_states_the_acquisition_finding_once(pooled: dict[str, Any]) -> None:
    from typer.testing import CliRunner

    from walkit_data.cli import app

    root = pooled["root"]
    done = CliRunner().invoke(
        app, ["label-qc", str(root / "synced"), "--out", str(root / "report"), "-q"]
    )
    lines = done.output.splitlines()
    acquisition = [line for line in lines if line.startswith("acquisition ")]
    assert len(acquisition) == 1 and acquisition[0].startswith("acquisition WARN pooled_clock: ")
    # The acquisition's WARN is not on the trials (the console wraps the counts line).
    assert "PASS 2, WARN 1, FAIL 0" in " ".join(done.output.split())
