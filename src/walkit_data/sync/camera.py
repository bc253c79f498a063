"""Camera timing from header stamps: ordering, exact and near duplicates, dropped frames."""

from __future__ import annotations

import math
import warnings
from dataclasses import dataclass, field
from typing import Any

import numpy as np
import numpy.typing as npt

from walkit_data.contracts import NS_PER_S

IntArray = npt.NDArray[np.int64]
FloatArray = npt.NDArray[np.float64]


@dataclass
class CameraMessages:
    """One camera's messages in arrival order, as the timing analysis reads them.

    A bag topic's messages, or a WALKit export's frames (stamps stand in for receive times).

    Attributes:
        topic: the topic name (a role, "rgb" / "depth", for an export).
        stamp_ns: header.stamp of each message.
        rx_ns: bag receive time of each message.
        index: n-th message on the topic (the FrameReader locator).
        digest: a checksum of each message's bytes after its header (duplicate content).
    """

    topic: str
    stamp_ns: IntArray
    rx_ns: IntArray
    index: IntArray
    digest: npt.NDArray[np.uint64]

    @classmethod
    def from_lists(
        cls, topic: str, stamp: list[int], rx: list[int], index: list[int], digest: list[int]
    ) -> CameraMessages:
        """Build from per-message lists gathered while streaming a bag."""
        return cls(
            topic,
            np.asarray(stamp, dtype=np.int64),
            np.asarray(rx, dtype=np.int64),
            np.asarray(index, dtype=np.int64),
            np.asarray(digest, dtype=np.uint64),
        )

    def __len__(self) -> int:
        return int(self.stamp_ns.size)


@dataclass
class CameraTiming:
    """The timing analysis of one camera stream.

    Attributes:
        columns: one value per kept frame in stamp order: t_ns, rx_ns, index, gap_before,
            duplicate, nominal_frame.
        dropped: frame_index -> number of periods missing before it.
        exact_duplicates: messages dropped because they repeat the previous one exactly
            (stamp and bytes), as {"index": n, "t_ns": stamp}.
        near_duplicates: frame_index of kept frames that repeat the previous stamp or bytes.
        non_monotonic: messages (bag order index) whose stamp is earlier than the one before.
        nominal_rate_hz: the configured rate.
        effective_rate_hz: kept frames per second of stamps.
        clock_rate_hz: the camera's own frame rate, fitted to the stamps.
    """

    columns: dict[str, npt.NDArray[Any]]
    dropped: dict[int, int]
    exact_duplicates: list[dict[str, int]]
    near_duplicates: list[int]
    non_monotonic: list[int]
    nominal_rate_hz: float
    effective_rate_hz: float
    clock_rate_hz: float
    warnings: list[str] = field(default_factory=list)

    def __len__(self) -> int:
        return int(self.columns["t_ns"].size)

    def report(self) -> dict[str, Any]:
        """The sync.json `camera` section for this stream."""
        return {
            "nominal_rate_hz": self.nominal_rate_hz,
            "effective_rate_hz": self.effective_rate_hz,
            "camera_clock_rate_hz": self.clock_rate_hz,
            "frames": len(self),
            "dropped_frames": [
                {"frame_index": index, "missing": missing}
                for index, missing in sorted(self.dropped.items())
            ],
            "dropped_total": int(sum(self.dropped.values())),
            "duplicated_frames": {
                "exact_removed": self.exact_duplicates,
                "kept_flagged": self.near_duplicates,
            },
            "non_monotonic": self.non_monotonic,
        }


