"""QC thresholds and verdicts: the TOML file, its overrides and its errors."""

from __future__ import annotations

from pathlib import Path

import pytest

from walkit_data.labelling import ThresholdsError
from walkit_data.labelling.qc import FAIL, PASS, WARN, judge, load_thresholds, worst

from .synced_factory import FactorySpec, build_synced_trial


def test_judge_and_worst() -> None:
    assert [judge(x, (1.0, 3.0)) for x in (0.5, 1.0, 2.0, 3.0, 3.5, None)] == [
        PASS,
        PASS,
        WARN,
        WARN,
        FAIL,
        PASS,
    ]
    assert worst([PASS, FAIL, WARN]) == FAIL and worst([]) == PASS


def test_shipped_thresholds_and_partial_override(tmp_path: Path) -> None:
    base = load_thresholds()
    assert base.limits["joy_xsens_ms"] == (700.0, 1500.0)
    assert base.durations["turn"] == (1.5, 20.0)
    f = tmp_path / "mine.toml"
    f.write_text("[joy_xsens_ms]\nfail = 2000\n[durations]\nturn = [2.0, 10.0]\n")
    mine = load_thresholds(f)
    assert mine.limits["joy_xsens_ms"] == (700.0, 2000.0)  # warn kept from the defaults
    assert mine.durations["turn"] == (2.0, 10.0)
    assert mine.limits["vel_xsens_ms"] == base.limits["vel_xsens_ms"]


@pytest.mark.parametrize(
    ("text", "message"),
    [
        ("[no_such_check]\nwarn = 1\n", "unknown key 'no_such_check' in the QC thresholds"),
        ('[joy_xsens_ms]\nwarn = "high"\n', "must be numbers"),
        ("[joy_xsens_ms]\nwarn = 9\nfail = 1\n", "fail must not be below warn"),
        ("[durations]\nturn = [1]\n", "must be \\[min, max\\]"),
        ("[joy_xsens_ms\n", "invalid TOML"),
        # nan compares false with everything: such a limit would pass every trial in silence
        ("[joy_xsens_ms]\nwarn = nan\n", "must be numbers"),
        ("[missing_values_pct]\nfail = nan\n", "must be numbers"),
        ("[durations]\nturn = [1, nan]\n", "must be \\[min, max\\]"),
        ("[balance]\nmargin_frames = inf\n", "margin_frames must be a finite number"),
    ],
)
def test_bad_thresholds_name_the_file_and_entry(tmp_path: Path, text: str, message: str) -> None:
    f = tmp_path / "bad.toml"
    f.write_text(text)
    with pytest.raises(ThresholdsError, match=message) as info:
        load_thresholds(f)
    assert str(f) in str(info.value) and "\n" not in str(info.value)


def test_sync_facts_become_findings(tmp_path: Path) -> None:
    import json

    import pandas as pd

    from walkit_data.labelling import label_synced, read_synced_trial
    from walkit_data.labelling.qc import check_trial

    build_synced_trial(tmp_path, "S01", "T01", FactorySpec(dropped_frames=(40, 41, 42, 90)))
    trial_dir = tmp_path / "S01" / "T01"
    events = pd.read_parquet(trial_dir / "events.parquet")
    events[~((events["source"] == "trigger") & (events["kind"] == "stop"))].to_parquet(
        trial_dir / "events.parquet"
    )
    sync = json.loads((trial_dir / "sync.json").read_text())
    sync["xsens"] = {"frames": 100, "truncated": True}
    sync["uncertainty"] = {"start_sd_ms": 7.5}
    (trial_dir / "sync.json").write_text(json.dumps(sync))
    trial = read_synced_trial(trial_dir)
    findings = {f.check: f for f in check_trial(trial, label_synced(trial), load_thresholds())}
    assert findings["dropped_frames"].measurements["dropped"] == 4
    assert findings["dropped_frames"].measurements["longest_gap"] == 3
    assert findings["triggers"].verdict == WARN
    assert findings["triggers"].measurements["missing"] == ["stop"]
    assert findings["truncated_inputs"].measurements["truncated"] == ["xsens"]
    assert findings["clock_fit"].verdict == FAIL  # 7.5 ms > 5 ms
    assert findings["label_order"].verdict == PASS
    assert findings["depth_corruption"].measurements["corrupt_pct"] is None
