"""The Xsens clock on the walker clock: start time and drift, from every piece of evidence.

Model. Xsens normal frame k (own time s = k / rate) is recorded at walker time
`t(s) = xsens_start_ns + s / (1 + ppm 1e-6)`. The suit starts on the walker's hardware trigger
after a latency that is a constant of the setup plus a per-trial jitter (docs/design.md), and its
clock drifts by tens of ppm.

Evidence, per trial:

- the start trigger edge (walker clock): `xsens_start = trigger + L + jitter`, L unknown;
- the MVNX `recDateMSecsSinceEpoch` anchor: the recording's start in whole milliseconds on the
  clock of the PC that ran MVN. It is trusted only when it falls a plausible latency after the
  trigger, most anchors within a few milliseconds of their pooled latency, and either enough
  trials show a spread no wider than the suit's start jitter (the MVN PC then shares the
  walker's clock, e.g. through NTP) or, with fewer, the anchors agree with their trials' motion
  fits (then a warning says the anchors were checked against the motion only). A spread test of
  a few trials cannot tell a shared clock from an offset one whose start-up jitter happens to be
  small: two anchors 60 ms off pass it most of the time. A trusted anchor fixes each trial's
  start to +-0.5 ms;
- the motion: the pelvis is pulled by the walker's handles, so the pelvis velocity measured by the
  suit is the walker's velocity (odometry) delayed by the person's follow lag f. A least-squares
  fit of that delay (complex velocity model, sub-sample) over the final stop, where the follow
  lag is steady (at the start it carries the person's reaction, in the turn their own turning),
  gives `t(s_w) - f` at the fit's information centre s_w. Its precision is a few milliseconds:
  enough to pool, not to resolve the 1 ms jitter of one trial.

Solving, per acquisition: the latency L from the anchors (or, without anchors, from the motion
with an assumed follow lag); the follow lag per subject from the motion against the trigger-based
start; then per trial the start, and the drift from the motion at s_w against the start (shrunk
towards 0 by the drift prior, bounded by the stop trigger when there is one).
"""

from __future__ import annotations

import math
from collections.abc import Callable
from dataclasses import asdict, dataclass, field
from typing import Any

import numpy as np
import numpy.typing as npt

from walkit_data.contracts import NS_PER_MS, NS_PER_S
from walkit_data.formats.json_fields import JsonObject
from walkit_data.formats.synced import (
    ClockEvidence,
    MotionFit,
    PooledClockRecord,
    StartResiduals,
)
from walkit_data.sync.errors import ClockError

FloatArray = npt.NDArray[np.float64]
IntArray = npt.NDArray[np.int64]

# Method parameters (written to sync.json with every estimate).
JITTER_SD_NS = 1.0 * NS_PER_MS  # per-trial start jitter of the suit after the trigger
PPM_PRIOR_SD = 50.0 / math.sqrt(3.0)  # drift prior: uniform within the suit's +-50 ppm spec
DEFAULT_FOLLOW_LAG_S = 0.10  # pelvis behind the walker (arm compliance), when nothing measures it
ANCHOR_LATENCY_RANGE_NS = (-50 * NS_PER_MS, 250 * NS_PER_MS)  # recDate - trigger, plausible
ANCHOR_SPREAD_NS = 5 * NS_PER_MS  # anchors this far from their pooled latency are rejected
# The spread alone decides from this many anchors on: then an offset MVN PC clock whose start-up
# jitter spreads its anchors (uniform 0-16 ms in the simulator) passes the test below in <0.2 %
# of acquisitions (Monte Carlo), against ~85 % for two anchors.
ANCHOR_POOL_MIN = 12
# Spread of the anchors nearest their median (the 80 % kept) on a shared clock: the suit's start
# jitter (1 ms) and the whole-millisecond rounding give ~1.04 ms.
ANCHOR_POOL_SD_NS = 1.5 * NS_PER_MS
# With fewer anchors, their median distance to the motion-based starts (assumed follow lag) must
# be within this. One motion fit is good to ~4.1 ms (sd over 24 shared-clock simulated trials):
# a clock 60 ms off is always refused, one 10 ms off in ~89 % (one trial) to ~96 % (two) of runs,
# and shared anchors pass in ~78 % to ~91 % (else the motion decides and the warnings say why).
ANCHOR_MOTION_TOLERANCE_NS = 5 * NS_PER_MS
STOP_JITTER_S = 0.003  # the stop latency may differ from the start's by the jitter (3 sigma)
MOTION_SPEED_MPS = 0.05  # the walker is moving above this speed
STOP_BEFORE_S = 3.0  # the fine fit spans the final deceleration: from this long before the
STOP_AFTER_S = 1.5  # walker's last motion to this long after it
COARSE_RANGE_S = (-1.0, 2.0)  # search of the motion lag around the prior start
COARSE_STEP_S = 0.01
COARSE_STRIDE = 5  # lags of the first coarse pass (every 50 ms)
FINE_HALF_RANGE_S = 0.3
FINE_STEP_S = 0.01  # the residual basin at the stop is ~0.2 s wide
MOTION_SIGMA_INFLATION = 1.0  # residuals are coloured (gait sway) yet mostly orthogonal to the fit


