"""Camera timing from header stamps: ordering, exact and near duplicates, dropped frames."""

from __future__ import annotations

import math
from dataclasses import dataclass, field
from typing import Any

import numpy as np
import numpy.typing as npt
import pandas as pd

from walkit_data.contracts import NS_PER_S

IntArray = npt.NDArray[np.int64]
FloatArray = npt.NDArray[np.float64]

GAP_FACTOR = 1.5  # a stamp step above 1.5 nominal periods means frames were dropped
FAST_PATH_FRACTION = 0.3  # stamp steps within 0.3 periods of whole numbers need no Viterbi


@dataclass
class CameraStream:
    """One camera topic as read from the bag, in bag order.

    Attributes:
        topic: the topic name.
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
    ) -> CameraStream:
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
        table: one row per kept frame in stamp order: t_ns, rx_ns, index, gap_before, duplicate.
        dropped: frame_index -> number of periods missing before it.
        exact_duplicates: messages dropped because they repeat the previous one exactly
            (stamp and bytes), as {"index": n, "t_ns": stamp}.
        near_duplicates: frame_index of kept frames that repeat the previous stamp or bytes.
        non_monotonic: messages (bag order index) whose stamp is earlier than the one before.
        nominal_rate_hz: the configured rate.
        effective_rate_hz: kept frames per second of stamps.
        clock_rate_hz: the camera's own frame rate, fitted to the stamps.
    """

    table: pd.DataFrame
    dropped: dict[int, int]
    exact_duplicates: list[dict[str, int]]
    near_duplicates: list[int]
    non_monotonic: list[int]
    nominal_rate_hz: float
    effective_rate_hz: float
    clock_rate_hz: float
    warnings: list[str] = field(default_factory=list)

    def report(self) -> dict[str, Any]:
        """The sync.json `camera` section for this stream."""
        return {
            "nominal_rate_hz": self.nominal_rate_hz,
            "effective_rate_hz": self.effective_rate_hz,
            "camera_clock_rate_hz": self.clock_rate_hz,
            "frames": len(self.table),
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


def analyse_camera(stream: CameraStream, nominal_rate_hz: float) -> CameraTiming:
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
    table = pd.DataFrame(
        {
            "t_ns": t.astype(np.int64),
            "rx_ns": rx.astype(np.int64),
            "index": index.astype(np.int64),
            "gap_before": gap,
            "duplicate": flagged,
            "nominal_frame": nominal_k,
        }
    )
    dropped = {int(i): int(g) for i, g in enumerate(gap) if g > 0}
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
        table=table,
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

    The camera free-runs at a steady rate, so stamps sit on a line `a + k P` plus jitter. A
    Viterbi pass picks, for every stamp, k among the three numbers nearest the line, strictly
    increasing, minimising the squared residuals plus a price per dropped frame; the line is
    refitted to the numbers found over a window that doubles until it spans the trial (so a
    camera a little off its nominal rate does not drift out of the candidates). Jittery stretches
    (stamps off by more than half a period) thus do not pass for drops.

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
    rel = (t_ns - t_ns[0]).astype(np.float64)
    steps = np.diff(rel)
    single = steps[(steps > 0.5 * period) & (steps < 1.5 * period)]
    if single.size >= 10:
        period = float(np.median(single))
    ratio = steps / period
    naive = np.concatenate([[0.0], np.cumsum(np.maximum(np.rint(ratio), 0.0))])
    if np.all(np.abs(ratio - np.rint(ratio)) < FAST_PATH_FRACTION):
        # Every step is clearly a whole number of periods (a wrong rounding would need a stamp
        # step off by more than 0.7 periods while all others sit within 0.3 of whole numbers):
        # nothing for the Viterbi to decide.
        _, fitted, _ = _fit_line(rel, naive, repeat, period)
        return naive.astype(np.int64), fitted
    end = min(n, 200)
    phase, period, sigma = _fit_line(rel[:end], naive[:end], repeat[:end], period)
    while True:
        end = min(n, 2 * end)
        k = _viterbi(rel[:end], repeat[:end], phase, period, sigma)
        phase, period, sigma = _fit_line(rel[:end], k.astype(np.float64), repeat[:end], period)
        if end == n:
            k = _viterbi(rel, repeat, phase, period, sigma)
            break
    return (k - k[0]).astype(np.int64), period


def _fit_line(
    rel: FloatArray, k: FloatArray, repeat: npt.NDArray[np.bool_], period: float
) -> tuple[float, float, float]:
    keep = ~repeat
    coef = np.array([0.0, period])
    mad = 0.1 * period
    for _ in range(3):
        if keep.sum() < 2:
            break
        design = np.column_stack([np.ones(int(keep.sum())), k[keep]])
        coef, *_ = np.linalg.lstsq(design, rel[keep], rcond=None)
        resid = rel - (coef[0] + coef[1] * k)
        centre = float(np.median(resid[~repeat]))
        mad = float(np.median(np.abs(resid[~repeat] - centre))) + 1.0
        keep = ~repeat & (np.abs(resid - centre) <= max(5.0 * 1.4826 * mad, 0.15 * period))
    fitted = float(coef[1]) if 0.9 * period < coef[1] < 1.1 * period else period
    sigma = max(2.0 * 1.4826 * mad, 1.0e6)
    return float(coef[0]), fitted, sigma


def _viterbi(
    rel: FloatArray, repeat: npt.NDArray[np.bool_], phase: float, period: float, sigma: float
) -> IntArray:
    # Three candidates per stamp; plain Python floats beat numpy on 3-element steps.
    n = rel.size
    price = math.log(200.0)  # drops are rare: about 1 in 200 frames
    centre = np.rint((rel - phase) / period).astype(np.int64)
    cand = (centre[:, None] + np.array([-1, 0, 1], dtype=np.int64)[None, :]).tolist()
    costs = (((rel[:, None] - phase - period * np.asarray(cand)) / sigma) ** 2 / 2.0).tolist()
    flags = repeat.tolist()
    inf = math.inf
    total = list(costs[0])
    back = [[0, 0, 0] for _ in range(n)]
    for i in range(1, n):
        now, before, here = cand[i], cand[i - 1], costs[i]
        new_total = [inf, inf, inf]
        links = back[i]
        for a in range(3):
            best, arg = inf, 0
            for b in range(3):
                step = now[a] - before[b]
                if flags[i]:
                    if step != 0:
                        continue
                    value = total[b]
                elif step >= 1:
                    value = total[b] + price * (step - 1)
                else:
                    continue
                if value < best:
                    best, arg = value, b
            links[a] = arg
            new_total[a] = best + (0.0 if flags[i] else here[a])
        if min(new_total) == inf:  # a stamp far off the line: restart the chain here
            new_total = list(here)
        total = new_total
    choice = [0] * n
    choice[-1] = int(np.argmin(total))
    for i in range(n - 1, 0, -1):
        choice[i - 1] = back[i][choice[i]]
    return np.asarray([cand[i][choice[i]] for i in range(n)], dtype=np.int64)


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
