"""Clock model, camera timing and resampling on synthetic streams whose truth is known."""

from __future__ import annotations

import re

import numpy as np
import pytest
from scipy.signal import lfilter

from walkit_data.sync import resample
from walkit_data.sync.camera import CameraMessages, analyse_camera, assign_nominal_frames
from walkit_data.sync.clock import (
    ClockModel,
    MotionFit,
    TrialEvidence,
    fit_motion,
    pool_evidence,
    solve_trial,
)
from walkit_data.sync.errors import ClockError

NS = 1_000_000_000
MS = 1_000_000
T0_WALKER = 1_700_000_000 * NS


def _walker(seed: int, speed: float = 0.7, radius: float = 0.7):
    """A walker run at 1 kHz: stand, walk, quarter turn, walk, stop, stand (like the protocol)."""
    rng = np.random.default_rng(seed)
    dt = 0.001
    turn_s = np.pi / 2 * radius / speed
    phases = [(0.0, 0.0, 6.0), (speed, 0.0, 3.0 / speed), (speed, speed / radius, turn_s),
              (speed, 0.0, 3.0 / speed), (0.0, 0.0, 6.0)]  # fmt: skip
    v_ref = np.concatenate([np.full(int(d / dt), v) for v, _, d in phases])
    w_ref = np.concatenate([np.full(int(d / dt), w) for _, w, d in phases])
    alpha = dt / 0.3  # first-order lag of the wheels, time constant 0.3 s
    v = lfilter([alpha], [1, alpha - 1], v_ref)
    w = lfilter([alpha], [1, alpha - 1], w_ref)
    t = np.arange(v.size) * dt
    heading = np.cumsum(w) * dt
    xy = np.column_stack([np.cumsum(v * np.cos(heading)), np.cumsum(v * np.sin(heading))]) * dt
    odom_idx = np.arange(0, v.size, 20)  # 50 Hz
    odom_t = T0_WALKER + (t[odom_idx] * NS).astype(np.int64)
    odom_v = v[odom_idx] + rng.normal(0, 0.004, odom_idx.size)
    odom_w = w[odom_idx] + rng.normal(0, 0.008, odom_idx.size)
    return t, xy, heading, v, odom_t, odom_v, odom_w


def _pelvis(t, xy, heading, v, *, start_ns, ppm, follow_s, theta, seed):
    """The suit's pelvis velocity: the walker's handle point, follow_s late, rotated by theta."""
    rng = np.random.default_rng(seed)
    d = 0.5
    px = xy[:, 0] - d * np.cos(heading)
    py = xy[:, 1] - d * np.sin(heading)
    n = int((t[-1] - (start_ns - T0_WALKER) / NS - 0.1) * 60)
    s = np.arange(n) / 60.0
    walker_s = (start_ns - T0_WALKER) / NS + s / (1 + ppm * 1e-6) - follow_s
    vx = np.interp(walker_s, t, np.gradient(px, t))
    vy = np.interp(walker_s, t, np.gradient(py, t))
    # lateral sway at the stride frequency while walking
    sway = 0.1 * np.clip(np.interp(walker_s, t, v) / 0.5, 0, 1) * np.sin(2 * np.pi * 0.85 * s)
    h = np.interp(walker_s, t, heading)
    vx, vy = vx - sway * np.sin(h), vy + sway * np.cos(h)
    c, sn = np.cos(theta), np.sin(theta)
    vx, vy = c * vx - sn * vy, sn * vx + c * vy
    return s, vx + rng.normal(0, 0.003, n), vy + rng.normal(0, 0.003, n)


def test_clock_model_maps_own_time_with_drift() -> None:
    model = ClockModel(xsens_start_ns=T0_WALKER, xsens_clock_ppm=40.0)
    t = model.walker_ns(np.array([0.0, 10.0]))
    assert t[0] == T0_WALKER
    assert t[1] - T0_WALKER == round(10 * NS / (1 + 40e-6))