@dataclass(frozen=True)
class ClockModel:
    """Where the Xsens frames sit on the walker clock."""

    xsens_start_ns: int
    xsens_clock_ppm: float

    def walker_ns(self, time_s: FloatArray) -> IntArray:
        """Walker-clock time of Xsens own times (seconds from frame 0)."""
        scale = NS_PER_S / (1.0 + self.xsens_clock_ppm * 1e-6)
        offsets = np.rint(np.asarray(time_s, dtype=np.float64) * scale).astype(np.int64)
        return np.int64(self.xsens_start_ns) + offsets  # int64 sum: float64 loses ~256 ns here


# MotionFit is sync.json's `evidence.motion` record (walkit_data.formats.synced).


@dataclass
class TrialEvidence:
    """Everything one trial offers for clock alignment (walker-clock ns unless named)."""

    key: str  # "S01/T01"
    subject: str
    trigger_start_ns: int | None
    trigger_stop_ns: int | None
    rec_date_ms: int | None
    n_frames: int
    rate_hz: float
    duration_s: float  # Xsens own time of the last frame
    bag_start_ns: int | None
    motion: MotionFit | None
    mvnx_truncated: bool = False
    notes: list[str] = field(default_factory=list)
    xsens_file: str | None = None  # the files, for messages
    walker_file: str | None = None
    walker_first_ns: int | None = None  # first and last walker-clock time of the recording
    walker_last_ns: int | None = None
    # the user accepted a recording whose length does not match the trial's (guards.py): it
    # did not stop on the stop trigger, so the stop edge says nothing of the drift
    duration_mismatch_accepted: bool = False

    def to_json(self) -> dict[str, Any]:
        """A JSON-safe dict (what the trial cache stores)."""
        data = asdict(self)
        return data

    @classmethod
    def from_json(cls, data: dict[str, Any]) -> TrialEvidence:
        """Inverse of `to_json`."""
        motion = data.get("motion")
        fields = dict(data)
        fields["motion"] = (
            None
            if motion is None
            else MotionFit(**{**motion, "window_s": tuple(motion["window_s"])})
        )
        fields["notes"] = list(data.get("notes", []))
        return cls(**fields)


@dataclass
class ClockSolution:
    """The clock of one trial, how it was found and what supports it."""

    model: ClockModel
    method: str
    start_sd_ms: float
    ppm_sd: float
    evidence: ClockEvidence  # sync.json `evidence`
    warnings: list[str]


# -- motion fit --------------------------------------------------------------------------------


def _heading(odom_t: IntArray, odom_w: FloatArray) -> FloatArray:
    dt = np.diff(odom_t).astype(np.float64) / NS_PER_S
    steps = 0.5 * (odom_w[1:] + odom_w[:-1]) * dt
    return np.concatenate([[0.0], np.cumsum(steps)])


def _interp(x: FloatArray, xp: FloatArray, fp: FloatArray) -> FloatArray:
    return np.asarray(np.interp(x, xp, fp), dtype=np.float64)


def _golden(
    func: Callable[[float], float], lo: float, hi: float, *, tolerance: float
) -> tuple[float, float]:
    """Minimum of a unimodal function on [lo, hi] by golden-section search."""
    ratio = (math.sqrt(5.0) - 1.0) / 2.0
    a, b = lo, hi
    c, d = b - ratio * (b - a), a + ratio * (b - a)
    fc, fd = func(c), func(d)
    while b - a > tolerance:
        if fc < fd:
            b, d, fd = d, c, fc
            c = b - ratio * (b - a)
            fc = func(c)
        else:
            a, c, fc = c, d, fd
            d = a + ratio * (b - a)
            fd = func(d)
    x = 0.5 * (a + b)
    return x, func(x)


