"""The demo's verdict: a stage that lost trials or a decoder that learned nothing fails it."""

from __future__ import annotations

from walkit_data.demo import (
    DEMO_MIN_VAL_F1,
    DemoResult,
    decoder_problem,
    stage_problem,
)


def test_a_stage_without_failed_trials_is_no_problem():
    assert stage_problem("sync", 0, 16) is None
    assert stage_problem("sync", 2, 16) == (
        "sync: 2 of 16 trials failed (expected none on the embedded default)"
    )


def test_a_decoder_below_the_floor_fails_with_what_was_expected():
    assert decoder_problem(DEMO_MIN_VAL_F1, 8) is None
    assert decoder_problem(0.99, 8) is None
    line = decoder_problem(0.1, 8)
    assert line is not None
    assert "0.100 after 8 epochs" in line and f"at least {DEMO_MIN_VAL_F1:.2f}" in line
    assert "missing" in (decoder_problem(None, 8) or "")


def test_the_result_is_ok_only_without_problems(tmp_path):
    result = DemoResult(out=tmp_path)
    assert result.ok
    result.problems.append("decoder: ...")
    assert not result.ok