@pytest.mark.parametrize(("seed", "speed", "radius"), [(1, 0.5, 1.5), (2, 0.7, 0.7), (3, 1.0, 0.7)])
def test_motion_fit_finds_the_follow_lag_and_start(seed: int, speed: float, radius: float) -> None:
    t, xy, heading, v, odom_t, odom_v, odom_w = _walker(seed, speed, radius)
    start = T0_WALKER + 2 * NS + 23 * MS
    s, vx, vy = _pelvis(
        t, xy, heading, v, start_ns=start, ppm=0.0, follow_s=0.1, theta=1.1, seed=seed
    )
    fit = fit_motion(s, vx, vy, odom_t, odom_v, odom_w, prior_start_ns=T0_WALKER + 2 * NS)
    assert fit is not None
    implied_start = fit.t_ref_ns + 0.1 * NS - fit.s_ref * NS
    assert abs(implied_start - start) < 6 * MS  # a few ms: evidence to pool, not a per-trial fix
    assert fit.window_s[0] > 5.0  # the fit sits on the final stop, away from the start-up


def test_motion_fit_refuses_a_standing_trial() -> None:
    odom_t = T0_WALKER + np.arange(500, dtype=np.int64) * 20 * MS
    s = np.arange(600) / 60.0
    zeros = np.zeros(600)
    assert fit_motion(s, zeros, zeros, odom_t, np.zeros(500), np.zeros(500), T0_WALKER) is None


