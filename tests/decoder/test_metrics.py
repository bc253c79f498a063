"""Every metric against values computed by hand for small cases (docs/design.md)."""

from __future__ import annotations

import numpy as np
import pytest

from walkit_data.decoder.metrics import (
    confusion_matrix,
    focus_scores,
    offline_metrics,
    online_metrics,
    transition_delays,
)
from walkit_data.decoder.postprocess import PostProcessor, postprocess


def test_offline_macro_metrics_by_hand():
    y_true = [0, 0, 1, 1, 2, 3]
    y_pred = [0, 1, 1, 1, 2, 2]
    m = offline_metrics(y_true, y_pred)
    # one-vs-rest: STOP tp1 fp0 fn1 tn4; WALK tp2 fp1 fn0 tn3;
    #              TR tp1 fp1 fn0 tn4; TL tp0 fp0 fn1 tn5
    assert m["per_class"]["WALK"] == {
        "tp": 2,
        "fp": 1,
        "fn": 0,
        "tn": 3,
        "precision": pytest.approx(2 / 3),
        "recall": 1.0,
    }
    assert m["accuracy"] == pytest.approx(5 / 6)
    assert m["precision"] == pytest.approx((1 + 2 / 3 + 1 / 2 + 0) / 4)  # 13/24
    assert m["recall"] == pytest.approx((1 / 2 + 1 + 1 + 0) / 4)  # 5/8
    # the study's macro F1: harmonic mean of macro P and R, not the mean of per-class F1 (0.5333)
    assert m["f1"] == pytest.approx(65 / 112)
    assert m["error_rate"] == pytest.approx(2 / 6)
    assert m["confusion"] == [[1, 1, 0, 0], [0, 2, 0, 0], [0, 0, 1, 0], [0, 0, 1, 0]]


def test_perfect_predictions_score_one():
    labels = [0, 1, 2, 3, 3, 2]
    m = offline_metrics(labels, labels)
    assert (m["accuracy"], m["precision"], m["recall"], m["f1"]) == (1.0, 1.0, 1.0, 1.0)


def test_confusion_rejects_bad_ids():
    with pytest.raises(ValueError, match="outside"):
        confusion_matrix([0, 4], [0, 1])


def test_focus_scores_soft_dice_and_iou_by_hand():
    heat = np.array([[1.0, 0.5], [0.0, 0.0]])
    mask = np.array([[1, 1], [0, 0]])
    dice, iou = focus_scores(heat, mask)
    # foreground: TP 1.5, FP 0, FN 0.5 -> Dice 3/3.5, IoU 0.75
    # background: TP 2, FP 0.5, FN 0 -> Dice 4/4.5, IoU 0.8
    assert dice == pytest.approx((3 / 3.5 + 4 / 4.5) / 2)
    assert iou == pytest.approx((0.75 + 0.8) / 2)


def test_online_metrics_by_hand():
    labels = [0, 0, 1, 1]
    preds = [0, 1, 1, 0]
    s = online_metrics(labels, preds)
    # pooled counts: t1 TP1 TN3; t2 TP0 TN2 FP1; t3 TP1 TN3; t4 TP0 TN2 FP1
    np.testing.assert_allclose(s.ia, [4 / 4, 6 / 8, 10 / 12, 12 / 16])
    np.testing.assert_allclose(s.ip, [1, 1 / 2, 2 / 3, 2 / 4])
    # wIA per class, averaged over the classes seen:
    # t1, t2: only STOP seen, no negatives yet -> TP/P = 1, 1/2
    # t3: STOP w=1/2 (1/2*1 + 1/(1/2))/3 = 5/6; WALK w=2 (2*1 + 1/2)/3 = 5/6
    # t4: both w=1: (1 + 1)/4 = 1/2
    np.testing.assert_allclose(s.wia, [1, 1 / 2, 5 / 6, 1 / 2])
    # cIP: t1, t2 STOP only (TP/(TP+FP) = 1); t3 STOP 1, WALK 2/(2+1); t4 both 1/(1+1)
    np.testing.assert_allclose(s.cip, [1, 1, (1 + 2 / 3) / 2, 1 / 2])
    avg = s.averages()
    assert avg["ia"] == pytest.approx(10 / 12)
    assert avg["ip"] == pytest.approx(2 / 3)
    assert avg["wia"] == pytest.approx(17 / 24)
    assert avg["cip"] == pytest.approx(5 / 6)


def test_online_metrics_skip_unlabelled_steps():
    with_gap = online_metrics([0, -1, 0, 1, 1], [0, 3, 1, 1, 0])
    plain = online_metrics([0, 0, 1, 1], [0, 1, 1, 0])
    np.testing.assert_allclose(with_gap.wia, plain.wia)
    np.testing.assert_allclose(with_gap.ia, plain.ia)