def analyse_camera(stream: CameraMessages, nominal_rate_hz: float) -> CameraTiming:
    """Order frames by stamp, drop exact repeats, flag near repeats, count dropped frames.

    Args:
        stream: the topic's messages in bag order.
        nominal_rate_hz: the camera's configured frame rate.

    Returns:
        The timing analysis; `table` has one row per kept frame.
    """
    warnings: list[str] = []
    stamps = stream.stamp_ns
    backwards = np.flatnonzero(np.diff(stamps) < 0) + 1 if stamps.size > 1 else np.empty(0, int)
    non_monotonic = [int(i) for i in stream.index[backwards]]
    if non_monotonic:
        warnings.append(
            f"{stream.topic}: {len(non_monotonic)} stamps earlier than the previous message; "
            "frames reordered by stamp"
        )
    order = np.argsort(stamps, kind="stable")
    t = stamps[order]
    rx = stream.rx_ns[order]
    index = stream.index[order]
    digest = stream.digest[order]

    same_t = np.zeros(t.size, dtype=bool)
    same_d = np.zeros(t.size, dtype=bool)
    if t.size > 1:
        same_t[1:] = t[1:] == t[:-1]
        same_d[1:] = digest[1:] == digest[:-1]
    exact = same_t & same_d
    exact_list = [
        {"index": int(i), "t_ns": int(s)} for i, s in zip(index[exact], t[exact], strict=True)
    ]
    keep = ~exact
    t, rx, index = t[keep], rx[keep], index[keep]
    flagged = (same_t | same_d)[keep]

    nominal_k, period_ns = assign_nominal_frames(t, same_t[keep], nominal_rate_hz)
    gap = np.zeros(t.size, dtype=np.int32)
    if t.size > 1:
        gap[1:] = np.maximum(np.diff(nominal_k) - 1, 0).astype(np.int32)
    columns: dict[str, npt.NDArray[Any]] = {
        "t_ns": t.astype(np.int64),
        "rx_ns": rx.astype(np.int64),
        "index": index.astype(np.int64),
        "gap_before": gap,
        "duplicate": np.asarray(flagged, dtype=bool),
        "nominal_frame": nominal_k,
    }
    where = np.flatnonzero(gap > 0)
    dropped = {int(i): int(g) for i, g in zip(where, gap[where], strict=True)}
    near = [int(i) for i in np.flatnonzero(flagged)]
    span_s = (int(t[-1]) - int(t[0])) / NS_PER_S if t.size > 1 else 0.0
    effective = (t.size - 1) / span_s if span_s > 0 else 0.0
    if exact_list:
        warnings.append(f"{stream.topic}: {len(exact_list)} exact duplicate messages removed")
    if dropped:
        warnings.append(
            f"{stream.topic}: {sum(dropped.values())} frames dropped in {len(dropped)} gaps"
        )
    return CameraTiming(
        columns=columns,
        dropped=dropped,
        exact_duplicates=exact_list,
        near_duplicates=near,
        non_monotonic=non_monotonic,
        nominal_rate_hz=float(nominal_rate_hz),
        effective_rate_hz=float(effective),
        clock_rate_hz=float(NS_PER_S / period_ns),
        warnings=warnings,
    )