def fit_motion(
    time_s: FloatArray,
    pelvis_vx: FloatArray,
    pelvis_vy: FloatArray,
    odom_t: IntArray,
    odom_v: FloatArray,
    odom_w: FloatArray,
    prior_start_ns: int,
) -> MotionFit | None:
    """Fit the delay between the suit's pelvis velocity and the walker's odometry.

    The pelvis velocity in the suit's world frame, turned into the walker's frame by the walker's
    heading (integrated odometry), is modelled as `a v + b w` (complex a, b: an unknown rotation
    between the two worlds, and the handle distance); the delay minimising the residual is found
    on a grid, then refined continuously.

    Args:
        time_s: Xsens own time of each frame.
        pelvis_vx: pelvis velocity x (suit world), m/s.
        pelvis_vy: pelvis velocity y.
        odom_t: odometry stamps (walker clock).
        odom_v: odometry linear velocity.
        odom_w: odometry angular velocity.
        prior_start_ns: a first guess of the walker time of Xsens frame 0 (trigger or bag start).

    Returns:
        The fit, or None when the walker does not move or the streams do not overlap.
    """
    finite = np.isfinite(pelvis_vx) & np.isfinite(pelvis_vy)
    if odom_t.size < 10 or finite.sum() < 60:
        return None
    s = np.asarray(time_s[finite], dtype=np.float64)
    z = np.asarray(pelvis_vx[finite] + 1j * pelvis_vy[finite], dtype=np.complex128)
    base = int(prior_start_ns)
    ot = (odom_t - base).astype(np.float64) / NS_PER_S
    heading = _heading(odom_t, odom_w)
    moving = np.flatnonzero(np.abs(odom_v) >= MOTION_SPEED_MPS)
    if moving.size < 10:
        return None
    t_on, t_off = float(ot[moving[0]]), float(ot[moving[-1]])
    coarse = _coarse_delay(s, z, ot, odom_v)
    if coarse is None:
        return None
    best, best_corr = coarse

    # Fine: the final stop, where the person's follow lag is steady (the start carries the
    # person's reaction, the turn their own turning), complex model around the coarse peak.
    w_start = max(t_off - STOP_BEFORE_S, t_on + 0.5 * (t_off - t_on))
    w_end = t_off + STOP_AFTER_S
    window = (s + best >= w_start) & (s + best <= w_end)
    if window.sum() < 60:
        return None
    stop = _StopWindow(s[window], z[window], ot, odom_v, odom_w, heading)
    energy_q = stop.energy_q
    fine = np.arange(best - FINE_HALF_RANGE_S, best + FINE_HALF_RANGE_S + 1e-9, FINE_STEP_S)
    values = stop.residuals(fine)
    k = int(np.argmin(values))
    lo = float(fine[max(k - 1, 0)])
    hi = float(fine[min(k + 1, fine.size - 1)])
    tau, fun = _golden(stop.residual, lo, hi, tolerance=1e-5)
    information = stop.information(tau)
    sw = stop.sw
    res_var = fun / max(sw.size - 4, 1)
    total_info = float(information.sum())
    if total_info <= 0:
        return None
    sigma_s = MOTION_SIGMA_INFLATION * math.sqrt(res_var / total_info)
    s_ref = float(np.sum(information * sw) / total_info)
    return MotionFit(
        t_ref_ns=float(base + (tau + s_ref) * NS_PER_S),
        s_ref=s_ref,
        sigma_ns=max(sigma_s * NS_PER_S, 0.05 * NS_PER_MS),
        fit_quality=1.0 - fun / energy_q if energy_q > 0 else 0.0,
        coarse_correlation=best_corr,
        window_s=(float(sw[0]), float(sw[-1])),
        samples=int(sw.size),
    )


