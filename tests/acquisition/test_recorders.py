"""JOY operator statistics, VEL labels of the reference, trigger edges."""

from __future__ import annotations

import math

import numpy as np
import pytest
from scipy.stats import truncnorm

from walkit_data.acquisition.recorders import (
    JoyModel,
    draw_joy_delays,
    record_joy,
    record_vel,
    trigger_edges,
    vel_labels,
)
from walkit_data.contracts import Action

TRIALS = 20_000  # x 4 transitions
TRUE = [11.0, 16.5, 22.0, 27.5]
MARKS = [10.2, 15.5, 21.3, 26.7]


@pytest.fixture(scope="module")
def presses() -> list[list]:
    rng = np.random.default_rng(2024)
    return [record_joy(TRUE, MARKS, rng) for _ in range(TRIALS)]


def binomial_ok(count: int, n: int, p: float) -> bool:
    return abs(count - n * p) <= 4.5 * math.sqrt(n * p * (1 - p))


def test_delay_is_a_truncated_normal() -> None:
    model = JoyModel()
    delays = draw_joy_delays(np.random.default_rng(5), 200_000, model)
    assert delays.min() >= model.delay_min_s
    a = (model.delay_min_s - model.delay_mean_s) / model.delay_sd_s
    expected = truncnorm(a, np.inf, loc=model.delay_mean_s, scale=model.delay_sd_s)
    assert delays.mean() == pytest.approx(expected.mean(), abs=0.001)
    assert delays.std() == pytest.approx(expected.std(), abs=0.001)
    # no pile-up at the bound (redrawn, not clipped)
    assert np.mean(delays < model.delay_min_s + 0.005) < 0.005


def test_normal_presses_follow_the_feet_with_the_reaction_delay(presses: list[list]) -> None:
    delays = np.array(
        [p.t_s - TRUE[p.transition] for trial in presses for p in trial if p.kind == "normal"]
    )
    assert delays.min() >= 0.12
    # mean 300 ms, sd 100 ms, truncated at 120 ms: the truncation lifts the mean to ~308 ms
    expected = truncnorm((0.12 - 0.3) / 0.1, np.inf, loc=0.3, scale=0.1)
    standard_error = expected.std() / math.sqrt(delays.size)
    assert delays.mean() == pytest.approx(expected.mean(), abs=4 * standard_error)
    assert delays.mean() == pytest.approx(0.3, abs=0.01)
    assert delays.std() == pytest.approx(expected.std(), rel=0.03)


def test_early_double_and_missed_rates(presses: list[list]) -> None:
    n = TRIALS * len(TRUE)
    marked = {(i, p.transition) for i, trial in enumerate(presses) for p in trial}
    missed = n - len(marked)
    early = [p for trial in presses for p in trial if p.kind == "early"]
    doubles = [p for trial in presses for p in trial if p.kind == "double"]
    assert binomial_ok(missed, n, 0.01)
    assert binomial_ok(len(early), n - missed, 0.05)
    assert binomial_ok(len(doubles), n - missed, 0.02)
    # an early press lands on the circuit's mark (the walker's reference change)
    assert all(p.t_s == MARKS[p.transition] for p in early)


def test_double_press_follows_80_to_250_ms_later(presses: list[list]) -> None:
    gaps = []
    for trial in presses:
        for press in trial:
            if press.kind == "double":
                first = [
                    p for p in trial if p.transition == press.transition and p.kind != "double"
                ]
                assert len(first) == 1
                gaps.append(press.t_s - first[0].t_s)
    gaps_array = np.array(gaps)
    assert gaps_array.size > 100
    assert gaps_array.min() >= 0.08 and gaps_array.max() <= 0.25
    assert gaps_array.mean() == pytest.approx(0.165, abs=0.015)


def test_presses_are_in_time_order_and_reproducible() -> None:
    first = record_joy(TRUE, MARKS, np.random.default_rng(9))
    again = record_joy(TRUE, MARKS, np.random.default_rng(9))
    assert first == again
    for trial in (record_joy(TRUE, MARKS, np.random.default_rng(seed)) for seed in range(200)):
        times = [p.t_s for p in trial]
        assert times == sorted(times)


def test_configurable_operator() -> None:
    model = JoyModel(p_early=0.0, p_double=0.0, p_missed=1.0)
    assert record_joy(TRUE, MARKS, np.random.default_rng(1), model) == []
    model = JoyModel(p_early=1.0, p_double=0.0, p_missed=0.0)
    presses = record_joy(TRUE, MARKS, np.random.default_rng(1), model)
    assert [p.t_s for p in presses] == MARKS


def test_vel_labels_of_the_reference() -> None:
    v = np.array([0.0, 0.0, 0.3, 0.7, 0.2, 0.2, 0.5, 0.0])
    w = np.array([0.0, 0.0, 0.0, 0.0, -0.27, 0.27, 0.01, 0.0])
    labels = vel_labels(v, w)
    assert labels.tolist() == [
        Action.STOP,
        Action.STOP,
        Action.WALK,
        Action.WALK,
        Action.TR,
        Action.TL,
        Action.WALK,
        Action.STOP,
    ]
    times = np.arange(len(v)) * 0.1
    assert record_vel(times, v, w) == [
        (2, Action.WALK),
        (4, Action.TR),
        (5, Action.TL),
        (6, Action.WALK),
        (7, Action.STOP),
    ]
    with pytest.raises(ValueError, match="one value per sample"):
        record_vel(times[:-1], v, w)


def test_trigger_edges() -> None:
    assert trigger_edges(0.0, 35.5) == (0.0, 35.5)
    with pytest.raises(ValueError, match="follow the start"):
        trigger_edges(3.0, 3.0)