def assign_nominal_frames(
    t_ns: IntArray, repeat: npt.NDArray[np.bool_], nominal_rate_hz: float
) -> tuple[IntArray, float]:
    """The camera's own frame number of each stamp: dropped frames are the numbers missing.

    The camera free-runs, so its stamps sit on a grid `a + k P` (plus a slow wander of the camera
    clock against the walker's) with jitter. A dropped frame leaves its slot `k` empty but moves
    no other stamp, so the grid is fitted to the stamps themselves, not to the gaps between them:

    1. the phase of the stamps modulo the period, averaged (circular mean) over blocks of 16
       frames, is followed along the trial: it gives the slot of every stamp, the period (from
       how fast the phase turns) and the wander, and a block of heavy jitter, whose mean
       phase is meaningless, is bridged by interpolation instead of followed;
    2. the grid: a least-squares line through the stamps within a quarter period of their slot,
       plus the median wander of blocks of 64 frames around it;
    3. each stamp takes its nearest slot when that is unambiguous (small residual, small local
       jitter, slots strictly increasing); the others (a stamp-jitter burst, where a late stamp
       followed by an early one looks like a gap) are placed by dynamic programming between the
       unambiguous stamps around them: strictly increasing slots minimising the squared
       residuals, scaled by the local jitter, plus a price per dropped frame. The number of
       drops between two unambiguous stamps is thus fixed by their slots, whatever the jitter
       between them.

    Args:
        t_ns: sorted stamps (exact duplicates removed).
        repeat: stamps equal to the previous one (they share its number).
        nominal_rate_hz: the configured rate.

    Returns:
        The frame numbers (first = 0) and the fitted period in ns.
    """
    n = t_ns.size
    period = NS_PER_S / nominal_rate_hz
    if n < 2:
        return np.zeros(n, dtype=np.int64), period
    own = ~np.asarray(repeat, dtype=bool)
    own[0] = True
    x = (t_ns[own] - t_ns[0]).astype(np.float64)
    if x.size < 2:
        return np.zeros(n, dtype=np.int64), period
    steps = np.diff(x)
    single = steps[(steps > 0.5 * period) & (steps < 1.5 * period)]
    if single.size >= 10:
        period = float(np.median(single))
    k, curve, period = _follow_phase(x, period)
    resid = x - curve - period * k
    clear = np.abs(resid) <= CLEAR_RESIDUAL * period  # for the line: a burst only adds noise
    phase, period = _line(x, k, clear, period)
    wander = _wander(x - phase - period * k, clear)
    line = phase + wander
    k = k + np.rint((x - line - period * k) / period).astype(np.int64)
    resid = x - line - period * k
    scale = _local_scale(resid)
    clear = _clear(resid, scale, period)
    crowded = np.flatnonzero(np.diff(k) < 1)
    clear[crowded] = False
    clear[crowded + 1] = False
    if not clear.all():
        _place_unclear(x, line, period, k, clear, scale)
    own_k = k - k[0]
    position = np.cumsum(own) - 1  # repeats share the number of the stamp before them
    return own_k[position].astype(np.int64), period


CLEAR_RESIDUAL = 0.25  # a stamp within a quarter period of its slot...
CLEAR_SCALE = 0.15  # ...where the local jitter scale is under 0.15 period takes that slot
DROP_PRICE = math.log(200.0)  # drops are rare: about 1 in 200 frames
_PHASE_BLOCK = 16  # frames per block of the phase follower
_PHASE_CLEAR = 0.8  # mean resultant length of a block whose phase is followed (jitter < P/10)
_PHASE_NEIGHBOURS = 3  # blocks each side a block's phase is compared with
_PHASE_ODD = 0.125  # of a period: a block this far from its neighbours' median is not followed
_WANDER_BLOCK = 64  # frames per block of the wander estimate
_SCALE_HALF = 8  # half width of the local jitter scale window


def _follow_phase(x: FloatArray, period: float) -> tuple[IntArray, FloatArray, float]:
    """Slots from the stamps' phase followed block by block: (k, offset of each stamp, period)."""
    n = x.size
    starts = np.arange(0, n, _PHASE_BLOCK)
    counts = np.diff(np.append(starts, n)).astype(np.float64)
    centres = np.add.reduceat(x, starts) / counts

    def blocks(p: float) -> tuple[FloatArray, FloatArray]:
        turns = x / p
        z = np.exp(2j * math.pi * (turns - np.rint(turns)))
        mean = np.add.reduceat(z, starts) / counts
        return np.abs(mean), np.angle(mean)

    length, angle = blocks(period)
    good = _clear_blocks(length)
    pairs = good[1:] & good[:-1]
    if pairs.sum() >= 3:
        # how fast the phase turns: the period's error, from neighbouring blocks only
        turn = np.angle(np.exp(1j * (angle[1:] - angle[:-1])))[pairs]
        rate = turn / (2.0 * math.pi) * period / np.diff(centres)[pairs]
        period *= 1.0 + float(np.median(rate))
        length, angle = blocks(period)
        good = _clear_blocks(length)
    for _ in range(3):
        # a block whose phase disagrees with its neighbours' (the edge of a burst) is bridged
        chosen = np.flatnonzero(good)
        offset = np.unwrap(angle[chosen]) / (2.0 * math.pi) * period
        if chosen.size < 2 * _PHASE_NEIGHBOURS + 1:
            break
        padded = np.pad(offset, _PHASE_NEIGHBOURS, mode="edge")
        windows = np.lib.stride_tricks.sliding_window_view(padded, 2 * _PHASE_NEIGHBOURS + 1)
        odd = np.abs(offset - np.median(windows, axis=1)) > _PHASE_ODD * period
        if not odd.any() or odd.all():
            break
        good[chosen[odd]] = False
    chosen = np.flatnonzero(good)
    offset = np.unwrap(angle[chosen]) / (2.0 * math.pi) * period
    curve = np.asarray(np.interp(x, centres[chosen], offset), dtype=np.float64)
    k = np.rint((x - curve) / period).astype(np.int64)
    return k, curve, period


