"""label-qc applies review.json: the final transition moves, labels follow, the report says so."""

from __future__ import annotations

import json
from pathlib import Path

import numpy as np
import pandas as pd

from walkit_data.formats.review import Correction, Review, read_review, save_review
from walkit_data.labelling.pipeline import label_qc

from .synced_factory import FactorySpec, build_synced_trial

SHIFT_NS = 400_000_000


def _synced(root: Path) -> Path:
    synced = root / "synced"
    build_synced_trial(synced, "S01", "T01", FactorySpec(direction="right", seed=21))
    build_synced_trial(synced, "S01", "T02", FactorySpec(direction="left", seed=22))
    return synced


def _final(trial_dir: Path) -> pd.DataFrame:
    transitions = pd.read_parquet(trial_dir / "transitions.parquet")
    return transitions[transitions["stream"] == "final"].reset_index(drop=True)


def _correction(row: pd.Series, t_ns: int, **changes: object) -> Correction:
    fields: dict[str, object] = {
        "index": int(row["index"]),
        "from_label": int(row["from_label"]),
        "to_label": int(row["to_label"]),
        "t_ns": t_ns,
        "previous_t_ns": int(row["t_ns"]),
        "author": "ana",
        "at": "2026-12-18T12:00:00+00:00",
        "note": "turn starts at the heel strike",
    }
    fields.update(changes)
    return Correction(**fields)  # type: ignore[arg-type]


def test_a_correction_moves_the_transition_and_the_labels_follow(tmp_path: Path) -> None:
    synced = _synced(tmp_path)
    reports = tmp_path / "reports"
    label_qc(synced, reports, thumbnails=False, show_progress=False)
    trial = synced / "S01" / "T01"
    before = pd.read_parquet(trial / "labels.parquet")
    other = (synced / "S01" / "T02" / "labels.parquet").stat().st_mtime_ns
    turn = _final(trial).iloc[1]  # turn start: WALK -> TR
    old_ns, new_ns = int(turn["t_ns"]), int(turn["t_ns"]) + SHIFT_NS
    review = Review("accepted", "checked on video", (_correction(turn, new_ns),), 0)
    save_review(trial, review, expected_version=0)

    summary = label_qc(synced, reports, thumbnails=False, show_progress=False)

    assert summary.reused == 1  # only the reviewed trial was redone
    assert (synced / "S01" / "T02" / "labels.parquet").stat().st_mtime_ns == other
    final = _final(trial)
    assert int(final.loc[1, "t_ns"]) == new_ns and final.loc[1, "origin"] == "manual"
    assert (final.loc[[0, 2, 3], "origin"] != "manual").all()
    after = pd.read_parquet(trial / "labels.parquet")
    t = after["t_ns"].to_numpy(np.int64)
    between = (t >= old_ns) & (t < new_ns)
    assert between.sum() >= 10  # 400 ms of 30 fps frames
    assert (before.loc[between, "label"] == int(turn["to_label"])).all()
    assert (after.loc[between, "label"] == int(turn["from_label"])).all()
    assert (
        after.loc[~between, "label"].to_numpy() == before.loc[~between, "label"].to_numpy()
    ).all()
    page = (reports / "trials" / "S01_T01.html").read_text()
    assert (
        "reviewed, accepted" in page and "ana" in page and "turn starts at the heel strike" in page
    )
    qc = json.loads((reports / "qc.json").read_text())
    entry = next(t for t in qc["trials"] if t["trial"] == "T01")
    assert entry["review"]["status"] == "accepted"
    assert entry["review"]["changes"][0]["shift_ms"] == 400.0
    assert [t["origin"] for t in entry["transitions"]][1] == "manual"
    assert next(t for t in qc["trials"] if t["trial"] == "T02")["review"]["status"] is None

    # Rejecting it redoes that trial again, and the index says so.
    saved = read_review(trial)
    assert saved is not None
    save_review(
        trial, Review("rejected", "person out of view", saved.corrections, 1), expected_version=1
    )
    summary = label_qc(synced, reports, thumbnails=False, show_progress=False)
    assert summary.reused == 1
    assert 'class="rejected">rejected' in (reports / "index.html").read_text()
    assert "person out of view" in (reports / "trials" / "S01_T01.html").read_text()