def _coarse_delay(
    s: FloatArray, z: npt.NDArray[np.complex128], ot: FloatArray, odom_v: FloatArray
) -> tuple[float, float] | None:
    """The delay of best speed correlation on the coarse grid, and that correlation.

    Correlation of speeds over the whole trial (robust to the start-up transient), on a 20 Hz
    decimation; every 5th grid lag first, then every lag around the best of those (the speed
    correlation is smooth over tenths of a second). None when no lag overlaps enough.
    """
    step = max(1, round(0.05 / float(np.median(np.diff(s)))) if s.size > 1 else 1)
    sc = s[::step]
    speed = np.abs(z[::step])
    grid = np.arange(COARSE_RANGE_S[0], COARSE_RANGE_S[1] + 1e-9, COARSE_STEP_S)

    def correlation(rows: IntArray) -> FloatArray:
        times = grid[rows][:, None] + sc[None, :]
        ref = np.abs(_interp(times.ravel(), ot, odom_v)).reshape(times.shape)
        inside = (times >= ot[0]) & (times <= ot[-1])
        count = inside.sum(axis=1)
        weight = inside.astype(np.float64)
        with np.errstate(invalid="ignore", divide="ignore"):
            mean_r = (ref * weight).sum(axis=1) / count
            mean_s = (speed[None, :] * weight).sum(axis=1) / count
            dr = (ref - mean_r[:, None]) * weight
            ds = (speed[None, :] - mean_s[:, None]) * weight
            value = (dr * ds).sum(axis=1) / np.sqrt((dr * dr).sum(axis=1) * (ds * ds).sum(axis=1))
        return np.asarray(np.where((count >= 60 / step) & np.isfinite(value), value, -np.inf))

    corr = np.full(grid.size, -np.inf)
    sparse = np.arange(0, grid.size, COARSE_STRIDE)
    corr[sparse] = correlation(sparse)
    if np.isfinite(corr.max()):
        peak = int(np.argmax(corr))
        near = np.arange(
            max(peak - 2 * COARSE_STRIDE, 0), min(peak + 2 * COARSE_STRIDE + 1, grid.size)
        )
    else:
        near = np.arange(grid.size)
    corr[near] = correlation(near)
    if not np.isfinite(corr.max()):
        return None
    return float(grid[int(np.argmax(corr))]), float(corr.max())


class _StopWindow:
    """The pelvis velocity over the final stop, against the odometry at any delay."""

    def __init__(
        self,
        sw: FloatArray,
        zw: npt.NDArray[np.complex128],
        ot: FloatArray,
        odom_v: FloatArray,
        odom_w: FloatArray,
        heading: FloatArray,
    ) -> None:
        self.sw, self.zw = sw, zw
        self.ot, self.odom_v, self.odom_w, self.heading = ot, odom_v, odom_w, heading
        self.energy_q = float(np.sum(np.abs(zw) ** 2))

    def residuals(self, taus: FloatArray) -> FloatArray:
        """The residual energy of q = a v + b w at each delay."""
        # least squares q = a v + b w (complex a, b; real v, w) at many delays at once, by the
        # closed form of its 2x2 normal equations
        ot, sw, zw = self.ot, self.sw, self.zw
        t = taus[:, None] + sw[None, :]
        v = _interp(t.ravel(), ot, self.odom_v).reshape(t.shape)
        w = _interp(t.ravel(), ot, self.odom_w).reshape(t.shape)
        q = zw[None, :] * np.exp(-1j * _interp(t.ravel(), ot, self.heading).reshape(t.shape))
        vv, vw, ww = (v * v).sum(axis=1), (v * w).sum(axis=1), (w * w).sum(axis=1)
        ridge = 1e-9 * (vv + ww) + 1e-12
        a, d = vv + ridge, ww + ridge
        rv, rw = (v * q).sum(axis=1), (w * q).sum(axis=1)
        det = a * d - vw * vw
        c0, c1 = (d * rv - vw * rw) / det, (a * rw - vw * rv) / det
        return np.asarray(self.energy_q - np.real(np.conj(rv) * c0 + np.conj(rw) * c1), np.float64)

    def residual(self, tau: float) -> float:
        """The residual energy at one delay."""
        return float(self.residuals(np.array([tau]))[0])

    def information(self, tau: float) -> FloatArray:
        """Fisher information of the delay at each sample, from the model's derivative."""
        ot, odom_v, odom_w = self.ot, self.odom_v, self.odom_w
        t = tau + self.sw
        v = _interp(t, ot, odom_v)
        w = _interp(t, ot, odom_w)
        q = self.zw * np.exp(-1j * _interp(t, ot, self.heading))
        design = np.column_stack([v, w]).astype(np.complex128)
        coef, *_ = np.linalg.lstsq(design, q, rcond=None)
        eps = 1e-3
        plus = np.column_stack([_interp(t + eps, ot, odom_v), _interp(t + eps, ot, odom_w)]).astype(
            np.complex128
        )
        minus = np.column_stack(
            [_interp(t - eps, ot, odom_v), _interp(t - eps, ot, odom_w)]
        ).astype(np.complex128)
        derivative = (plus - minus) @ coef / (2 * eps)
        return np.asarray(np.abs(derivative) ** 2, dtype=np.float64)


# -- pooling and per-trial solution ------------------------------------------------------------