def _clear_blocks(length: FloatArray) -> npt.NDArray[np.bool_]:
    """Blocks whose mean phase is followed: a resultant length near that of the quiet blocks."""
    threshold = min(_PHASE_CLEAR, max(0.5, 0.9 * float(np.median(length))))
    good = length >= threshold
    if not good.any():
        good = length >= 0.5 * float(length.max())
    return np.asarray(good, dtype=bool)


def _clear(resid: FloatArray, scale: FloatArray, period: float) -> npt.NDArray[np.bool_]:
    return np.asarray(
        (np.abs(resid) <= CLEAR_RESIDUAL * period) & (scale <= CLEAR_SCALE * period), dtype=bool
    )


def _line(
    x: FloatArray, k: IntArray, clear: npt.NDArray[np.bool_], period: float
) -> tuple[float, float]:
    """Least-squares line `x = a + P k` through the unambiguous stamps."""
    if clear.sum() >= 2 and np.ptp(k[clear]) > 0:
        kk = k[clear].astype(np.float64)
        xx = x[clear]
        k_mean, x_mean = float(kk.mean()), float(xx.mean())
        dk = kk - k_mean
        slope = float(dk @ (xx - x_mean)) / float(dk @ dk)
        if 0.9 * period < slope < 1.1 * period:
            return x_mean - slope * k_mean, slope
    return float(np.median(x - period * k)), period


def _wander(resid: FloatArray, clear: npt.NDArray[np.bool_]) -> FloatArray:
    """Slow wander of the stamps around the line: block medians of the clear residuals."""
    n = resid.size
    if n < 2 * _WANDER_BLOCK or clear.sum() < _WANDER_BLOCK:
        return np.zeros(n)
    blocks = n // _WANDER_BLOCK
    cut = blocks * _WANDER_BLOCK
    # the last block takes the frames left over
    values = np.where(clear, resid, np.nan)
    body = values[:cut].reshape(blocks, _WANDER_BLOCK)
    last = values[(blocks - 1) * _WANDER_BLOCK :]
    counts = np.sum(~np.isnan(body), axis=1)
    counts[-1] = int(np.sum(~np.isnan(last)))
    with np.errstate(all="ignore"), warnings.catch_warnings():
        warnings.simplefilter("ignore", RuntimeWarning)  # an all-unclear block: NaN, dropped
        medians = np.nanmedian(body, axis=1)
        medians[-1] = np.nanmedian(last) if counts[-1] else np.nan
    centres = (np.arange(blocks) + 0.5) * _WANDER_BLOCK - 0.5
    centres[-1] = 0.5 * ((blocks - 1) * _WANDER_BLOCK + n - 1)
    usable = counts >= 8
    if usable.sum() < 2:
        return np.zeros(n)
    return np.asarray(np.interp(np.arange(n), centres[usable], medians[usable]), np.float64)


def _local_scale(resid: FloatArray) -> FloatArray:
    """Robust jitter scale around each stamp (1.4826 MAD of the residuals within +-8 frames)."""
    n = resid.size
    width = 2 * _SCALE_HALF + 1
    if n < width:
        mad = float(np.median(np.abs(resid - np.median(resid))))
        return np.full(n, 1.4826 * mad)
    padded = np.pad(np.abs(resid), _SCALE_HALF, mode="edge")
    windows = np.lib.stride_tricks.sliding_window_view(padded, width)
    return np.asarray(1.4826 * np.median(windows, axis=1), dtype=np.float64)