def _evidence(
    key: str,
    subject: str,
    trigger: int | None,
    start: int,
    *,
    rec_offset_ms=0.0,
    with_rec=True,
    motion=None,
    stop=None,
    n=2000,
) -> TrialEvidence:
    rec = int((start + rec_offset_ms * MS) // MS) if with_rec else None
    return TrialEvidence(key=key, subject=subject, trigger_start_ns=trigger, trigger_stop_ns=stop,
                         rec_date_ms=rec, n_frames=n, rate_hz=60.0, duration_s=(n - 1) / 60,
                         bag_start_ns=trigger, motion=motion)  # fmt: skip


def test_anchors_fix_each_start_to_half_a_millisecond() -> None:
    rng = np.random.default_rng(5)
    latency = 17.3 * MS
    evidences, truth = [], {}
    for i in range(12):
        trigger = T0_WALKER + i * 90 * NS
        start = trigger + latency + int(rng.normal(0, MS))
        truth[f"S01/T{i:02d}"] = start
        evidences.append(_evidence(f"S01/T{i:02d}", "S01", trigger, start))
    pooled = pool_evidence(evidences)
    assert pooled.anchors_trusted
    assert abs(pooled.latency_ns - latency) < 1.0 * MS
    for e in evidences:
        solution = solve_trial(e, pooled)
        assert solution.method == "recdate-anchor"
        assert abs(solution.model.xsens_start_ns - truth[e.key]) <= 0.5 * MS


def test_anchors_on_another_clock_are_not_trusted_and_motion_takes_over() -> None:
    t, xy, heading, v, odom_t, odom_v, odom_w = _walker(9)
    trigger = T0_WALKER + 2 * NS
    evidences = []
    for i in range(5):
        start = trigger + 21 * MS + int(np.random.default_rng(i).normal(0, MS))
        s, vx, vy = _pelvis(t, xy, heading, v, start_ns=start, ppm=0.0, follow_s=0.1, theta=0.3,
                            seed=i)  # fmt: skip
        motion = fit_motion(s, vx, vy, odom_t, odom_v, odom_w, prior_start_ns=trigger)
        # the MVN PC's clock is 3.2 s off the walker's
        evidences.append(_evidence(f"S01/T{i}", "S01", trigger, start, rec_offset_ms=3200.0,
                                   motion=motion))  # fmt: skip
    pooled = pool_evidence(evidences, follow_lag_s=0.1)
    assert not pooled.anchors_trusted
    assert "not trusted" in pooled.notes[0]
    assert abs(pooled.latency_ns - 21 * MS) < 3 * MS
    solution = solve_trial(evidences[0], pooled)
    assert solution.method.startswith("trigger+pooled-latency")
    assert any("assumed follow lag" in w for w in solution.warnings)


def test_fallbacks_without_trigger_and_failure_without_evidence() -> None:
    t, xy, heading, v, odom_t, odom_v, odom_w = _walker(4)
    start = T0_WALKER + 2 * NS + 30 * MS
    s, vx, vy = _pelvis(t, xy, heading, v, start_ns=start, ppm=0.0, follow_s=0.1, theta=0.0, seed=4)
    motion = fit_motion(s, vx, vy, odom_t, odom_v, odom_w, prior_start_ns=T0_WALKER + 2 * NS)
    lone = _evidence("S01/T01", "S01", None, start, with_rec=False, motion=motion)
    solution = solve_trial(lone, pool_evidence([lone]))
    assert solution.method == "motion-only"
    assert abs(solution.model.xsens_start_ns - start) < 5 * MS
    assert any("no start trigger" in w for w in solution.warnings)
    empty = _evidence("S01/T02", "S01", None, start, with_rec=False)
    with pytest.raises(ClockError, match="no start trigger, no trusted recDate anchor"):
        solve_trial(empty, pool_evidence([empty]))


def _motion_at(start: int, *, follow_s: float, error_ms: float = 0.0) -> MotionFit:
    """The evidence a motion fit gives for a trial starting at `start` (no drift), off by
    `error_ms`: walker time t_ref matches Xsens own time s_ref, follow_s late."""
    s_ref = 25.0
    return MotionFit(t_ref_ns=start + (s_ref - follow_s) * NS + error_ms * MS, s_ref=s_ref,
                     sigma_ns=7 * MS, fit_quality=0.99, coarse_correlation=0.99,
                     window_s=(23.0, 27.0), samples=270)  # fmt: skip


def _acquisition(
    trials: int, *, seed: int, pc_offset_ms: float, pc_jitter_max_ms: int, follow_s: float = 0.1
) -> tuple[list[TrialEvidence], dict[str, int]]:
    """Trials with a trigger, a recDate anchor on the MVN PC's clock and a motion fit whose error
    has an sd of 3 ms, as the simulator makes them (latency 23 ms, start jitter 1 ms)."""
    rng = np.random.default_rng(seed)
    evidences, truth = [], {}
    for i in range(trials):
        key = f"S01/T{i + 1:02d}"
        trigger = T0_WALKER + i * 90 * NS
        start = trigger + 23 * MS + int(rng.normal(0, MS))
        rec_offset = pc_offset_ms + int(rng.integers(0, pc_jitter_max_ms + 1))
        motion = _motion_at(start, follow_s=follow_s, error_ms=float(rng.normal(0, 3.0)))
        evidences.append(_evidence(key, "S01", trigger, start, rec_offset_ms=rec_offset,
                                   motion=motion))  # fmt: skip
        truth[key] = start
    return evidences, truth


@pytest.mark.parametrize("trials", [1, 2, 3, 4])
def test_a_few_anchors_on_an_offset_clock_are_not_trusted(trials: int) -> None:
    # the reported case: the MVN PC's clock is 60 ms off the walker's, its start-up jitter small,
    # so a few anchors pass a spread test; the motion of each trial contradicts them
    evidences, truth = _acquisition(trials, seed=trials, pc_offset_ms=60.0, pc_jitter_max_ms=2)
    pooled = pool_evidence(evidences, follow_lag_s=0.1)
    assert not pooled.anchors_trusted
    assert "too few" in pooled.notes[0]
    median = re.search(r"disagree with the motion: anchor minus motion-based start ([-+.\d]+) ms",
                       pooled.notes[0])  # fmt: skip
    assert median is not None and 50.0 < float(median.group(1)) < 70.0, pooled.notes[0]
    for e in evidences:
        solution = solve_trial(e, pooled)
        assert solution.method != "recdate-anchor"
        assert abs(solution.model.xsens_start_ns - truth[e.key]) < 5 * MS
        assert any("recDate anchors not trusted" in w for w in solution.warnings)
        assert any("assumed follow lag" in w for w in solution.warnings)
        residuals = solution.evidence.residuals_ms
        assert residuals is not None and residuals.anchor_minus_motion_based is not None
        assert residuals.anchor_minus_motion_based > 45.0


@pytest.mark.parametrize("trials", [1, 2, 4])
def test_a_few_anchors_confirmed_by_their_motion_fit_are_trusted(trials: int) -> None:
    evidences, truth = _acquisition(trials, seed=trials, pc_offset_ms=0.0, pc_jitter_max_ms=0)
    pooled = pool_evidence(evidences, follow_lag_s=0.1)
    assert pooled.anchors_trusted
    assert "checked against their motion fits" in pooled.latency_source
    for e in evidences:
        solution = solve_trial(e, pooled)
        assert solution.method == "recdate-anchor"
        assert abs(solution.model.xsens_start_ns - truth[e.key]) <= 0.5 * MS
        # not silent: the anchors were not checked by their spread
        assert any("on the motion fits' word only" in w for w in solution.warnings)


def test_a_full_acquisition_decides_on_the_spread_of_its_anchors() -> None:
    # 24 trials on a shared clock: trusted on their spread alone, even though the person's
    # follow lag (180 ms) is far from the assumed one, which the anchors then measure
    shared, truth = _acquisition(24, seed=7, pc_offset_ms=0.0, pc_jitter_max_ms=0, follow_s=0.18)
    pooled = pool_evidence(shared, follow_lag_s=0.1)
    assert pooled.anchors_trusted
    assert "over 24 trials" in pooled.latency_source
    assert abs(pooled.follow_lag_s["S01"] - 0.18) < 0.002
    for e in shared:
        solution = solve_trial(e, pooled)
        assert solution.method == "recdate-anchor"
        assert abs(solution.model.xsens_start_ns - truth[e.key]) <= 0.5 * MS
    # 24 trials on an offset clock whose start-up jitter spreads the anchors over 16 ms
    offset, truth = _acquisition(24, seed=8, pc_offset_ms=60.0, pc_jitter_max_ms=16)
    pooled = pool_evidence(offset, follow_lag_s=0.1)
    assert not pooled.anchors_trusted
    for e in offset:
        assert abs(solve_trial(e, pooled).model.xsens_start_ns - truth[e.key]) < 5 * MS


@pytest.mark.parametrize(("latency_ms", "ppm"), [(5.0, 300.0), (40.0, -300.0), (22.0, 0.0)])
def test_stop_trigger_bounds_the_drift(latency_ms: float, ppm: float) -> None:
    trigger = T0_WALKER
    start = trigger + int(latency_ms * MS)
    stop = trigger + 40 * NS
    # the suit stops one latency after the stop edge: its last frame is within a period before
    n = int(np.floor((stop + latency_ms * MS - start) * 60 * (1 + ppm * 1e-6) / NS)) + 1
    e = _evidence("S01/T01", "S01", trigger, start, stop=stop, n=n)
    solution = solve_trial(e, pool_evidence([e]))
    assert solution.evidence.ppm_stop_bounds is not None
    lo, hi = solution.evidence.ppm_stop_bounds
    assert lo <= ppm <= hi
    assert hi - lo < 600  # one 60 Hz period over 40 s, plus the jitter slack
    assert lo <= solution.model.xsens_clock_ppm <= hi


# -- camera timing -----------------------------------------------------------------------------


def _stream(stamps: list[int], digests: list[int] | None = None) -> CameraMessages:
    n = len(stamps)
    return CameraMessages.from_lists("/cam", stamps, [s + 20 * MS for s in stamps], list(range(n)),
                                   digests if digests is not None else list(range(n)))  # fmt: skip


def test_dropped_frames_and_bursts_are_counted_without_false_drops_in_jitter() -> None:
    rng = np.random.default_rng(0)
    period = NS / 30
    dropped = {50, 51, 52, 53, 300, 301, 640}
    jitter_sd = np.full(900, 2 * MS)
    jitter_sd[400:460] = 14 * MS  # a burst of heavy stamp jitter
    stamps = [int(T0_WALKER + k * period + rng.normal(0, jitter_sd[k])) for k in range(900)
              if k not in dropped]  # fmt: skip
    timing = analyse_camera(_stream(sorted(stamps)), 30.0)
    assert sum(timing.dropped.values()) == len(dropped)
    kept = [k for k in range(900) if k not in dropped]
    found = {kept[i]: missing for i, missing in timing.dropped.items()}
    assert found == {54: 4, 302: 2, 641: 1}
    assert abs(timing.clock_rate_hz - 30.0) < 0.01


def test_duplicates_and_non_monotonic_stamps() -> None:
    period = NS // 30
    stamps = [T0_WALKER + k * period for k in range(20)]
    digests = list(range(20))
    # message 5 repeated exactly (same stamp, same bytes), 9 frozen (same bytes, new stamp)
    stamps.insert(6, stamps[5])
    digests.insert(6, digests[5])
    digests[10] = digests[9]
    stamps[12], stamps[13] = stamps[13], stamps[12]  # out of order in the bag
    timing = analyse_camera(_stream(stamps, digests), 30.0)
    assert timing.exact_duplicates == [{"index": 6, "t_ns": stamps[5]}]
    assert len(timing) == 20
    assert timing.near_duplicates == [9]
    assert timing.non_monotonic == [13]
    assert np.all(np.diff(timing.columns["t_ns"]) >= 0)
    assert timing.dropped == {}


def test_nominal_frames_follow_a_slightly_fast_camera() -> None:
    period = NS / 30.03  # 0.1 % fast: 9 frames off over 3000 frames if the nominal rate were used
    stamps = (T0_WALKER + np.arange(3000) * period).astype(np.int64)
    k, fitted = assign_nominal_frames(stamps, np.zeros(3000, bool), 30.0)
    assert np.array_equal(k, np.arange(3000))
    assert abs(NS / fitted - 30.03) < 1e-3


# -- resampling --------------------------------------------------------------------------------


def test_state_at_matches_a_brute_force_lookup() -> None:
    rng = np.random.default_rng(2)
    times = np.sort(rng.integers(0, 10 * NS, 600)).astype(np.int64)
    times = np.unique(times)
    states = rng.integers(0, 2, times.size).astype(np.int8)
    queries = rng.integers(-NS, 11 * NS, 300).astype(np.int64)
    got = resample.state_at(times, states, queries, period_ns=NS / 60)
    for q, g in zip(queries, got, strict=True):
        before = np.flatnonzero(times <= q)
        covered = before.size and q < times[-1] + NS / 60
        assert g == (states[before[-1]] if covered else -1)


def test_hold_interpolate_and_events() -> None:
    t = np.array([0, 10, 20], dtype=np.int64)
    v = np.array([1.0, 2.0, 3.0])
    q = np.array([-1, 0, 5, 10, 25], dtype=np.int64)
    np.testing.assert_array_equal(resample.hold(t, v, q), [np.nan, 1.0, 1.0, 2.0, 3.0])
    np.testing.assert_allclose(resample.interpolate(t, v, q), [np.nan, 1.0, 1.5, 2.0, np.nan])
    joy = resample.press_events(
        np.array([1, 2, 3, 4], dtype=np.int64),
        [np.array([1, 0]), np.array([0, 0]), np.array([1, 1]), np.array([1, 0])],
    )
    assert joy["t_ns"].tolist() == [1, 3, 3] and joy["value"].tolist() == [0.0, 0.0, 1.0]
    contacts = {"lh": np.array([1, 1, 0, 0, -1, 1], dtype=np.int8)}
    gait = resample.contact_events(np.arange(6, dtype=np.int64) * 10, contacts)
    assert gait["t_ns"].tolist() == [20] and gait["value"].tolist() == [0.0]