def stop_bounds_ppm(evidence: TrialEvidence) -> tuple[float, float] | None:
    """The drift interval the stop trigger allows, or None when it says nothing.

    The suit stops on the stop edge after the same latency as it started (jitter apart), so its
    last frame lies within one period before stop - start trigger, in own time. A truncated
    recording, or one whose length mismatch the user accepted, did not stop on the edge.
    """
    if (
        evidence.trigger_stop_ns is None
        or evidence.trigger_start_ns is None
        or evidence.n_frames <= 1
        or evidence.mvnx_truncated
        or evidence.duration_mismatch_accepted
    ):
        return None
    span = (evidence.trigger_stop_ns - evidence.trigger_start_ns) / NS_PER_S
    if span <= 1.0:
        return None
    own = (evidence.n_frames - 1) / evidence.rate_hz
    lo = (own / (span + STOP_JITTER_S) - 1.0) * 1e6
    hi = ((own + 1.0 / evidence.rate_hz) / (span - STOP_JITTER_S) - 1.0) * 1e6
    return lo, hi


def files_of(evidence: TrialEvidence) -> str:
    """The trial's Xsens and walker files, as messages name them."""
    files = [name for name in (evidence.xsens_file, evidence.walker_file) if name]
    return " and ".join(files) if files else "the trial's files"


def _median(values: list[float]) -> float:
    return float(np.median(np.asarray(values, dtype=np.float64)))


def _mad_sd(values: list[float]) -> float:
    if len(values) < 2:
        return float("nan")
    array = np.asarray(values, dtype=np.float64)
    return float(1.4826 * np.median(np.abs(array - np.median(array))))


@dataclass
class PooledClock:
    """Acquisition-level constants estimated from all trials."""

    latency_ns: float | None
    latency_source: str
    latency_sd_ns: float
    anchors_trusted: bool
    anchor_latencies_ms: dict[str, float]
    follow_lag_s: dict[str, float]  # subject -> pooled follow lag
    follow_lag_default_s: float
    notes: list[str]

    def record(self) -> PooledClockRecord:
        """For sync.json `evidence.pooled` (in ms)."""
        return PooledClockRecord(
            latency_ms=None if self.latency_ns is None else self.latency_ns / NS_PER_MS,
            latency_source=self.latency_source,
            latency_sd_ms=self.latency_sd_ns / NS_PER_MS,
            anchors_trusted=self.anchors_trusted,
            follow_lag_ms={k: v * 1e3 for k, v in sorted(self.follow_lag_s.items())},
            follow_lag_default_ms=self.follow_lag_default_s * 1e3,
            notes=tuple(self.notes),
        )

    def to_json(self) -> JsonObject:
        """`record` as JSON (the sync summary's)."""
        return self.record().to_json()


def _anchor_ns(evidence: TrialEvidence) -> float | None:
    # recDate is floored to the millisecond: its centre is half a millisecond later.
    if evidence.rec_date_ms is None:
        return None
    return float(evidence.rec_date_ms) * NS_PER_MS + 0.5 * NS_PER_MS


def _motion_start_ns(evidence: TrialEvidence, follow_lag_s: float) -> float | None:
    """The start the trial's motion fit implies with the given follow lag (drift neglected)."""
    if evidence.motion is None:
        return None
    return evidence.motion.t_ref_ns + (follow_lag_s - evidence.motion.s_ref) * NS_PER_S