def _place_unclear(
    x: FloatArray,
    line: FloatArray,
    period: float,
    k: IntArray,
    clear: npt.NDArray[np.bool_],
    scale: FloatArray,
) -> None:
    """Re-place, in `k`, every run of unclear stamps between the clear stamps around it.

    A run is widened by a few frames each side (the edge of a jitter burst has stamps that look
    clear on the wrong slot) and solved with one clear stamp at each end as its anchor.
    """
    n = x.size
    unclear = ~clear
    if unclear.any():
        reach = np.convolve(unclear.astype(np.int8), np.ones(2 * _MARGIN + 1, np.int8), "same")
        unclear = reach > 0
    edges = np.flatnonzero(np.diff(np.concatenate([[0], unclear.astype(np.int8), [0]])))
    floor = max(float(np.median(scale[~unclear])) if (~unclear).any() else 0.0, 0.5e6)
    for first, end in zip(edges[::2], edges[1::2], strict=True):
        lo = max(first - 1, 0)
        hi = min(end + 1, n)
        idx = np.arange(lo, hi)
        inner = np.zeros(idx.size, dtype=bool)
        inner[first - lo : end - lo] = True
        sigma = max(float(np.median(scale[first:end])), floor)
        chosen = k[idx]
        for _ in range(2):
            sigmas = np.where(inner, sigma, floor)
            chosen = _dp(x[idx] - line[idx], period, k[idx], sigmas)
            resid = (x[idx] - line[idx] - period * chosen)[inner]
            sigma = max(float(np.sqrt(np.mean(resid**2))), floor)
        k[idx] = chosen


_MARGIN = 4  # frames added to each side of an unclear run


def _dp(y: FloatArray, period: float, nearest: IntArray, sigma: FloatArray) -> IntArray:
    """Strictly increasing slots minimising squared residuals plus a price per dropped frame.

    Args:
        y: stamps relative to the grid's offset (ns).
        period: the grid period.
        nearest: each stamp's nearest slot; candidates are within two slots of it.
        sigma: each stamp's jitter scale.
    """
    m = y.size
    offsets = (-2, -1, 0, 1, 2)
    cand = [[int(nearest[i]) + o for o in offsets] for i in range(m)]
    cost = [
        [((float(y[i]) - period * c) / float(sigma[i])) ** 2 / 2.0 for c in cand[i]]
        for i in range(m)
    ]
    inf = math.inf
    total = list(cost[0])
    back: list[list[int]] = [[0] * len(offsets)]
    for i in range(1, m):
        now, before, here = cand[i], cand[i - 1], cost[i]
        new_total: list[float] = []
        links: list[int] = []
        for a, slot in enumerate(now):
            best, arg = inf, 0
            for b, prior in enumerate(before):
                gap = slot - prior
                if gap < 1:
                    continue
                value = total[b] + DROP_PRICE * (gap - 1)
                if value < best:
                    best, arg = value, b
            new_total.append(best + here[a])
            links.append(arg)
        total = new_total
        back.append(links)
    if min(total) == inf:  # cannot happen for sorted stamps; keep the nearest slots
        return nearest.copy()
    choice = int(np.argmin(total))
    out = np.empty(m, dtype=np.int64)
    for i in range(m - 1, -1, -1):
        out[i] = cand[i][choice]
        choice = back[i][choice]
    return out


def match_nearest(t_ns: IntArray, other_ns: IntArray, tolerance_ns: int) -> npt.NDArray[np.int64]:
    """For each time, the position of the nearest `other` time within tolerance, else -1.

    Args:
        t_ns: sorted query times.
        other_ns: sorted candidate times.
        tolerance_ns: largest accepted distance.

    Returns:
        Positions into `other_ns`, -1 where nothing is close enough.
    """
    if other_ns.size == 0:
        return np.full(t_ns.size, -1, dtype=np.int64)
    right = np.searchsorted(other_ns, t_ns, side="left")
    left = np.clip(right - 1, 0, other_ns.size - 1)
    right = np.clip(right, 0, other_ns.size - 1)
    pick = np.where(np.abs(other_ns[left] - t_ns) <= np.abs(other_ns[right] - t_ns), left, right)
    close = np.abs(other_ns[pick] - t_ns) <= tolerance_ns
    return np.where(close, pick, -1).astype(np.int64)
