"""Patient gait (issue 28): contact artefacts that outlast the debounce, and the freeze rule,
each against the simulator's truth."""

from __future__ import annotations

import dataclasses
import json
from pathlib import Path

import numpy as np
import pandas as pd
import pytest

from walkit_data.acquisition import profiles
from walkit_data.acquisition.gait import freeze_spans
from walkit_data.acquisition.mvnx import (
    PATIENT_ARTEFACTS,
    ContactArtefacts,
    long_contact_errors,
    patient_gait_artefacts,
)
from walkit_data.acquisition.simulate import SimulateOptions, simulate
from walkit_data.contracts import FREEZE_MIN_S, NS_PER_S, Action
from walkit_data.labelling import label_trial
from walkit_data.labelling.gait import detect_events, match_times
from walkit_data.labelling.pipeline import label_qc
from walkit_data.sync import sync_acquisition

from .calibration_eval import trial_records
from .truth_eval import FRAME_NS, read_truth, small_protocol

RATE = 60.0


def _walking_contacts(steps: int = 6, stride: int = 72) -> np.ndarray:
    """Boolean (n, 4) contacts of a regular walk at 60 Hz: per foot, heel on from its strike to
    its heel-off, toe on from foot flat to its toe off; the feet half a stride apart."""
    n = steps * stride + 2 * stride
    out = np.zeros((n, 4), dtype=bool)
    for col, shift in ((0, 0), (2, stride // 2)):
        for j in range(steps + 2):
            strike = j * stride + shift
            out[strike : strike + 30, col] = True  # heel: strike .. heel-off
            out[strike + 6 : strike + 44, col + 1] = True  # toe: foot flat .. toe off
    return out


def _profile(**rates: float) -> profiles.SimulationProfile:
    base = {f"{kind}_probability": 0.0 for kind in ("shuffle", "toe_only", "drag", "lean_hold")}
    base.update(rates)
    return dataclasses.replace(profiles.CLINICAL, name="test", **base)  # type: ignore[arg-type]


@pytest.mark.parametrize("kind", ["shuffle", "toe_only", "lean_hold", "drag"])
def test_each_step_artefact_changes_its_channel_as_documented(kind: str) -> None:
    contacts = _walking_contacts()
    counts = ContactArtefacts()
    out = patient_gait_artefacts(
        contacts, RATE, _profile(**{f"{kind}_probability": 1.0}), np.random.default_rng(1), counts
    )
    assert counts.spans and {s[0] for s in counts.spans} == {kind}
    for _, channel, first, last in counts.spans:
        col = ["lh", "lt", "rh", "rt"].index(channel)
        before, after = contacts[first : last + 1, col], out[first : last + 1, col]
        if kind == "toe_only":
            assert before.any() and not after.any()  # the heel never lands
        else:
            assert not before.all() and after.all()  # held on where it was off
    assert counts.as_dict()[kind] == len(counts.spans)


def test_long_contact_errors_last_4_to_12_samples_and_survive_the_debounce() -> None:
    contacts = _walking_contacts(steps=30).astype(np.int8)
    profile = dataclasses.replace(
        profiles.CLINICAL,
        long_bounce_probability=0.5,
        stance_loss_probability=0.5,
        swing_contact_probability=0.5,
    )
    counts = ContactArtefacts()
    out = long_contact_errors(contacts, profile, np.random.default_rng(2), counts)
    kinds = {s[0] for s in counts.spans}
    assert kinds == {"long_bounce", "stance_loss", "swing_contact"}
    lengths = [last - first + 1 for _, _, first, last in counts.spans]
    assert min(lengths) >= 4 and max(lengths) <= 12
    t = (np.arange(len(out)) * (NS_PER_S / RATE)).astype(np.int64)
    # the contacts alone (no foot motion) now see steps that are not there
    clean = detect_events(t, contacts)
    noisy = detect_events(t, out)
    assert len(noisy) > len(clean)


def test_freeze_rule_on_the_true_contacts() -> None:
    times = np.arange(0, 10, 0.01)
    contacts = np.zeros((len(times), 4), dtype=bool)
    strikes = np.array([1.0, 2.0, 3.0, 6.0, 7.0])
    for standstill, expect in ((FREEZE_MIN_S + 0.2, 1), (FREEZE_MIN_S - 0.2, 0)):
        c = contacts.copy()
        c[(times >= 3.2) & (times < 3.2 + standstill)] = True
        spans = freeze_spans(times, c, 0.5, 7.0, strikes)
        assert len(spans) == expect
        if expect:
            assert spans[0][0] == 3.0  # the heel strike before the standstill
            assert spans[0][1] == pytest.approx(3.2 + standstill, abs=0.011)  # the heel-off


def _times(events: pd.DataFrame, foot: str, kind: str) -> np.ndarray:
    mine = events[(events["foot"] == foot) & (events["event"] == kind)]
    return np.sort(mine["t_ns"].to_numpy(np.int64))


def _inside(times: np.ndarray, lo: float, hi: float) -> np.ndarray:
    return times[(times >= lo) & (times <= hi)]


ARTEFACTS = _profile(
    shuffle_probability=0.25,
    toe_only_probability=0.2,
    drag_probability=0.25,
    lean_hold_probability=0.3,
    long_bounce_probability=0.2,
    stance_loss_probability=0.15,
    swing_contact_probability=0.15,
    hesitation_probability=0.0,
)


def _acquire(
    root: Path, profile: profiles.SimulationProfile, monkeypatch: pytest.MonkeyPatch
) -> Path:
    monkeypatch.setitem(profiles.PROFILES, profile.name, profile)
    simulate(
        root / "raw",
        subjects=1,
        seed=28,
        jobs=1,
        protocol_path=small_protocol(root),
        options=SimulateOptions(profile=profile.name),
        trials=3,
        show_progress=False,
    )
    sync_acquisition(root / "raw", root / "synced", jobs=1, show_progress=False)
    return root


@pytest.mark.slow
def test_labels_cope_with_every_artefact(tmp_path: Path, monkeypatch: pytest.MonkeyPatch) -> None:
    root = _acquire(tmp_path, ARTEFACTS, monkeypatch)
    seen: dict[str, int] = dict.fromkeys(PATIENT_ARTEFACTS, 0)
    errors = []
    for trial in sorted((root / "synced" / "S01").glob("T*")):
        truth = read_truth(root / "raw" / "S01" / trial.name)
        labels = label_trial(trial)
        for rec in trial_records(truth, labels):
            errors.append(abs(rec["err_ms"]))
        true_events = pd.DataFrame(truth["gait_events"])
        frame_t = np.asarray(labels.events["t_ns"], dtype=np.int64)
        first_frame = int(truth["xsens_start_ns"])  # type: ignore[call-overload]
        period = NS_PER_S / 60.0
        for span in truth["profile"]["contact_artefact_spans"]:  # type: ignore[index]
            seen[span["kind"]] += 1
            foot = "L" if span["channel"][0] == "l" else "R"
            lo = first_frame + (span["first_frame"] - 30) * period
            hi = first_frame + (span["last_frame"] + 30) * period
            for kind in ("HS", "TO"):
                t_true = _times(true_events, foot, kind)
                found = _times(labels.events, foot, kind)
                # every true event near the artefact found, and nothing else found there
                missed = match_times(_inside(t_true, lo, hi), found, FRAME_NS).fn
                extra = match_times(t_true, _inside(found, lo, hi), FRAME_NS).fp
                assert missed == 0 and extra == 0, (trial.name, span, kind)
        assert len(frame_t)
    assert all(seen[k] > 0 for k in PATIENT_ARTEFACTS), seen
    # every final transition within ±1 camera frame despite them
    assert max(errors) <= FRAME_NS / 1e6, errors


@pytest.mark.slow
@pytest.mark.parametrize(("hesitation", "freezes"), [((1.6, 2.0), True), ((0.4, 0.5), False)])
def test_a_standstill_is_stop_by_the_freeze_rule_and_not_a_dropout(
    tmp_path: Path, monkeypatch: pytest.MonkeyPatch, hesitation: tuple[float, float], freezes: bool
) -> None:
    profile = dataclasses.replace(
        ARTEFACTS, name="test-freeze", hesitation_probability=1.0, hesitation_s=hesitation
    )
    root = _acquire(tmp_path, profile, monkeypatch)
    label_qc(root / "synced", root / "reports", jobs=1, show_progress=False)
    qc = json.loads((root / "reports" / "qc.json").read_text())
    frozen = 0
    for trial in sorted((root / "synced" / "S01").glob("T*")):
        truth = read_truth(root / "raw" / "S01" / trial.name)
        inner_stops = [
            iv
            for iv in truth["intervals"][1:-1]
            if iv["label"] == int(Action.STOP)  # type: ignore[index]
        ]
        frozen += len(inner_stops)
        labels = label_trial(trial)
        records = trial_records(truth, labels)
        freeze_records = [r for r in records if r["kind"].startswith("freeze")]
        if inner_stops:
            assert [r["kind"] for r in freeze_records] == ["freeze", "freeze"], freeze_records
            assert all(abs(r["err_ms"]) <= FRAME_NS / 1e6 for r in freeze_records)
            stop = labels.labels["label"].to_numpy() == int(Action.STOP)
            t = labels.labels["t_ns"].to_numpy()
            a, b = inner_stops[0]["start_ns"], inner_stops[0]["end_ns"]
            assert stop[(t >= a + FRAME_NS) & (t < b - FRAME_NS)].all()
            _review_keeps_the_freeze(labels, a, b)
        else:
            assert freeze_records == []
        assert all(abs(r["err_ms"]) <= 3 * FRAME_NS / 1e6 for r in records if r["kind"] == "main")
        findings = next(t for t in qc["trials"] if t["trial"] == trial.name)["findings"]
        dropouts = next(f for f in findings if f["check"] == "xsens_dropouts")
        assert "frozen" not in json.dumps(dropouts["measurements"]), dropouts
    # long holds make freezes (not every one: the standstill depends on the steps around it),
    # short ones never
    assert (frozen > 0) == freezes


def test_intervals_widen_and_confidence_falls_with_the_evidence() -> None:
    from walkit_data.labelling.intervals import EventEvidence, IntervalEvidence, transition_interval

    t = 20 * NS_PER_S
    window = (t - NS_PER_S, t + NS_PER_S)

    def interval(event: EventEvidence, joy_s: float | None = None, lag_s: float | None = None):  # type: ignore[no-untyped-def]
        evidence = IntervalEvidence(
            xsens_period_s=1 / 60,
            joy_delay_s=0.3,
            joy_delay_sd_s=0.1,
            vel_lag_s=(0.5, 0.8, 0.8, 0.6),
            vel_lag_sd_s=0.25,
            anchors_ns=[None, None if lag_s is None else t - round(lag_s * NS_PER_S), None, None],
            joy_ns=[None, None if joy_s is None else t + round(joy_s * NS_PER_S), None, None],
        )
        return transition_interval(
            t, "xsens", 1, has_event=True, window_ns=window, evidence=evidence, event=event
        )

    clean = interval(EventEvidence("contacts"), joy_s=0.3, lag_s=0.8)
    assert clean.t_hi_ns - clean.t_lo_ns < 2 * FRAME_NS and clean.confidence > 0.95
    # the heel strike was not seen by the contacts: the feet's motion gave it
    motion = interval(EventEvidence("motion", changes=3), joy_s=0.3, lag_s=0.8)
    assert motion.confidence < clean.confidence
    # the press comes late and the walker's change early: both say "a step later"
    doubtful = interval(
        EventEvidence("contacts", step_s=0.8, earlier_s=0.8, later_s=0.8), joy_s=1.0, lag_s=-0.2
    )
    assert doubtful.confidence < 0.5
    assert doubtful.t_hi_ns >= t + round(0.8 * NS_PER_S)  # reaches the next step
    assert doubtful.t_lo_ns > t - round(0.1 * NS_PER_S)  # and not the one before
    # a freeze just past the rule's minimum may be a hesitation
    near = interval(EventEvidence("contacts", freeze_margin_s=0.0))
    far = interval(EventEvidence("contacts", freeze_margin_s=0.6))
    assert near.confidence <= 0.5 < far.confidence


def _review_keeps_the_freeze(labels: object, start_ns: int, end_ns: int) -> None:
    """A reviewer moving the walk's start keeps the freeze's STOP and its two transitions."""
    from walkit_data.formats.review import Correction, Review
    from walkit_data.labelling.corrections import apply_review

    first = labels.estimates[0]  # type: ignore[attr-defined]
    moved = first.final_ns + FRAME_NS
    correction = Correction(0, first.from_label, first.to_label, moved, first.final_ns, "t", "", "")
    review = Review("accepted", "", (correction,), 1)  # type: ignore[arg-type]
    result = apply_review(labels, review)  # type: ignore[arg-type]
    assert result.applied == [correction]
    frame = result.labels.labels
    t = frame["t_ns"].to_numpy()
    stop = frame["label"].to_numpy() == int(Action.STOP)
    assert stop[(t >= start_ns + FRAME_NS) & (t < end_ns - FRAME_NS)].all()
    final = result.labels.transitions.query("stream == 'final'")
    assert len(final) == 4 + 2 * len(labels.freezes)  # type: ignore[attr-defined]
    assert int(final.loc[final["index"] == 0, "t_ns"].iloc[0]) == moved