def _judge_anchors(
    evidences: list[TrialEvidence], anchor_lat: dict[str, float], follow_lag_s: float
) -> tuple[bool, str, str | None]:
    """Whether the recDate anchors share the walker's clock.

    Over enough anchors (`ANCHOR_POOL_MIN`) their spread decides. Fewer cannot show it, so
    they must agree with the motion fits of their trials, which a clock tens of milliseconds
    off does not; an anchor set used on that word alone carries a caveat.

    Returns:
        (trusted, the basis or the reason it is not trusted, a caveat for the warnings or None).
    """
    count = len(anchor_lat)
    median_ms = _median(list(anchor_lat.values()))
    lo, hi = (x / NS_PER_MS for x in ANCHOR_LATENCY_RANGE_NS)
    spread_ms = ANCHOR_SPREAD_NS / NS_PER_MS
    close = [v for v in anchor_lat.values() if abs(v - median_ms) <= spread_ms]
    needed = max(1, math.ceil(0.8 * count))
    if not lo <= median_ms <= hi or len(close) < needed:
        return (
            False,
            (
                f"median {median_ms:.1f} ms after the trigger, {len(close)}/{count} within "
                f"{spread_ms:.0f} ms (the MVN PC's clock is not the walker's)"
            ),
            None,
        )
    if count >= ANCHOR_POOL_MIN:
        nearest = sorted(anchor_lat.values(), key=lambda v: abs(v - median_ms))[:needed]
        spread_sd_ms = float(np.std(nearest, ddof=1))
        if spread_sd_ms <= ANCHOR_POOL_SD_NS / NS_PER_MS:
            return True, f"spread {spread_sd_ms:.1f} ms over {count} trials", None
        return (
            False,
            (
                f"their spread ({spread_sd_ms:.1f} ms over {count} trials) is wider than the "
                f"suit's start jitter ({ANCHOR_POOL_SD_NS / NS_PER_MS:.1f} ms at most)"
            ),
            None,
        )
    few = (
        f"only {count} trial{'s' if count != 1 else ''} with an anchor, too few (< "
        f"{ANCHOR_POOL_MIN}) for their spread to show whether the MVN PC shares the walker's clock"
    )
    versus_motion = {}
    for e in evidences:
        anchor, motion_start = _anchor_ns(e), _motion_start_ns(e, follow_lag_s)
        if e.key in anchor_lat and anchor is not None and motion_start is not None:
            versus_motion[e.key] = (anchor - motion_start) / NS_PER_MS
    if len(versus_motion) < needed:
        return False, f"{few}, and {count - len(versus_motion)} without a motion fit to check", None
    offset_ms = _median(list(versus_motion.values()))
    tolerance_ms = ANCHOR_MOTION_TOLERANCE_NS / NS_PER_MS
    listed = ", ".join(f"{k} {r:+.1f}" for k, r in sorted(versus_motion.items())[:4])
    more = ", ..." if len(versus_motion) > 4 else ""
    measured = (
        f"anchor minus motion-based start {offset_ms:+.1f} ms (median; {listed}{more} ms; "
        f"follow lag {follow_lag_s * 1e3:.0f} ms assumed)"
    )
    if abs(offset_ms) <= tolerance_ms:
        caveat = (
            f"recDate anchors used on the motion fits' word only: {few}; {measured}, within "
            f"{tolerance_ms:.0f} ms"
        )
        return True, f"{count} checked against their motion fits", caveat
    return False, f"{few}, and they disagree with the motion: {measured}", None


def pool_evidence(
    evidences: list[TrialEvidence], *, follow_lag_s: float = DEFAULT_FOLLOW_LAG_S
) -> PooledClock:
    """Estimate the acquisition's constants: trigger latency, anchor trust, follow lags.

    Args:
        evidences: one per trial of the acquisition.
        follow_lag_s: the follow lag assumed when nothing else fixes the absolute latency.

    Returns:
        The pooled constants.
    """
    notes: list[str] = []
    anchor_lat = {
        e.key: (anchor - e.trigger_start_ns) / NS_PER_MS
        for e in evidences
        if (anchor := _anchor_ns(e)) is not None and e.trigger_start_ns is not None
    }
    trusted = False
    latency: float | None = None
    latency_sd = float("nan")
    source = "none"
    if anchor_lat:
        trusted, basis, caveat = _judge_anchors(evidences, anchor_lat, follow_lag_s)
        if caveat is not None:
            notes.append(caveat)
        if trusted:
            median_ms = _median(list(anchor_lat.values()))
            close = [
                v for v in anchor_lat.values() if abs(v - median_ms) <= ANCHOR_SPREAD_NS / NS_PER_MS
            ]
            latency = median_ms * NS_PER_MS
            spread = _mad_sd(close)
            latency_sd = (
                (spread if math.isfinite(spread) else 1.0) * NS_PER_MS / math.sqrt(len(close))
            )
            source = f"recDate anchors: {basis}"
        else:
            notes.append(f"recDate anchors not trusted: {basis}")
    # Start estimates from the trigger (and anchors), to measure the follow lag against.
    starts: dict[str, float] = {}
    for e in evidences:
        anchor = _anchor_ns(e)
        if (
            trusted
            and anchor is not None
            and e.key in anchor_lat
            and abs(anchor_lat[e.key] * NS_PER_MS - (latency or 0.0)) <= ANCHOR_SPREAD_NS
        ):
            starts[e.key] = anchor
            continue
        if latency is not None and e.trigger_start_ns is not None:
            starts[e.key] = e.trigger_start_ns + latency
    lags: dict[str, list[float]] = {}
    for e in evidences:
        if e.motion is not None and e.key in starts:
            lag = (starts[e.key] + e.motion.s_ref * NS_PER_S - e.motion.t_ref_ns) / NS_PER_S
            lags.setdefault(e.subject, []).append(lag)
    follow = {subject: _median(values) for subject, values in lags.items() if len(values) >= 3}
    if latency is None:
        # No anchor: the motion fixes L + f; take f as assumed.
        raw = [
            (e.motion.t_ref_ns - e.motion.s_ref * NS_PER_S - e.trigger_start_ns) / NS_PER_S
            for e in evidences
            if e.motion is not None and e.trigger_start_ns is not None
        ]
        if raw:
            latency = (_median(raw) + follow_lag_s) * NS_PER_S
            spread = _mad_sd(raw)
            latency_sd = (
                (spread if math.isfinite(spread) else 0.005) * NS_PER_S / math.sqrt(len(raw))
            )
            source = f"motion with an assumed follow lag of {follow_lag_s * 1e3:.0f} ms"
            notes.append(
                "no trusted recDate anchor: the absolute latency rests on the assumed follow lag "
                f"of the pelvis behind the walker ({follow_lag_s * 1e3:.0f} ms)"
            )
            follow = {}
    return PooledClock(
        latency_ns=latency,
        latency_source=source,
        latency_sd_ns=latency_sd if math.isfinite(latency_sd) else 0.0,
        anchors_trusted=trusted,
        anchor_latencies_ms=anchor_lat,
        follow_lag_s=follow,
        follow_lag_default_s=follow_lag_s,
        notes=notes,
    )