def test_corrections_that_no_longer_fit_are_reported_not_applied(tmp_path: Path) -> None:
    synced = _synced(tmp_path)
    reports = tmp_path / "reports"
    label_qc(synced, reports, thumbnails=False, show_progress=False)
    trial = synced / "S01" / "T02"
    before = pd.read_parquet(trial / "labels.parquet")
    final = _final(trial)
    stop = final.iloc[3]
    misfits = (
        _correction(final.iloc[1], int(final.iloc[1]["t_ns"]), index=7),  # no such transition
        _correction(final.iloc[1], int(final.iloc[1]["t_ns"]) + 1, to_label=2),  # TL, not TR
        _correction(stop, int(final.iloc[2]["t_ns"]) - 1),  # before the turn ends
    )
    save_review(trial, Review("pending", "", misfits, 0), expected_version=0)

    summary = label_qc(synced, reports, thumbnails=False, show_progress=False)

    assert summary.failed == 0
    after = pd.read_parquet(trial / "labels.parquet")
    pd.testing.assert_frame_equal(after, before)
    assert (_final(trial)["origin"] != "manual").all()
    qc = json.loads((reports / "qc.json").read_text())
    entry = next(t for t in qc["trials"] if t["trial"] == "T02")
    reasons = [f["message"] for f in entry["findings"] if f["check"] == "review_correction"]
    assert len(reasons) == 3
    assert "transition 7 does not exist (the trial has 4)" in reasons[0]
    assert "transition 1 is WALK→TL, the correction is for WALK→TR" in reasons[1]
    assert "is not after transition 2" in reasons[2]
    assert entry["verdict"] in ("WARN", "FAIL")
    assert len(entry["review"]["misfits"]) == 3 and entry["review"]["changes"] == []
    assert "no longer fit" in (reports / "trials" / "S01_T02.html").read_text()


def test_a_malformed_review_fails_its_trial_only(tmp_path: Path) -> None:
    synced = _synced(tmp_path)
    (synced / "S01" / "T01" / "review.json").write_text('{"schema_version": 1}')
    summary = label_qc(synced, tmp_path / "reports", thumbnails=False, show_progress=False)
    assert summary.failed == 1 and summary.trials == 2
    assert "review.json: missing field corrections" in summary.errors[0]
    assert (synced / "S01" / "T02" / "labels.parquet").is_file()


def test_a_reviewed_trial_reads_as_reviewed_not_as_doubt(tmp_path: Path) -> None:
    synced = _synced(tmp_path)
    reports = tmp_path / "reports"
    label_qc(synced, reports, thumbnails=False, show_progress=False)

    def record(trial: str) -> dict[str, object]:
        qc = json.loads((reports / "qc.json").read_text())
        return next(t for t in qc["trials"] if t["trial"] == trial)

    def finding(entry: dict[str, object], check: str) -> dict[str, object]:
        return next(f for f in entry["findings"] if f["check"] == check)  # type: ignore[attr-defined]

    before = record("T01")
    assert finding(before, "transition_sources")["verdict"] == "PASS"  # every one from Xsens
    assert "state" not in before
    trial = synced / "S01" / "T01"
    turn = _final(trial).iloc[1]
    widths = finding(before, "transition_intervals")["measurements"]["widths_ms"]  # type: ignore[index]
    review = Review("accepted", "", (_correction(turn, int(turn["t_ns"]) + SHIFT_NS),), 0)
    save_review(trial, review, expected_version=0)

    label_qc(synced, reports, thumbnails=False, show_progress=False)

    after = record("T01")
    sources = finding(after, "transition_sources")
    assert sources["verdict"] == "PASS"  # a person's correction is no fallback
    assert "manual at" in str(sources["message"])
    assert after["verdict"] == before["verdict"]  # the checks' verdict, unchanged
    assert after["state"] == "REVIEWED"
    intervals = finding(after, "transition_intervals")["measurements"]
    others = [w for k, w in enumerate(widths) if k != 1 and w is not None]  # type: ignore[arg-type]
    assert intervals["widest_ms"] == max(others)  # type: ignore[index]  # the ±1 frame left out
    index = (reports / "index.html").read_text()
    page = (reports / "trials" / "S01_T01.html").read_text()
    assert ">REVIEWED</span>" in index and ">REVIEWED</span>" in page
    assert ">REVIEWED</span>" not in (reports / "trials" / "S01_T02.html").read_text()
    assert "state" not in record("T02")
