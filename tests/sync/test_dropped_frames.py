"""Dropped-frame detection on generated camera stamps whose truth is known.

The stamps follow the simulator's camera model (a free-running grid, 2 ms stamp jitter) with
the faults of `acquisition/faults.py`: dropped frames (single and in bursts), and bursts of
8-15 ms stamp jitter, in which a late stamp followed by an early one makes a gap of more than
1.5 periods although nothing was dropped.
"""

from __future__ import annotations

import numpy as np
import pytest

from walkit_data.sync.camera import CameraMessages, analyse_camera, assign_nominal_frames

NS = 1_000_000_000
MS = 1_000_000
T0 = 1_700_000_000 * NS


def _stamps(
    n: int,
    *,
    seed: int,
    dropped: set[int] = frozenset(),  # type: ignore[assignment]
    bursts: tuple[tuple[int, int, float], ...] = (),
    rate_hz: float = 30.0,
    wander_ms: float = 0.0,
) -> tuple[np.ndarray, list[int]]:
    """Sorted stamps of the frames not dropped, and the nominal number of each one kept."""
    rng = np.random.default_rng(seed)
    period = NS / rate_hz
    sd = np.full(n, 2.0 * MS)
    for first, last, burst_sd in bursts:
        sd[first : last + 1] = burst_sd * MS
    k = np.arange(n)
    wander = wander_ms * MS * np.sin(2 * np.pi * k / n)  # the camera clock wanders slowly
    stamps = T0 + rng.uniform(0, period) + k * period + wander + rng.normal(0, 1, n) * sd
    kept = [i for i in range(n) if i not in dropped]
    return np.sort(np.rint(stamps[kept]).astype(np.int64)), kept


def _analyse(stamps: np.ndarray, rate_hz: float = 30.0):
    n = stamps.size
    stream = CameraMessages.from_lists(
        "/cam", stamps.tolist(), (stamps + 20 * MS).tolist(), list(range(n)), list(range(n))
    )
    return analyse_camera(stream, rate_hz)


def _missing(timing) -> list[int]:
    """Nominal numbers missing between the first and last frame kept."""
    k = timing.columns["nominal_frame"]
    return sorted(set(range(int(k.max()) + 1)) - set(k.tolist()))


def _gaps(stamps: np.ndarray) -> int:
    """What the bare rule says: frames missing where a step exceeds 1.5 periods."""
    ratio = np.diff(stamps) / (NS / 30)
    return int(np.sum(np.where(ratio > 1.5, np.rint(ratio) - 1, 0)))


@pytest.mark.parametrize("where", ["start", "middle", "end"])
@pytest.mark.parametrize("seed", range(8))
def test_a_jitter_burst_is_not_taken_for_drops(where: str, seed: int) -> None:
    rng = np.random.default_rng(100 + seed)
    n = 1100
    length = int(rng.integers(15, 61))
    first = {"start": 0, "middle": int(rng.integers(200, 800)), "end": n - length}[where]
    stamps, _ = _stamps(n, seed=seed, bursts=((first, first + length - 1, 15.0),))
    timing = _analyse(stamps)
    assert timing.dropped == {}
    assert _missing(timing) == []
    assert abs(timing.clock_rate_hz - 30.0) < 0.01


def test_the_bare_gap_rule_would_raise_false_alarms_here() -> None:
    # The case the grid fit exists for: the stamps alone show gaps over 1.5 periods.
    stamps, _ = _stamps(1100, seed=3, bursts=((0, 59, 15.0), (500, 559, 15.0)))
    assert _gaps(stamps) > 0
    assert _analyse(stamps).dropped == {}


@pytest.mark.parametrize("seed", range(6))
def test_every_real_drop_is_found_where_it_is(seed: int) -> None:
    rng = np.random.default_rng(seed)
    n = 1200
    dropped = {int(i) for i in rng.choice(np.arange(1, n - 1), 4, replace=False)}
    first = int(rng.integers(50, n - 60))
    dropped |= set(range(first, first + int(rng.integers(2, 7))))  # a burst of drops
    burst = int(rng.integers(0, n - 60))
    stamps, kept = _stamps(n, seed=seed, dropped=dropped, bursts=((burst, burst + 45, 12.0),))
    truth = sorted(d for d in dropped if not burst <= d <= burst + 45)
    timing = _analyse(stamps)
    in_burst = sum(burst <= d <= burst + 45 for d in dropped)
    assert sum(timing.dropped.values()) == len(dropped)
    missing = _missing(timing)
    outside = [d for d in missing if not burst - 3 <= d <= burst + 48]
    assert outside == truth
    assert len(missing) - len(outside) == in_burst
    # gap_before is reported on the frame after each gap
    for d in truth:
        after = kept.index(next(k for k in kept if k > d))
        assert timing.columns["gap_before"][after] >= 1


@pytest.mark.parametrize("seed", range(6))
def test_a_drop_inside_a_jitter_burst_is_counted(seed: int) -> None:
    n = 900
    dropped = {430 + seed, 431 + seed} if seed % 2 else {440 + seed}
    stamps, _ = _stamps(n, seed=seed, dropped=dropped, bursts=((400, 479, 14.0),))
    timing = _analyse(stamps)
    assert sum(timing.dropped.values()) == len(dropped)
    missing = _missing(timing)
    assert len(missing) == len(dropped)
    assert all(400 <= d <= 479 for d in missing)  # placed inside the burst


def test_drops_under_a_wandering_and_fast_camera_clock() -> None:
    # 0.1 % fast (4 frames over the trial at the nominal rate) and a 40 ms wander
    dropped = {100, 101, 102, 2000, 4500}
    stamps, _ = _stamps(6000, seed=7, dropped=dropped, rate_hz=30.03, wander_ms=40.0)
    timing = _analyse(stamps)
    assert _missing(timing) == sorted(dropped)
    # the fitted rate is the line through the camera's wandering clock
    k = np.arange(6000)
    line = np.polyfit(k, k * NS / 30.03 + 40.0 * MS * np.sin(2 * np.pi * k / 6000), 1)[0]
    assert abs(timing.clock_rate_hz - NS / line) < 0.002


def test_a_long_pause_counts_every_frame_it_missed() -> None:
    dropped = set(range(300, 360))  # the camera stalled for two seconds
    stamps, _ = _stamps(900, seed=1, dropped=dropped)
    timing = _analyse(stamps)
    assert timing.dropped == {300: 60}


def test_repeated_stamps_share_their_number() -> None:
    stamps, _ = _stamps(300, seed=2, dropped={150})
    doubled = np.sort(np.concatenate([stamps, stamps[[10, 200]]]))
    repeat = np.concatenate([[False], doubled[1:] == doubled[:-1]])
    k, _ = assign_nominal_frames(doubled, repeat, 30.0)
    assert k[11] == k[10] and k[202] == k[201]
    assert np.all(np.diff(k)[~repeat[1:]] >= 1)
    assert int(k[-1]) == 299