def _combine(values: list[tuple[float, float]]) -> tuple[float, float]:
    weights = [1.0 / (sd * sd) for _, sd in values]
    total = sum(weights)
    mean = sum(w * v for w, (v, _) in zip(weights, values, strict=True)) / total
    return mean, math.sqrt(1.0 / total)


def solve_trial(evidence: TrialEvidence, pooled: PooledClock) -> ClockSolution:
    """The clock of one trial from its evidence and the acquisition's pooled constants.

    Args:
        evidence: the trial's evidence.
        pooled: from `pool_evidence` over the acquisition.

    Returns:
        The clock model with its method, uncertainty and evidence.

    Raises:
        ClockError: neither trigger, trusted anchor nor walking motion is available.
    """
    warnings: list[str] = []
    motion = evidence.motion
    follow = pooled.follow_lag_s.get(evidence.subject, pooled.follow_lag_default_s)
    starts = _start_candidates(evidence, pooled, follow, warnings)
    start, start_sd, method, exact = _choose_start(evidence, starts, warnings)
    if evidence.trigger_start_ns is None and method != "motion-only":
        warnings.append("no start trigger in the bag")

    # Drift: the motion at s_ref against the start, shrunk to the prior, bounded by the stop.
    ppm, ppm_sd = 0.0, PPM_PRIOR_SD
    ppm_motion: float | None = None
    if motion is not None and method != "motion-only" and motion.s_ref > 5.0:
        measured = start + motion.s_ref * NS_PER_S - follow * NS_PER_S - motion.t_ref_ns
        ppm_motion = measured / (motion.s_ref * NS_PER_S) * 1e6
        ppm_motion_sd = math.hypot(motion.sigma_ns, start_sd) / (motion.s_ref * NS_PER_S) * 1e6
        ppm, ppm_sd = _combine([(0.0, PPM_PRIOR_SD), (ppm_motion, ppm_motion_sd)])
    stop_bounds = stop_bounds_ppm(evidence)
    if stop_bounds is not None:
        ppm = float(np.clip(ppm, *stop_bounds))
    model = ClockModel(
        xsens_start_ns=exact if exact is not None else round(start), xsens_clock_ppm=float(ppm)
    )
    anchor, trigger_start, motion_start = starts.anchor, starts.trigger, starts.motion
    clock_evidence = ClockEvidence(
        trigger_start_ns=evidence.trigger_start_ns,
        trigger_stop_ns=evidence.trigger_stop_ns,
        rec_date_ms=evidence.rec_date_ms,
        anchor_used=bool(starts.anchor_ok),
        trigger_based_start_ns=None if trigger_start is None else round(trigger_start),
        motion_based_start_ns=None if motion_start is None else round(motion_start),
        motion=motion,
        follow_lag_ms=follow * 1e3,
        residuals_ms=_residuals_ms(anchor, trigger_start, motion_start, start),
        ppm_from_motion=ppm_motion,
        ppm_stop_bounds=stop_bounds,
        start_sd_ms=start_sd / NS_PER_MS,
        ppm_sd=ppm_sd,
        pooled=pooled.record(),
        notes=tuple(evidence.notes),
    )
    return ClockSolution(
        model=model,
        method=method,
        start_sd_ms=start_sd / NS_PER_MS,
        ppm_sd=ppm_sd,
        evidence=clock_evidence,
        warnings=warnings + list(pooled.notes),
    )


