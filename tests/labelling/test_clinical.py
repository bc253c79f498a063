"""Clinical gait and the MVN contacts' flicker: debouncing, and the transitions' intervals."""

from __future__ import annotations

from pathlib import Path

import numpy as np
import pandas as pd
import pytest

from walkit_data.acquisition.simulate import SimulateOptions, simulate
from walkit_data.contracts import NS_PER_S, TRANSITIONS_FILE
from walkit_data.labelling import label_trial
from walkit_data.labelling.gait import debounce, detect_events
from walkit_data.labelling.intervals import (
    INTERVAL_COLUMNS,
    IntervalEvidence,
    transition_interval,
    wide_intervals,
)
from walkit_data.labelling.pipeline import label_qc
from walkit_data.sync import sync_acquisition

from .truth_eval import main_transitions_ns, read_truth, small_protocol

PERIOD = 16_666_667  # 60 Hz


def _flickering_heel(n: int, strikes: list[int], offs: list[int]) -> np.ndarray:
    """A heel channel with MVN's bounce after every change and a false contact in swing."""
    c = np.ones(n, dtype=np.int8)
    for off, strike in zip(offs, strikes, strict=True):
        c[off:strike] = 0
        c[off + 1 : off + 3] = 1  # re-touch 1 frame after the heel leaves, for 2 frames
        c[strike + 1 : strike + 4] = 0  # bounce 1 frame after the strike, for 3 frames
        mid = (off + strike) // 2
        c[mid : mid + 2] = 1  # a brief false contact in swing
    return c


def test_debounce_keeps_changes_at_their_first_sample() -> None:
    strikes, offs = [40, 100], [20, 80]
    heel = _flickering_heel(130, strikes, offs)
    clean = debounce(heel, 4)
    assert np.flatnonzero(np.diff(clean) == 1).tolist() == [s - 1 for s in strikes]
    assert np.flatnonzero(np.diff(clean) == -1).tolist() == [o - 1 for o in offs]


def test_detect_events_heel_strikes_stay_in_place_under_flicker() -> None:
    n = 130
    strikes, offs = [40, 100], [20, 80]
    contacts = np.ones((n, 4), dtype=np.int8)
    contacts[:, 0] = _flickering_heel(n, strikes, offs)
    t = (np.arange(n) * PERIOD).astype(np.int64)
    events = detect_events(t, contacts)
    hs = events[(events["foot"] == "L") & (events["event"] == "HS")]
    assert hs["sample"].tolist() == strikes


def _evidence(**changes: object) -> IntervalEvidence:
    base: dict[str, object] = {
        "xsens_period_s": 1 / 60,
        "joy_delay_s": 0.3,
        "joy_delay_sd_s": 0.1,
        "vel_lag_s": (0.5, 0.8, 0.8, 0.6),
        "vel_lag_sd_s": 0.25,
        "anchors_ns": [None] * 4,
        "joy_ns": [None] * 4,
    }
    base.update(changes)
    return IntervalEvidence(**base)  # type: ignore[arg-type]


def test_interval_width_follows_the_origin_and_widens_on_contradiction() -> None:
    t = 10 * NS_PER_S
    window = (t - NS_PER_S, t + NS_PER_S)
    xsens = transition_interval(
        t, "xsens", 1, has_event=True, window_ns=window, evidence=_evidence()
    )
    fusion = transition_interval(
        t, "fusion", 1, has_event=False, window_ns=window, evidence=_evidence()
    )
    assert xsens.t_lo_ns < t < xsens.t_hi_ns
    assert (xsens.t_hi_ns - xsens.t_lo_ns) < (fusion.t_hi_ns - fusion.t_lo_ns)
    assert xsens.confidence > 0.9 > fusion.confidence
    # a press 3 s after the heel strike says the estimate may be a step early
    late = _evidence(joy_ns=[None, t + 3 * NS_PER_S, None, None])
    doubtful = transition_interval(t, "xsens", 1, has_event=True, window_ns=window, evidence=late)
    assert doubtful.t_hi_ns > xsens.t_hi_ns + NS_PER_S
    assert doubtful.confidence < 0.5


