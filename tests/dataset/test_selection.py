"""Balanced-set selection: the reference study's exact counts, at full scale, without images."""

from __future__ import annotations

from collections import Counter

import numpy as np
import pytest

from walkit_data.contracts import NS_PER_S, Action
from walkit_data.dataset import selection as select
from walkit_data.dataset.options import BuildOptions
from walkit_data.dataset.selection import grid_rows, plan_balanced, trial_candidates

from .synced_factory import protocol_metas, synthetic_trial, truth_labels

OPTIONS = BuildOptions()


@pytest.fixture(scope="module")
def full_protocol():
    trials = [synthetic_trial(meta, seed=i) for i, meta in enumerate(protocol_metas(15))]
    candidates = [trial_candidates(t.meta, t.frames, t.labels, OPTIONS) for t in trials]
    return trials, candidates, plan_balanced(candidates, OPTIONS)


def test_grid_picks_by_time_and_leaves_dropped_frames_out():
    t = np.arange(20, dtype=np.int64) * (NS_PER_S // 30)
    usable = np.ones(20, dtype=bool)
    usable[6] = False  # a frame on the 15 Hz grid is unusable
    rows = grid_rows(t, usable, fps=15.0, tolerance_ns=NS_PER_S // 60)
    assert rows.tolist() == [0, 2, 4, -1, 8, 10, 12, 14, 16, 18]
    # Drop frame 2 entirely: frame 1 and 3 are 33 ms from the grid time, beyond the tolerance.
    t2 = np.delete(t, 2)
    rows2 = grid_rows(t2, np.ones(19, dtype=bool), fps=15.0, tolerance_ns=NS_PER_S // 60)
    assert rows2[1] == -1
    assert rows2[2] == 3  # row 3 of t2 is the original frame 4


def test_fifteen_subjects_give_the_reference_counts(full_protocol):
    _, _, plan = full_protocol
    assert len(plan.sequences) == 720
    assert not plan.skipped and not plan.dropped_for_balance
    per_class = Counter(s.candidate.label for s in plan.sequences)
    assert per_class == {int(a): 180 for a in Action}
    frames = sum(len(s.candidate.frame_indices) for s in plan.sequences)
    assert frames == 28_800
    windows = Counter()
    for s in plan.sequences:
        windows[s.split] += len(s.candidate.frame_indices) - OPTIONS.window + 1
    assert windows == {"train": 19_536, "val": 1_776, "test": 5_328}


def test_sequences_are_stratified_by_subject_circuit_and_speed(full_protocol):
    trials, candidates, plan = full_protocol
    meta = {(t.meta.subject, t.meta.trial): t.meta for t in trials}
    # Each (subject, circuit, speed) cell can give STOP and WALK here, so each gives one of each.
    for label in (Action.STOP, Action.WALK):
        able = {
            (c.meta.subject, c.meta.circuit, c.meta.speed_mps)
            for c in candidates
            if c.candidates.get(int(label))
        }
        assert len(able) == 15 * 12
    per_subject_class = Counter((s.candidate.subject, s.candidate.label) for s in plan.sequences)
    assert set(per_subject_class.values()) == {12}
    for label in (Action.STOP, Action.WALK):
        cells = Counter(
            (
                s.candidate.subject,
                meta[s.candidate.subject, s.candidate.trial].circuit,
                meta[s.candidate.subject, s.candidate.trial].speed_mps,
            )
            for s in plan.sequences
            if s.candidate.label == label
        )
        assert set(cells.values()) == {1}  # one per subject × circuit × speed


def test_no_frame_is_mislabelled_or_near_a_boundary(full_protocol):
    trials, _, plan = full_protocol
    by_key = {(t.meta.subject, t.meta.trial): t for t in trials}
    wrong = 0
    for s in plan.sequences:
        trial = by_key[s.candidate.subject, s.candidate.trial]
        times = trial.frames.set_index("frame_index").loc[list(s.candidate.frame_indices), "t_ns"]
        truth = truth_labels(trial.truth, times.to_numpy())
        wrong += int(np.sum(truth != s.candidate.label))
        final = trial.labels.set_index("frame_index").loc[list(s.candidate.frame_indices), "label"]
        assert (final == s.candidate.label).all()
        assert s.candidate.margin >= OPTIONS.min_margin_frames
        steps = np.diff(times.to_numpy()) / 1e6
        assert np.all(np.abs(steps - 1000 / 15) < 1000 / 60)  # 15 Hz by time
    assert wrong == 0


def test_selection_is_seeded(full_protocol):
    _, candidates, plan = full_protocol
    again = plan_balanced(candidates, OPTIONS)
    assert [s.candidate for s in again.sequences] == [s.candidate for s in plan.sequences]
    other = plan_balanced(candidates, BuildOptions(seed=1))
    assert [s.candidate for s in other.sequences] != [s.candidate for s in plan.sequences]


def test_a_short_turn_is_skipped_with_its_reason_and_the_balance_kept():
    metas = protocol_metas(2)
    trials = [
        synthetic_trial(m, seed=i, turn_s=2.0 if (m.subject, m.trial) == (1, 1) else None)
        for i, m in enumerate(metas)
    ]
    candidates = [trial_candidates(t.meta, t.frames, t.labels, OPTIONS) for t in trials]
    plan = plan_balanced(candidates, OPTIONS)
    assert [(s.subject, s.trial, s.label) for s in plan.skipped] == [(1, 1, int(Action.TR))]
    assert "too short" in plan.skipped[0].reason
    assert len(plan.dropped_for_balance) == 1 and plan.dropped_for_balance[0].label == int(
        Action.TL
    )
    counts = Counter((s.candidate.subject, s.candidate.label) for s in plan.sequences)
    assert {counts[1, int(a)] for a in Action} == {11}
    assert {counts[2, int(a)] for a in Action} == {12}


def test_labels_out_of_order_fail_qc():
    trial = synthetic_trial(protocol_metas(1)[0], seed=3)
    labels = trial.labels.copy()
    labels.loc[labels.index[:50], "label"] = int(Action.WALK)  # WALK before the first STOP
    result = trial_candidates(trial.meta, trial.frames, labels, OPTIONS)
    assert result.skip_reason is not None and "labels fail QC" in result.skip_reason


def test_dropped_frames_never_fall_inside_a_sequence():
    meta = protocol_metas(1)[0]
    trial = synthetic_trial(meta, seed=5, dropped=tuple(range(300, 900, 37)))
    result = trial_candidates(trial.meta, trial.frames, trial.labels, OPTIONS)
    t = trial.frames.set_index("frame_index")["t_ns"]
    for candidates in result.candidates.values():
        for c in candidates:
            steps = np.diff(t.loc[list(c.frame_indices)].to_numpy()) / 1e6
            assert np.all(np.abs(steps - 1000 / 15) < 1000 / 60)


def test_a_missed_joy_press_leaves_vel_and_final_to_decide():
    trial = synthetic_trial(protocol_metas(1)[0], seed=9)
    labels = trial.labels.copy()
    turn = labels["label"] == int(Action.TR)
    first, last = labels.index[turn][0], labels.index[turn][-1]
    # The press into the turn was missed: JOY has no label from the WALK before it onwards.
    labels.loc[first - 60 : last, "label_joy"] = -1
    result = trial_candidates(trial.meta, trial.frames, labels, OPTIONS)
    (candidate,) = result.candidates[int(Action.TR)]
    times = trial.frames.set_index("frame_index").loc[list(candidate.frame_indices), "t_ns"]
    assert (truth_labels(trial.truth, times.to_numpy()) == int(Action.TR)).all()
    # A JOY label that contradicts the others still vetoes its frames.
    labels.loc[first - 60 : last, "label_joy"] = int(Action.WALK)
    assert (
        int(Action.TR) not in trial_candidates(trial.meta, trial.frames, labels, OPTIONS).candidates
    )


def test_transition_spans_merge_and_pick_frames_by_time():
    index = np.delete(np.arange(300, dtype=np.int64), 152)  # 10 s at 30 Hz, frame 152 dropped
    t = index * (NS_PER_S // 30)
    labels = np.zeros(index.size, dtype=np.int64)
    labels[index >= 90] = 1  # a change at 3.0 s
    labels[index >= 156] = 2  # at 5.2 s: its ±1 s does not reach the first one's
    labels[index >= 165] = 1  # at 5.5 s: merges with the 5.2 s change
    labels[index >= 297] = -1  # an unlabelled tail is no change
    spans = select.transition_spans(index, t, labels, seconds=1.0, fps=15.0)
    assert len(spans) == 2
    first, second = spans
    assert first == list(range(60, 121, 2))
    # 4.2-6.5 s; after the dropped frame the pick moves on to 153 and keeps 66.7 ms steps
    assert second == [*range(126, 151, 2), *range(153, 196, 2)]
    assert select.transition_spans(index, t, labels, seconds=0.0, fps=15.0) == []
    assert select.transition_spans(index, t, np.zeros(index.size), seconds=1.0, fps=15.0) == []


def test_no_sequence_frame_falls_inside_a_transitions_interval():
    meta = protocol_metas(1)[0]
    trial = synthetic_trial(meta, seed=3)
    plain = trial_candidates(trial.meta, trial.frames, trial.labels, OPTIONS)
    t_of = dict(zip(trial.frames["frame_index"], trial.frames["t_ns"], strict=True))
    walk = plain.candidates[int(Action.WALK)][0]
    first_t = int(t_of[walk.frame_indices[0]])
    # Narrow intervals well inside the margin change nothing.
    narrow = [(first_t - 3 * NS_PER_S, first_t - 3 * NS_PER_S + NS_PER_S // 50)]
    same = trial_candidates(trial.meta, trial.frames, trial.labels, OPTIONS, narrow)
    assert same.candidates == plain.candidates
    # A doubtful interval over the walk sequence's first 10 frames moves it past the interval.
    doubtful = [(first_t - NS_PER_S // 10, int(t_of[walk.frame_indices[9]]))]
    moved = trial_candidates(trial.meta, trial.frames, trial.labels, OPTIONS, doubtful)
    walks = moved.candidates.get(int(Action.WALK), [])
    lo, hi = doubtful[0]
    for candidate in walks:
        assert not any(lo <= int(t_of[i]) <= hi for i in candidate.frame_indices)
    assert walks and walks[0].frame_indices != walk.frame_indices
    # An interval over the whole trial leaves no sequence, and says why.
    everything = [(int(trial.frames["t_ns"].min()), int(trial.frames["t_ns"].max()))]
    none = trial_candidates(trial.meta, trial.frames, trial.labels, OPTIONS, everything)
    assert not any(none.candidates.values())
    assert any("95 % intervals" in note for note in none.notes)


def test_a_freeze_inside_the_walk_keeps_the_order():
    stop, walk, turn = int(Action.STOP), int(Action.WALK), int(Action.TR)
    freeze = np.array([stop, walk, stop, walk, turn, stop, turn, walk, stop])
    assert select._order(freeze) == (stop, walk, turn, walk, stop)
    # a STOP between two different actions is no freeze: the order is wrong
    wrong = np.array([stop, walk, stop, turn, walk, stop])
    assert select._order(wrong) == (stop, walk, stop, turn, walk, stop)