@dataclass(frozen=True)
class _StartCandidates:
    """The walker time of Xsens frame 0 by each source of evidence (None: not available)."""

    anchor: float | None  # the recDate anchor
    anchor_ok: bool  # trusted and agreeing with the pooled latency
    trigger: float | None  # the start trigger plus the pooled latency
    trigger_sd: float
    motion: float | None  # the motion fit with the follow lag
    motion_sd: float


def _start_candidates(
    evidence: TrialEvidence, pooled: PooledClock, follow: float, warnings: list[str]
) -> _StartCandidates:
    motion = evidence.motion
    anchor = _anchor_ns(evidence)
    anchor_ok = (
        pooled.anchors_trusted
        and anchor is not None
        and evidence.key in pooled.anchor_latencies_ms
        and pooled.latency_ns is not None
        and abs(pooled.anchor_latencies_ms[evidence.key] * NS_PER_MS - pooled.latency_ns)
        <= ANCHOR_SPREAD_NS
    )
    if pooled.anchors_trusted and anchor is not None and not anchor_ok:
        warnings.append("recDate anchor disagrees with the pooled trigger latency; not used")
    trigger_start: float | None = None
    if evidence.trigger_start_ns is not None and pooled.latency_ns is not None:
        trigger_start = evidence.trigger_start_ns + pooled.latency_ns
    trigger_sd = math.hypot(JITTER_SD_NS, pooled.latency_sd_ns)
    motion_start = _motion_start_ns(evidence, follow)
    motion_sd = float("inf")
    if motion is not None:
        motion_sd = math.hypot(motion.sigma_ns, PPM_PRIOR_SD * 1e-6 * motion.s_ref * NS_PER_S)
    return _StartCandidates(
        anchor, bool(anchor_ok), trigger_start, trigger_sd, motion_start, motion_sd
    )


def _choose_start(
    evidence: TrialEvidence, starts: _StartCandidates, warnings: list[str]
) -> tuple[float, float, str, int | None]:
    """(start, its sd, method, the start as an exact integer when one source gives it alone).

    Raises:
        ClockError: neither trigger, trusted anchor nor walking motion is available.
    """
    anchor, trigger_start, motion_start = starts.anchor, starts.trigger, starts.motion
    trigger_sd, motion_sd = starts.trigger_sd, starts.motion_sd
    if starts.anchor_ok and anchor is not None and evidence.rec_date_ms is not None:
        exact = evidence.rec_date_ms * NS_PER_MS + NS_PER_MS // 2
        return anchor, NS_PER_MS / math.sqrt(12.0), "recdate-anchor", exact
    if trigger_start is not None and evidence.trigger_start_ns is not None:
        parts = [(trigger_start, trigger_sd)]
        method = "trigger+pooled-latency"
        if motion_start is not None:
            if abs(motion_start - trigger_start) <= 3 * math.hypot(trigger_sd, motion_sd) + 2e6:
                parts.append((motion_start, motion_sd))
                method = "trigger+pooled-latency+motion"
            else:
                warnings.append(
                    f"motion fit {(motion_start - trigger_start) / NS_PER_MS:+.1f} ms from the "
                    "trigger-based start; not used"
                )
        base = evidence.trigger_start_ns
        offset, start_sd = _combine([(value - base, sd) for value, sd in parts])
        exact = base + round(offset)
        return float(exact), start_sd, method, exact
    if evidence.trigger_start_ns is not None and motion_start is None:
        # Nothing measures the latency (e.g. a folder export without anchors): the trigger alone.
        warnings.append(
            "the Xsens start latency after the trigger is unknown (no recDate anchor, no motion): "
            "assumed 0 ms"
        )
        start_ns = evidence.trigger_start_ns
        return float(start_ns), 40.0 * NS_PER_MS, "trigger-only", start_ns
    if motion_start is not None:
        warnings.append("no start trigger: the Xsens start comes from the motion alone")
        return motion_start, motion_sd, "motion-only", None
    raise ClockError(
        f"cannot align the Xsens clock of {files_of(evidence)}: no start trigger, no "
        "trusted recDate anchor and no walking motion to correlate",
        trial=evidence.key,
    )


def _residuals_ms(
    anchor: float | None, trigger_start: float | None, motion_start: float | None, start: float
) -> StartResiduals:
    """How far apart the sources of the start are (sync.json evidence.residuals_ms)."""
    return StartResiduals(
        anchor_minus_trigger_based=(
            None
            if anchor is None or trigger_start is None
            else (anchor - trigger_start) / NS_PER_MS
        ),
        motion_minus_start=(None if motion_start is None else (motion_start - start) / NS_PER_MS),
        anchor_minus_motion_based=(
            None if anchor is None or motion_start is None else (anchor - motion_start) / NS_PER_MS
        ),
    )