def test_transition_delays_by_hand():
    t = np.arange(12, dtype=float)  # one step per second
    labels = [0, 0, 0, 1, 1, 1, 2, 2, 2, 1, 1, 1]
    preds = [0, 0, 1, 1, 1, 1, 1, 2, 2, 2, 2, 2]
    delays = transition_delays(t, labels, preds)
    assert [(d["from"], d["to"]) for d in delays] == [
        ("STOP", "WALK"),
        ("WALK", "TR"),
        ("TR", "WALK"),
    ]
    assert delays[0]["delay_s"] == pytest.approx(-1.0)  # early
    assert delays[1]["delay_s"] == pytest.approx(1.0)
    assert delays[2]["delay_s"] is None  # never predicted back to WALK: missed


def test_transition_delay_takes_the_onset_closest_to_the_label():
    t = np.arange(10, dtype=float)
    labels = [0, 0, 0, 0, 0, 1, 1, 1, 1, 1]
    preds = [0, 1, 0, 0, 0, 0, 1, 1, 1, 1]  # a spurious WALK at 1 s, the real one at 6 s
    (delay,) = transition_delays(t, labels, preds)
    assert delay["delay_s"] == pytest.approx(1.0)


def test_postprocess_minimum_action_duration():
    t = np.arange(0, 6, 0.5)
    raw = [0, 1, 1, 1, 1, 1, 0, 0, 0, 0, 0, 0]
    # the study's rule: WALK is refused until STOP has lasted 2 s (t=2.0), then STOP is refused
    # until WALK has (t=4.0)
    expected = [0, 0, 0, 0, 1, 1, 1, 1, 0, 0, 0, 0]
    assert postprocess(raw, t, confirm_steps=1, interrupting=()).tolist() == expected
    # by default STOP may cut WALK short: accepted at 3.0 s
    assert postprocess(raw, t, confirm_steps=1).tolist() == [0, 0, 0, 0, 1, 1, 0, 0, 0, 0, 0, 0]


def test_postprocess_stop_interrupts_but_still_needs_confirmation():
    filt = PostProcessor(min_action_s=2.0, confirm_steps=3)
    assert filt.update(1, 0.0) == 1
    assert [filt.update(2, s) for s in (0.1, 0.2, 0.3)] == [1, 1, 1]  # TR must wait for 2 s
    assert [filt.update(0, s) for s in (0.4, 0.5, 0.6)] == [1, 1, 0]  # STOP: 3 in a row, at once
    assert [filt.update(1, s) for s in (0.7, 0.8, 0.9)] == [0, 0, 0]  # WALK waits for STOP's 2 s
    assert filt.update(1, 2.6) == 1
    assert PostProcessor(interrupting=()).interrupting == frozenset()


def test_postprocess_needs_a_confirmed_new_class():
    t = np.arange(0, 8, 0.5)
    raw = [0, 0, 0, 0, 0, 1, 0, 0, 1, 1, 1, 1, 1, 3, 1, 1]
    # the lone WALK at 2.5 s is ignored; WALK is accepted on its third step in a row (5.0 s);
    # the lone TL at 6.5 s is ignored although WALK has not lasted 2 s anyway
    expected = [0] * 10 + [1] * 6
    assert postprocess(raw, t, confirm_steps=3).tolist() == expected
    # the reference filter (no confirmation) locks onto the lone WALK for 2 s
    reference = postprocess(raw, t, confirm_steps=1, interrupting=()).tolist()
    assert reference[5:9] == [1, 1, 1, 1] and reference[9] == 1


def test_postprocess_confirmation_counts_steps_during_the_minimum_action():
    filt = PostProcessor(min_action_s=2.0, confirm_steps=3)
    assert filt.update(0, 0.0) == 0
    assert [filt.update(1, s) for s in (0.5, 1.0, 1.5)] == [0, 0, 0]  # confirmed, STOP too young
    assert filt.update(1, 2.0) == 1  # the streak carries over: accepted as soon as allowed


def test_postprocess_forbids_opposite_turns():
    filt = PostProcessor(min_action_s=2.0, confirm_steps=1)
    assert filt.update(2, 0.0) == 2
    assert filt.update(3, 5.0) == 2  # TL right after TR: refused however long TR lasted
    assert filt.update(1, 5.5) == 1  # WALK is allowed
    assert filt.update(3, 8.0) == 3  # then TL is fine
    assert filt.update(2, 11.0) == 3  # and TR straight after TL is not
