"""JOY, VEL, Xsens and final labels on synced trials written by the test-side factory."""

from __future__ import annotations

from pathlib import Path

import numpy as np
import pandas as pd
import pytest

from walkit_data.contracts import LABELS_COLUMNS, TRANSITIONS_COLUMNS, Action
from walkit_data.labelling import LabellingError, label_trial, write_labels
from walkit_data.labelling.intervals import INTERVAL_COLUMNS
from walkit_data.labelling.labels import (
    debounce_presses,
    label_changes,
    labels_at,
    match_presses,
    vel_classify,
)

from .synced_factory import FactorySpec, build_synced_trial

MS = 1_000_000
S = 1_000_000_000
FRAME = 33_333_333


def _label(tmp_path: Path, spec: FactorySpec):
    truth = build_synced_trial(tmp_path, "S01", "T01", spec)
    return truth, label_trial(tmp_path / "S01" / "T01")


def test_vel_classes_follow_the_reference_rule() -> None:
    v = np.array([0.0, 0.5, 0.45, 0.45, 0.5, 0.0])
    w = np.array([0.0, 0.0, -0.3, 0.3, 0.0005, 0.0])
    assert vel_classify(v, w, 1e-3, 1e-3).tolist() == [0, 1, 2, 3, 1, 0]


def test_label_changes_and_labels_at() -> None:
    t = np.arange(6, dtype=np.int64) * 10
    ch = label_changes(t, np.array([0, 0, 1, 1, 2, 2]))
    assert ch.values.tolist() == [[20, 0, 1], [40, 1, 2]]
    lab = labels_at(np.array([0, 19, 20, 45]), ch["t_ns"].to_numpy(), ch["to_label"].to_numpy(), 0)
    assert lab.tolist() == [0, 0, 1, 2]


def test_double_press_merged() -> None:
    presses = np.array([0, 150, 2000, 2300, 2500], dtype=np.int64) * MS
    assert debounce_presses(presses, 0.4).tolist() == [0, 2000 * MS, 2500 * MS]


def test_match_presses_reports_missing_and_extra() -> None:
    expected = [10 * S, 20 * S, 30 * S, 40 * S]
    presses = np.array([10.3, 20.2, 25.0, 40.4], dtype=np.float64) * S
    assigned, extra = match_presses(presses.astype(np.int64), expected, scale_s=1.0)
    assert assigned == [0, 1, None, 3]  # the press at 25 s is 5 s from 30 s: extra, 30 s missed
    assert extra == [2]


def test_clean_trial_labels_within_a_frame_of_truth(tmp_path: Path) -> None:
    truth, labels = _label(tmp_path, FactorySpec(direction="left", seed=3))
    final = labels.transitions[labels.transitions["stream"] == "final"]
    assert final["to_label"].tolist() == [1, 3, 1, 0]
    err = np.abs(final["t_ns"].to_numpy() - np.array(truth.transitions_ns))
    assert (err <= FRAME).all(), err / MS
    assert set(final["origin"]) == {"xsens"}
    assert list(labels.labels.columns) == list(LABELS_COLUMNS)
    assert list(labels.transitions.columns) == [*TRANSITIONS_COLUMNS, *INTERVAL_COLUMNS]


def test_late_press_fools_the_reference_rule_not_the_kinematics(tmp_path: Path) -> None:
    # Presses 0.9 s after the turn start and end: more than a step late.
    truth, labels = _label(tmp_path, FactorySpec(joy_delay_s=(0.3, 0.9, 0.85, 0.3)))
    est = labels.estimates
    for k in (1, 2):
        assert est[k].rule_ns is not None
        assert abs(est[k].rule_ns - truth.transitions_ns[k]) > 300 * MS  # wrong heel strike
        assert abs(est[k].final_ns - truth.transitions_ns[k]) <= FRAME
        assert est[k].origin == "xsens"


def test_early_and_double_and_missed_presses(tmp_path: Path) -> None:
    spec = FactorySpec(joy_faults={0: "double", 1: "early", 3: "missed"})
    truth, labels = _label(tmp_path, spec)
    match = labels.presses
    assert match is not None
    assert match.doubles == 1 and match.missing == [3] and match.extra == []
    assert match.early == [False, True, False, False]
    err = [abs(e.final_ns - t) for e, t in zip(labels.estimates, truth.transitions_ns, strict=True)]
    assert max(err) <= FRAME
    # JOY is unknown across the missed press: from the last press to the end
    lab = labels.labels
    last_press = labels.estimates[2].joy_ns
    assert (lab.loc[lab["t_ns"] >= last_press, "label_joy"] == -1).all()
    assert (lab.loc[lab["t_ns"] < last_press, "label_joy"] >= 0).all()