@pytest.fixture(scope="module")
def clinical(tmp_path_factory: pytest.TempPathFactory) -> Path:
    root = tmp_path_factory.mktemp("clinical")
    simulate(
        root / "raw",
        subjects=1,
        seed=3,
        jobs=2,
        protocol_path=small_protocol(root),
        options=SimulateOptions(profile="clinical"),
        trials=3,
        show_progress=False,
    )
    sync_acquisition(root / "raw", root / "synced", jobs=2, show_progress=False)
    label_qc(root / "synced", root / "reports", jobs=2, show_progress=False)
    return root


@pytest.mark.slow
def test_intervals_hold_the_true_transitions_of_clinical_trials(clinical: Path) -> None:
    inside = errors = 0
    trials = sorted((clinical / "synced" / "S01").glob("T*"))
    assert len(trials) == 3
    for trial in trials:
        truth = read_truth(clinical / "raw" / "S01" / trial.name)
        true_t = main_transitions_ns(truth)
        final = label_trial(trial).transitions.query("stream == 'final' and index < 4")
        for (_, row), t in zip(final.iterrows(), true_t, strict=True):
            inside += int(row["t_lo_ns"] <= t <= row["t_hi_ns"])
            errors += int(abs(row["t_ns"] - t) > NS_PER_S / 10)
    assert errors == 0  # all 12 within ±3 frames
    # A 95 % interval misses one in twenty: 3 or more misses of 12 has a chance of 2 %.
    assert inside >= 10


@pytest.mark.slow
def test_transitions_parquet_has_intervals_and_confidence(clinical: Path) -> None:
    for trial in sorted((clinical / "synced" / "S01").glob("T*")):
        table = pd.read_parquet(trial / TRANSITIONS_FILE)
        assert set(INTERVAL_COLUMNS) <= set(table.columns)
        final = table[table["stream"] == "final"]
        assert len(final) >= 4 and len(final) % 2 == 0  # 4, and two per freeze
        assert (final["t_lo_ns"] <= final["t_ns"]).all()
        assert (final["t_ns"] <= final["t_hi_ns"]).all()
        assert final["confidence"].between(0.0, 1.0).all()
        others = table[table["stream"] != "final"]
        assert others["t_lo_ns"].isna().all() and others["confidence"].isna().all()
        assert wide_intervals(table, 10.0) == []


def test_the_transition_intervals_check_warns_over_its_threshold() -> None:
    from types import SimpleNamespace

    from walkit_data.labelling.checks import CHECKS, transition_intervals
    from walkit_data.labelling.intervals import TransitionInterval, interval_columns

    assert "transition_intervals" in [c.name for c in CHECKS]
    t = [NS_PER_S * k for k in (1, 2, 3, 4)]
    table = pd.DataFrame(
        {
            "stream": ["vel"] + ["final"] * 4,
            "index": [0, 0, 1, 2, 3],
            "t_ns": [0, *t],
            "origin": ["vel", "xsens", "fusion", "xsens", "xsens"],
        }
    )
    spans = [TransitionInterval(x - 20_000_000, x + 20_000_000, 0.99) for x in t]
    spans[1] = TransitionInterval(t[1] - 200_000_000, t[1] + 200_000_000, 0.3)
    labels = SimpleNamespace(transitions=interval_columns(table, spans))

    def verdict(warn_ms: float) -> tuple[str, object]:
        ev = SimpleNamespace(labels=labels, limits={"interval_width_ms": (warn_ms, 1000.0)})
        (finding,) = transition_intervals(ev)  # type: ignore[arg-type]
        return finding.verdict, finding.measurements["widths_ms"]

    assert verdict(250.0) == ("WARN", [40.0, 400.0, 40.0, 40.0])
    assert verdict(500.0)[0] == "PASS"
