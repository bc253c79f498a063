"""Gait events and their evaluation on hand-made contact sequences."""

from __future__ import annotations

import numpy as np
import pandas as pd

from walkit_data.labelling.gait import (
    GaitParameters,
    debounce,
    detect_events,
    evaluate_events,
    find_dropouts,
    match_times,
    stride_anomalies,
)

MS = 1_000_000
PERIOD = 16_666_667  # 60 Hz


def _times(n: int) -> np.ndarray:
    return (np.arange(n) * PERIOD).astype(np.int64)


def test_debounce_removes_flicker_but_keeps_edges_and_missing() -> None:
    x = np.array([1, 1, 1, 0, 1, 1, 1, 0, 0, 0, 0, 1, 0, 0, 0, -1, 1], dtype=np.int8)
    out = debounce(x, 2)
    # the single 0 at 3 and the single 1 at 11 are flicker; the -1 and the last 1 stay
    assert out.tolist() == [1, 1, 1, 1, 1, 1, 1, 0, 0, 0, 0, 0, 0, 0, 0, -1, 1]


def test_heel_strike_at_heel_onset_toe_off_at_toe_offset() -> None:
    n = 30
    c = np.ones((n, 4), dtype=np.int8)
    c[10:20, 0] = 0  # left heel off at 10, heel strike at 20
    c[12:19, 1] = 0  # left toe off at 12
    events = detect_events(_times(n), c)
    got = sorted(zip(events["foot"], events["event"], events["sample"], strict=True))
    assert got == [("L", "HS", 20), ("L", "TO", 12)]
    # event time: midway between the last sample before and the first sample after the change
    hs = events.loc[events["event"] == "HS", "t_ns"].iloc[0]
    assert hs == 19 * PERIOD + PERIOD // 2


def test_dropout_found_and_its_edge_events_discarded() -> None:
    n = 120
    c = np.ones((n, 4), dtype=np.int8)
    c[40:70] = 0  # 0.5 s of 0 0 0 0
    c[90:100, 2] = 0  # a real right heel-off and heel strike at 100
    t = _times(n)
    d = find_dropouts(t, c)
    assert d["kind"].tolist() == ["zeros"]
    assert (d["start_sample"].iloc[0], d["end_sample"].iloc[0]) == (40, 70)
    events = detect_events(t, c, d)
    # the dropout's edges would give a false TO at 40 and false HS at 70: both discarded
    assert events[["foot", "event"]].values.tolist() == [["R", "HS"]]
    assert events["sample"].tolist() == [100]


def test_frozen_contacts_only_while_moving() -> None:
    n = 600  # 10 s
    c = np.ones((n, 4), dtype=np.int8)
    moving = np.zeros(n, dtype=bool)
    moving[300:] = True  # the walker moves after 5 s; contacts stay 1 1 1 1
    d = find_dropouts(_times(n), c, moving, GaitParameters(frozen_min_s=1.5))
    assert d["kind"].tolist() == ["frozen"]
    assert (d["start_sample"].iloc[0], d["end_sample"].iloc[0]) == (300, 600)
    still = find_dropouts(_times(n), c, np.zeros(n, dtype=bool))
    assert len(still) == 0


def test_stride_anomalies_outside_range() -> None:
    s = 1_000_000_000
    ev = pd.DataFrame(
        {
            "foot": ["L", "L", "L", "L"],
            "event": ["HS", "HS", "HS", "HS"],
            "t_ns": [0, 1 * s, 1 * s + 100 * MS, 4 * s],
        }
    )
    bad = stride_anomalies(ev, None)
    assert bad["stride_s"].round(2).tolist() == [0.1, 2.9]


def test_match_times_is_one_to_one_within_tolerance() -> None:
    truth = np.array([0, 100, 200, 300], dtype=np.int64) * MS
    det = np.array([10, 20, 190, 340, 500], dtype=np.int64) * MS
    m = match_times(truth, det, 33 * MS)
    # 10 matches 0 (20 may not match it too); 190 matches 200; 340 is 40 ms off 300
    assert (m.tp, m.fp, m.fn) == (2, 3, 2)
    assert sorted(m.errors_ns.tolist()) == [-10 * MS, 10 * MS]
    assert abs(m.f1 - 2 * 0.4 * 0.5 / 0.9) < 1e-12


def test_evaluate_events_keeps_feet_and_kinds_apart() -> None:
    truth = pd.DataFrame({"foot": ["L", "R"], "event": ["HS", "HS"], "t_ns": [0, 500 * MS]})
    det = pd.DataFrame({"foot": ["R", "R"], "event": ["HS", "TO"], "t_ns": [0, 500 * MS]})
    m = evaluate_events(truth, det, 33 * MS)
    assert (m.tp, m.fp, m.fn) == (0, 2, 2)