def test_extra_press_reported_and_ignored(tmp_path: Path) -> None:
    _truth, labels = _label(tmp_path, FactorySpec(joy_faults={1: "extra"}))
    assert labels.presses is not None and len(labels.presses.extra) == 1
    joy = labels.transitions[labels.transitions["stream"] == "joy"]
    assert len(joy) == 4


def test_dropout_across_turn_start_falls_back_and_flags(tmp_path: Path) -> None:
    truth, labels = _label(tmp_path, FactorySpec(dropout=(-0.6, 2.0)))
    est = labels.estimates[1]
    assert est.xsens_ns is None and "contacts-unusable" in est.flags
    assert est.origin == "kinematics"
    assert abs(est.final_ns - truth.transitions_ns[1]) < 150 * MS
    # label_xsens is unknown around the unusable transition; label is defined everywhere
    assert (labels.labels["label"] >= 0).all()
    assert (labels.labels["label_xsens"] == -1).any()


def test_without_kinematics_the_fallback_is_jov_vel_fusion(tmp_path: Path) -> None:
    spec = FactorySpec(dropout=(-0.6, 2.0), angular_velocity=False, sway_deg=0.0)
    build_synced_trial(tmp_path, "S01", "T01", spec)
    xs = pd.read_parquet(tmp_path / "S01" / "T01" / "xsens.parquet")
    xs.drop(columns=[c for c in xs.columns if c.startswith("Pelvis")]).to_parquet(
        tmp_path / "S01" / "T01" / "xsens.parquet"
    )
    labels = label_trial(tmp_path / "S01" / "T01")
    assert labels.estimates[1].origin == "fusion"
    assert [e.origin for e in labels.estimates[2:]] == ["xsens-rule", "xsens"]


def test_no_xsens_at_all(tmp_path: Path) -> None:
    _truth, labels = _label(tmp_path, FactorySpec(xsens=False))
    assert (labels.labels["label_xsens"] == -1).all()
    assert {e.origin for e in labels.estimates} == {"fusion"}
    assert labels.labels["label"].isin([int(a) for a in Action]).all()


def test_write_labels_round_trip(tmp_path: Path) -> None:
    _truth, labels = _label(tmp_path, FactorySpec())
    write_labels(tmp_path / "S01" / "T01", labels)
    back = pd.read_parquet(tmp_path / "S01" / "T01" / "labels.parquet")
    # As written: the key columns first, each label id followed by its name.
    assert list(back.columns[:2]) == ["subject", "trial"]
    assert set(back["subject"]) == {"S01"} and set(back["trial"]) == {"T01"}
    pd.testing.assert_frame_equal(back[list(labels.labels.columns)], labels.labels)
    for column in ("label", "label_joy", "label_vel", "label_xsens"):
        named = back[column] >= 0
        assert back.loc[named, f"{column}_name"].astype(str).tolist() == [
            Action(i).name for i in back.loc[named, column]
        ]
        assert back.loc[~named, f"{column}_name"].isna().all()
    assert not list((tmp_path / "S01" / "T01").glob(".*tmp"))


def test_missing_file_names_file_and_trial(tmp_path: Path) -> None:
    build_synced_trial(tmp_path, "S01", "T01", FactorySpec())
    (tmp_path / "S01" / "T01" / "frames.parquet").unlink()
    with pytest.raises(LabellingError, match=r"S01/T01: .*frames.parquet: missing"):
        label_trial(tmp_path / "S01" / "T01")


def test_without_any_velocity_reference(tmp_path: Path) -> None:
    truth = build_synced_trial(tmp_path, "S01", "T01", FactorySpec())
    trial_dir = tmp_path / "S01" / "T01"
    events = pd.read_parquet(trial_dir / "events.parquet")
    events[events["source"] != "vel"].to_parquet(trial_dir / "events.parquet")
    frames = pd.read_parquet(trial_dir / "frames.parquet")
    frames["v_ref"] = np.nan
    frames["w_ref"] = np.nan
    frames.to_parquet(trial_dir / "frames.parquet")
    labels = label_trial(trial_dir)
    assert (labels.labels["label_vel"] == -1).all()
    assert all(e.vel_ns is None for e in labels.estimates)
    # JOY bounds the search alone; Xsens still finds every transition
    err = [abs(e.final_ns - t) for e, t in zip(labels.estimates, truth.transitions_ns, strict=True)]
    assert max(err) <= FRAME
