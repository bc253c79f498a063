"""Gait events from Xsens foot contacts: heel strikes, toe offs, dropouts, and their evaluation.

Everything here is a pure function over numpy arrays on the walker clock (int64 ns), at the
Xsens rate. Contacts are int8 columns lh, lt, rh, rt: 1 contact, 0 none, -1 no sample.
"""

from __future__ import annotations

import itertools
from dataclasses import dataclass

import numpy as np
import numpy.typing as npt
import pandas as pd

from walkit_data.contracts import NS_PER_S

IntArray = npt.NDArray[np.int64]
Int8Array = npt.NDArray[np.int8]
BoolArray = npt.NDArray[np.bool_]
FloatArray = npt.NDArray[np.float64]

FEET: tuple[str, str] = ("L", "R")
EVENT_COLUMNS: tuple[str, ...] = ("foot", "event", "t_ns", "sample")
DROPOUT_COLUMNS: tuple[str, ...] = ("kind", "start_ns", "end_ns", "start_sample", "end_sample")


@dataclass(frozen=True)
class GaitParameters:
    """Parameters of event detection; visible in reports.

    Attributes:
        debounce_s: contact runs (of 1 or of 0) shorter than this are flicker (`debounce`); at
            60 Hz 4 samples, so that MVN's 1-3 frame flicker never counts as settled.
        dropout_min_s: all-zero runs at least this long are dropouts (walking never has a
            flight phase, so a long all-zero run is the suit, not the person).
        frozen_min_s: all-one runs at least this long while the walker moves are frozen contacts.
        stride_min_s: shortest plausible stride (same foot HS to HS).
        stride_max_s: longest plausible stride while walking.
        edge_guard_s: events this close to a dropout edge are artefacts of the dropout.
    """

    debounce_s: float = 0.075
    dropout_min_s: float = 0.1
    frozen_min_s: float = 1.5
    stride_min_s: float = 0.25
    stride_max_s: float = 2.25
    edge_guard_s: float = 0.04


def runs(values: npt.NDArray[np.generic]) -> tuple[IntArray, IntArray, npt.NDArray[np.generic]]:
    """Run-length encoding of a 1-D array.

    Args:
        values: any 1-D array.

    Returns:
        (starts, ends, run values), `ends` exclusive.
    """
    n = len(values)
    if n == 0:
        empty = np.zeros(0, dtype=np.int64)
        return empty, empty, values[:0]
    change = np.flatnonzero(values[1:] != values[:-1]) + 1
    starts = np.concatenate(([0], change)).astype(np.int64)
    ends = np.concatenate((change, [n])).astype(np.int64)
    return starts, ends, values[starts]


def debounce(contact: Int8Array, min_samples: int) -> Int8Array:
    """Remove contact flicker, keeping every change where it began (leading edge).

    A run of 0 or 1 at least `min_samples` long is settled; the short runs between two settled
    runs are flicker. Between two settled runs of the same value they take that value (a brief
    false contact in swing, a brief loss in stance); between two of different values the change
    happened where the first settled run ended, and the flicker after it is the contact
    settling (MVN's heel bouncing at a heel strike, the toe re-touching after a toe off), so
    the event stays at its first sample. Runs of -1 (no sample) are kept as they are and never
    absorb or spread; short runs at the recording's ends or next to missing samples are kept,
    because nothing says what they hide.

    Args:
        contact: one contact channel (1, 0, -1).
        min_samples: shortest settled run.

    Returns:
        The debounced channel (a new array).
    """
    out = contact.astype(np.int8, copy=True)
    if min_samples <= 1 or len(out) == 0:
        return out
    starts, ends, run_values = runs(out)
    values = run_values.astype(np.int64)
    settled = np.flatnonzero((ends - starts >= min_samples) | (values < 0))
    for a, b in itertools.pairwise(settled):
        if b == a + 1 or values[a] < 0 or values[b] < 0:
            continue
        out[ends[a] : starts[b]] = values[b]
    return out


def merge_short_runs(values: Int8Array, min_samples: int) -> Int8Array:
    """Runs shorter than `min_samples` between two runs of the same valid value take it.

    (Foot-motion stillness; contact channels use `debounce`.)
    """
    out = values.astype(np.int8, copy=True)
    if min_samples <= 1 or len(out) == 0:
        return out
    starts, ends, run_values = runs(out)
    for i in range(len(starts)):
        if run_values[i] < 0 or ends[i] - starts[i] >= min_samples:
            continue
        if (
            0 < i < len(starts) - 1
            and run_values[i - 1] == run_values[i + 1]
            and run_values[i - 1] >= 0
        ):
            out[starts[i] : ends[i]] = run_values[i - 1]
    return out


def change_time(t_ns: IntArray, sample: IntArray) -> IntArray:
    """When a contact changed: midway between the last sample before and the first after it.

    The change happened somewhere between the two samples; the midpoint is the unbiased
    estimate (the first new sample alone would be half a sample late on average).

    Args:
        t_ns: sample times.
        sample: indices of the first sample in the new state (>= 1).

    Returns:
        int64 times.
    """
    sample = np.asarray(sample, dtype=np.int64)
    before = t_ns[np.clip(sample - 1, 0, None)]
    return np.asarray(before + (t_ns[sample] - before) // 2, dtype=np.int64)


def _onsets(channel: Int8Array) -> IntArray:
    return (np.flatnonzero((channel[1:] == 1) & (channel[:-1] == 0)) + 1).astype(np.int64)


def _offsets(channel: Int8Array) -> IntArray:
    # The event time is the first sample without contact.
    return (np.flatnonzero((channel[1:] == 0) & (channel[:-1] == 1)) + 1).astype(np.int64)


def find_dropouts(
    t_ns: IntArray,
    contacts: Int8Array,
    moving: BoolArray | None = None,
    params: GaitParameters | None = None,
) -> pd.DataFrame:
    """Find where the foot contacts cannot be trusted.

    Args:
        t_ns: sample times (walker clock).
        contacts: (n, 4) lh, lt, rh, rt.
        moving: per sample, whether the person or walker is in motion (frozen `1 1 1 1` is only
            implausible then); None disables the frozen check.
        params: detection parameters.

    Returns:
        DataFrame with columns kind ("zeros" | "frozen" | "missing"), start_ns, end_ns,
        start_sample, end_sample (exclusive), sorted by start.
    """
    p = params or GaitParameters()
    rate = _rate_hz(t_ns)
    rows: list[tuple[str, int, int]] = []
    if len(t_ns) == 0:
        return _dropout_frame(rows, t_ns)
    missing: BoolArray = np.asarray((contacts < 0).any(axis=1), dtype=bool)
    zeros: BoolArray = np.asarray((contacts == 0).all(axis=1), dtype=bool)
    ones: BoolArray = np.asarray((contacts == 1).all(axis=1), dtype=bool)
    checks: list[tuple[str, BoolArray, float]] = [
        ("missing", missing, 0.0),
        ("zeros", zeros, p.dropout_min_s),
    ]
    for kind, mask, min_s in checks:
        starts, ends, values = runs(mask)
        min_samples = max(1, round(min_s * rate))
        for s, e, v in zip(starts, ends, values, strict=True):
            if v and e - s >= min_samples:
                rows.append((kind, int(s), int(e)))
    if moving is not None:
        rows += _frozen_runs(ones, moving, p, rate)
    return _dropout_frame(rows, t_ns)


def _frozen_runs(
    ones: BoolArray, moving: BoolArray, p: GaitParameters, rate: float
) -> list[tuple[str, int, int]]:
    # An all-one run is frozen when it lasts long AND a good part of it happens while moving:
    # standing still before and after the walk is legitimately 1 1 1 1.
    out: list[tuple[str, int, int]] = []
    starts, ends, values = runs(ones)
    min_samples = max(1, round(p.frozen_min_s * rate))
    for s, e, v in zip(starts, ends, values, strict=True):
        if not v:
            continue
        moving_samples = int(moving[s:e].sum())
        if moving_samples >= min_samples:
            # Report the part that overlaps motion (the standing part is fine).
            idx = np.flatnonzero(moving[s:e])
            out.append(("frozen", int(s + idx[0]), int(s + idx[-1] + 1)))
    return out


def _dropout_frame(rows: list[tuple[str, int, int]], t_ns: IntArray) -> pd.DataFrame:
    rows = sorted(rows, key=lambda r: r[1])
    n = len(t_ns)
    period = int(np.median(np.diff(t_ns))) if n > 1 else 0
    return pd.DataFrame(
        {
            "kind": pd.Series([r[0] for r in rows], dtype="string"),
            "start_ns": np.array([t_ns[r[1]] for r in rows], dtype=np.int64),
            "end_ns": np.array(
                [t_ns[r[2]] if r[2] < n else t_ns[-1] + period for r in rows], dtype=np.int64
            ),
            "start_sample": np.array([r[1] for r in rows], dtype=np.int64),
            "end_sample": np.array([r[2] for r in rows], dtype=np.int64),
        }
    )


def _rate_hz(t_ns: IntArray) -> float:
    if len(t_ns) < 2:
        return 60.0
    return float(NS_PER_S / np.median(np.diff(t_ns)))


def detect_events(
    t_ns: IntArray,
    contacts: Int8Array,
    dropouts: pd.DataFrame | None = None,
    params: GaitParameters | None = None,
) -> pd.DataFrame:
    """Heel strikes (heel contact onsets) and toe offs (toe contact offsets) per foot.

    Contacts are debounced first; events inside a dropout, or within `edge_guard_s` of one, are
    discarded (a dropout's edges make false onsets and offsets).

    Args:
        t_ns: sample times (walker clock), increasing.
        contacts: (n, 4) lh, lt, rh, rt.
        dropouts: from `find_dropouts`; None finds the all-zero and missing runs itself.
        params: detection parameters.

    Returns:
        DataFrame foot ("L"|"R"), event ("HS"|"TO"), t_ns, sample; sorted by time.
    """
    p = params or GaitParameters()
    rate = _rate_hz(t_ns)
    if dropouts is None:
        dropouts = find_dropouts(t_ns, contacts, None, p)
    min_samples = max(1, round(p.debounce_s * rate))
    bad = np.zeros(len(t_ns), dtype=bool)
    guard = max(1, round(p.edge_guard_s * rate))
    for s, e in zip(dropouts["start_sample"], dropouts["end_sample"], strict=True):
        bad[max(0, int(s) - guard) : min(len(t_ns), int(e) + guard)] = True
    feet: list[str] = []
    kinds: list[str] = []
    samples: list[IntArray] = []
    for foot, heel_col, toe_col in (("L", 0, 1), ("R", 2, 3)):
        heel = debounce(contacts[:, heel_col], min_samples)
        toe = debounce(contacts[:, toe_col], min_samples)
        for kind, idx in (("HS", _onsets(heel)), ("TO", _offsets(toe))):
            idx = idx[~bad[idx]]
            samples.append(idx)
            feet.extend([foot] * len(idx))
            kinds.extend([kind] * len(idx))
    sample = np.concatenate(samples) if samples else np.zeros(0, dtype=np.int64)
    frame = pd.DataFrame(
        {
            "foot": pd.Series(feet, dtype="string"),
            "event": pd.Series(kinds, dtype="string"),
            "t_ns": change_time(t_ns, sample),
            "sample": sample.astype(np.int64),
        }
    )
    return frame.sort_values(["t_ns", "foot", "event"], kind="stable").reset_index(drop=True)


def heel_offs(
    t_ns: IntArray, contacts: Int8Array, bad: BoolArray, params: GaitParameters | None = None
) -> IntArray:
    """Times of heel contact offsets (either foot), debounced, outside `bad` samples.

    Args:
        t_ns: sample times.
        contacts: (n, 4) lh, lt, rh, rt.
        bad: samples to ignore (dropouts and their guard).
        params: detection parameters.

    Returns:
        Sorted int64 times (midway between the samples around each change).
    """
    p = params or GaitParameters()
    min_samples = max(1, round(p.debounce_s * _rate_hz(t_ns)))
    out = []
    for col in (0, 2):
        idx = _offsets(debounce(contacts[:, col], min_samples))
        out.append(idx[~bad[idx]])
    idx = np.sort(np.concatenate(out)) if out else np.zeros(0, dtype=np.int64)
    return change_time(t_ns, idx)


def stride_anomalies(
    events: pd.DataFrame, walking: tuple[int, int] | None, params: GaitParameters | None = None
) -> pd.DataFrame:
    """Strides (HS to next HS of the same foot) outside the plausible range while walking.

    Args:
        events: from `detect_events`.
        walking: (start_ns, end_ns) of the walking part; strides outside it are not judged.
        params: detection parameters.

    Returns:
        DataFrame foot, start_ns, end_ns, stride_s of the implausible strides.
    """
    p = params or GaitParameters()
    rows: list[tuple[str, int, int, float]] = []
    for foot in FEET:
        hs = np.sort(events.loc[(events["foot"] == foot) & (events["event"] == "HS"), "t_ns"])
        hs = np.asarray(hs, dtype=np.int64)
        for a, b in itertools.pairwise(hs):
            if walking is not None and (a < walking[0] or b > walking[1]):
                continue
            stride = (b - a) / NS_PER_S
            if stride < p.stride_min_s or stride > p.stride_max_s:
                rows.append((foot, int(a), int(b), float(stride)))
    return pd.DataFrame(
        {
            "foot": pd.Series([r[0] for r in rows], dtype="string"),
            "start_ns": np.array([r[1] for r in rows], dtype=np.int64),
            "end_ns": np.array([r[2] for r in rows], dtype=np.int64),
            "stride_s": np.array([r[3] for r in rows], dtype=np.float64),
        }
    )


@dataclass(frozen=True)
class EventMatch:
    """Result of matching detected events against true ones (gaitmap style)."""

    tp: int
    fp: int
    fn: int
    errors_ns: IntArray  # detected - true, for each true positive

    @property
    def precision(self) -> float:
        return self.tp / (self.tp + self.fp) if self.tp + self.fp else 1.0

    @property
    def recall(self) -> float:
        return self.tp / (self.tp + self.fn) if self.tp + self.fn else 1.0

    @property
    def f1(self) -> float:
        p, r = self.precision, self.recall
        return 2 * p * r / (p + r) if p + r else 0.0


def match_times(truth_ns: IntArray, detected_ns: IntArray, tolerance_ns: int) -> EventMatch:
    """One-to-one matching of detected to true times within a tolerance.

    Pairs are taken greedily in order of increasing distance, each true and each detected event
    used at most once: the same result as an optimal assignment for 1-D events when the
    tolerance is below half the spacing of events, and never worse than nearest-neighbour.

    Args:
        truth_ns: true event times.
        detected_ns: detected event times.
        tolerance_ns: largest |detected - true| that still matches.

    Returns:
        EventMatch with tp, fp, fn and the signed errors of the matches.
    """
    truth = np.sort(np.asarray(truth_ns, dtype=np.int64))
    det = np.sort(np.asarray(detected_ns, dtype=np.int64))
    if len(truth) == 0 or len(det) == 0:
        return EventMatch(0, len(det), len(truth), np.zeros(0, dtype=np.int64))
    # Candidate pairs: each detection against its neighbours in truth (searchsorted, no O(n²)).
    pos = np.searchsorted(truth, det)
    pairs: list[tuple[int, int, int]] = []
    for j, p in enumerate(pos):
        lo, hi = max(0, p - 2), min(len(truth), p + 2)
        for i in range(lo, hi):
            d = abs(int(det[j]) - int(truth[i]))
            if d <= tolerance_ns:
                pairs.append((d, i, j))
    pairs.sort()
    used_t: set[int] = set()
    used_d: set[int] = set()
    errors: list[int] = []
    for _, i, j in pairs:
        if i in used_t or j in used_d:
            continue
        used_t.add(i)
        used_d.add(j)
        errors.append(int(det[j]) - int(truth[i]))
    tp = len(used_t)
    return EventMatch(tp, len(det) - tp, len(truth) - tp, np.array(errors, dtype=np.int64))


def evaluate_events(truth: pd.DataFrame, detected: pd.DataFrame, tolerance_ns: int) -> EventMatch:
    """Match detected gait events to true ones per foot and event type, and pool the counts.

    Args:
        truth: columns foot, event, t_ns (truth.json "gait_events").
        detected: columns foot, event, t_ns (from `detect_events`).
        tolerance_ns: matching tolerance (e.g. one camera frame, 33 ms).

    Returns:
        The pooled EventMatch over both feet and both event types.
    """
    tp = fp = fn = 0
    errors: list[IntArray] = []
    for foot in FEET:
        for kind in ("HS", "TO"):
            t = truth.loc[(truth["foot"] == foot) & (truth["event"] == kind), "t_ns"]
            d = detected.loc[(detected["foot"] == foot) & (detected["event"] == kind), "t_ns"]
            m = match_times(
                np.asarray(t, dtype=np.int64), np.asarray(d, dtype=np.int64), tolerance_ns
            )
            tp, fp, fn = tp + m.tp, fp + m.fp, fn + m.fn
            errors.append(m.errors_ns)
    return EventMatch(tp, fp, fn, np.concatenate(errors))


FOOT_SEGMENTS: tuple[tuple[str, str], ...] = (("L", "LeftFoot"), ("R", "RightFoot"))


@dataclass(frozen=True)
class FootMotionParameters:
    """Event detection from foot kinematics (where the contacts drop out).

    Attributes:
        still_speed: horizontal foot speed (m/s) below which the foot is planted.
        lift_m: rise of the foot above its planted height that marks the heel coming off.
        min_still_s: shortest planted phase.
    """

    still_speed: float = 0.04
    lift_m: float = 0.004
    min_still_s: float = 0.08


def _swing_edge(ts: FloatArray, speed: FloatArray, index: int, direction: int, low: float) -> float:
    """The time a swing starts (direction +1) or ends (-1), extrapolated to zero speed (s).

    A foot's swing is close to a minimum-jerk movement, whose speed grows as the square of the
    time from its start (or to its end): the crossings of `low` and `4 low` lie one and two units
    of sqrt(speed) from it, so it lies as far beyond the first crossing as the second lies
    inside. Crossings are interpolated between samples; a slow swing (a short closing step)
    needs this most.
    """
    n = len(speed)

    def crossing(level: float) -> float | None:
        i = index
        # walk into the swing from the planted phase until the speed reaches `level`
        while 0 <= i < n and speed[i] < level:
            i += direction
            if abs(i - index) > 40:
                return None
        if not 0 <= i < n:
            return None
        j = i - direction  # the last sample below `level`
        if not 0 <= j < n:
            return float(ts[i])
        a, b = speed[j], speed[i]
        frac = 0.0 if b == a else (level - a) / (b - a)
        return float(ts[j] + frac * (ts[i] - ts[j]))

    t_low, t_high = crossing(low), crossing(4 * low)
    if t_low is None:
        return float(ts[index])
    if t_high is None:
        return t_low
    return t_low - (t_high - t_low)


def foot_channels(columns: list[str]) -> bool:
    """Whether xsens.parquet holds the foot positions that motion-based detection needs."""
    return all(f"{seg}_position_{c}" in columns for _, seg in FOOT_SEGMENTS for c in "xyz")


def motion_events(
    t_ns: IntArray,
    positions: dict[str, FloatArray],
    spans: list[tuple[int, int]],
    params: FootMotionParameters | None = None,
) -> pd.DataFrame:
    """Heel strikes, toe offs and heel-offs from foot motion, inside the given sample spans.

    Zero-velocity detection, as inertial gait analysis does it: a foot is planted while its
    horizontal speed stays near zero; it toes off when it starts moving and strikes when it
    stops; its heel comes off when the planted foot starts rising (rolling over the toe).

    Args:
        t_ns: sample times.
        positions: per foot ("L", "R") the (n, 3) foot segment position (m).
        spans: (start_sample, end_sample) ranges to detect in (the contact dropouts).
        params: thresholds.

    Returns:
        DataFrame foot, event ("HS" | "TO" | "HO"), t_ns, sample, sorted by time.
    """
    p = params or FootMotionParameters()
    rate = _rate_hz(t_ns)
    ts = t_ns.astype(np.float64) / NS_PER_S
    rows: list[tuple[str, str, float]] = []
    min_still = max(1, round(p.min_still_s * rate))
    for foot, xyz in positions.items():
        if len(xyz) < 3:
            continue
        vx = np.gradient(xyz[:, 0], ts)
        vy = np.gradient(xyz[:, 1], ts)
        still = (np.hypot(vx, vy) < p.still_speed).astype(np.int8)
        still = merge_short_runs(still, min_still)
        starts, ends, values = runs(still)
        speed = np.hypot(vx, vy)
        low = p.still_speed / 4
        for s, e, v in zip(starts, ends, values, strict=True):
            if not v:
                continue
            # A planted phase: HS where the swing before it ended, TO where the next began.
            if s > 0:
                rows.append((foot, "HS", _swing_edge(ts, speed, int(s), -1, low)))
            if e < len(still):
                rows.append((foot, "TO", _swing_edge(ts, speed, int(e) - 1, +1, low)))
                z = xyz[s:e, 2]
                flat = float(np.median(z[: max(1, (e - s) // 2)]))
                up = np.flatnonzero(z > flat + p.lift_m)
                # the heel-off is where the rise, in the stance's later part, began
                up = up[up >= (e - s) // 3]
                if len(up):
                    first = int(up[0])
                    below = np.flatnonzero(z[:first] <= flat + p.lift_m / 4)
                    ho = int(s + (below[-1] + 1 if len(below) else first))
                    rows.append((foot, "HO", float(ts[ho])))
    keep = np.zeros(len(t_ns), dtype=bool)
    for a, b in spans:
        keep[max(0, a) : min(len(t_ns), b)] = True
    times = np.array([r[2] for r in rows], dtype=np.float64)
    sample = np.clip(np.searchsorted(ts, times), 0, max(0, len(ts) - 1)).astype(np.int64)
    inside = keep[sample] if len(rows) else np.zeros(0, dtype=bool)
    sel = [r for r, k in zip(rows, inside, strict=True) if k]
    frame = pd.DataFrame(
        {
            "foot": pd.Series([r[0] for r in sel], dtype="string"),
            "event": pd.Series([r[1] for r in sel], dtype="string"),
            "t_ns": np.round(times[inside] * NS_PER_S).astype(np.int64),
            "sample": sample[inside],
        }
    )
    return frame.sort_values(["t_ns", "foot", "event"], kind="stable").reset_index(drop=True)


@dataclass(frozen=True)
class SlideParameters:
    """Toe offs of a foot that MVN keeps "in contact" while it slides (shuffling gait).

    Attributes:
        moving_speed: horizontal foot speed (m/s) at the contact's toe off above which the foot
            was already in its swing (a toe off on time sees it at most ~0.05 m/s).
        still_speed: the speed below which the foot is planted (the swing's start is searched
            back to it).
        max_back_s: how far before the contact's toe off the swing may have started.
    """

    moving_speed: float = 0.08
    still_speed: float = 0.04
    max_back_s: float = 0.3


def correct_sliding_toe_offs(
    t_ns: IntArray,
    events: pd.DataFrame,
    positions: dict[str, FloatArray],
    params: SlideParameters | None = None,
) -> pd.DataFrame:
    """Move each toe off whose foot was already swinging back to where its swing began.

    Args:
        t_ns: sample times.
        events: from `detect_events` (foot, event, t_ns, sample).
        positions: per foot ("L", "R") the (n, 3) foot segment position (m).
        params: thresholds.

    Returns:
        The events, corrected toe offs re-timed (`sample` is the first sample after the new
        time) and the table sorted by time again.
    """
    p = params or SlideParameters()
    if len(events) == 0 or len(t_ns) < 3:
        return events
    ts = t_ns.astype(np.float64) / NS_PER_S
    back = max(1, round(p.max_back_s * _rate_hz(t_ns)))
    out = events.copy()
    times = out["t_ns"].to_numpy(np.int64).copy()
    samples = out["sample"].to_numpy(np.int64).copy()
    for foot, xyz in positions.items():
        speed = np.hypot(np.gradient(xyz[:, 0], ts), np.gradient(xyz[:, 1], ts))
        mine = np.flatnonzero(((out["foot"] == foot) & (out["event"] == "TO")).to_numpy())
        for row in mine:
            sample = int(samples[row])
            if speed[sample] < p.moving_speed:
                continue
            still = np.flatnonzero(speed[max(0, sample - back) : sample] < p.still_speed)
            if still.size == 0:
                continue
            planted = max(0, sample - back) + int(still[-1])
            start = _swing_edge(ts, speed, planted, +1, p.still_speed / 4)
            times[row] = round(start * NS_PER_S)
            samples[row] = int(np.searchsorted(ts, start))
    out["t_ns"] = times
    out["sample"] = samples
    return out.sort_values(["t_ns", "foot", "event"], kind="stable").reset_index(drop=True)


def foot_positions(xsens: pd.DataFrame) -> dict[str, FloatArray]:
    """Per foot ("L", "R") the (n, 3) foot segment positions; empty without those channels."""
    if not foot_channels(list(xsens.columns)):
        return {}
    return {
        foot: xsens[[f"{seg}_position_{c}" for c in "xyz"]].to_numpy(np.float64)
        for foot, seg in FOOT_SEGMENTS
    }


@dataclass(frozen=True)
class ReconcileParameters:
    """Contact events checked against the feet's motion (patient artefacts, docs/design.md).

    Attributes:
        tolerance_s: a contact event counts for a motion event when it lies this close to it,
            after the trial's own offset between the two is removed (the contacts' jitter is
            ±1 sample and the motion events' spread ~10 ms; a heel held on while the user
            leans, a bounce or a false contact lie farther).
        landing_tolerance_s: a clean landing (heel off for `landing_settled_s` before its
            onset, not one sample on there, and on for as long after, once debounced) counts
            within this, wider
            tolerance: no artefact makes one, and the motion's estimate of a slow closing step
            can be 80 ms late.
        landing_settled_s: see above (longer than the longest contact error, 12 samples).
        min_matches: matched events of a kind needed to measure the trial's offset; fewer use
            `default_offset_s`.
        default_offset_s: contact minus motion time per event kind (HS, TO, HO) where the trial
            cannot measure it (the motion HS is found as the swing ends, the TO as it starts).
    """

    tolerance_s: float = 0.05
    landing_tolerance_s: float = 0.15
    landing_settled_s: float = 0.21
    min_matches: int = 3
    default_offset_s: tuple[float, float, float] = (-0.010, 0.010, -0.015)


@dataclass(frozen=True)
class ReconciledEvents:
    """Gait events after the check against the feet's motion.

    `events` has the columns of `detect_events` plus `source`: "contacts" (the heel or toe
    contact change next to the foot's own motion event), "toe" (a heel strike taken from the
    toe contact: a toe-only step), "motion" (no contact change fits: the motion event, moved by
    the trial's contact-vs-motion offset), and `residual_ns`, the contact's time minus the
    offset-moved motion time (0 for "motion"). `heel_offs` are the heel-offs, with the same
    sources in `heel_off_sources`. `offsets_s` is the measured offset per kind.
    """

    events: pd.DataFrame
    heel_offs: IntArray
    heel_off_sources: tuple[str, ...]
    offsets_s: dict[str, float]
    heel_off_residuals_ns: IntArray  # contact minus the offset-moved motion time (0: motion)


def _nearest_within(candidates: IntArray, t: int, tolerance_ns: int) -> int | None:
    if len(candidates) == 0:
        return None
    i = int(np.argmin(np.abs(candidates - t)))
    return int(candidates[i]) if abs(int(candidates[i]) - t) <= tolerance_ns else None


def reconcile_with_motion(
    t_ns: IntArray,
    contacts: Int8Array,
    events: pd.DataFrame,
    positions: dict[str, FloatArray],
    bad: BoolArray,
    params: GaitParameters | None = None,
    reconcile: ReconcileParameters | None = None,
) -> ReconciledEvents:
    """One heel strike, toe off and heel-off per step of the feet's motion, from the contacts
    where they agree with it.

    The feet's motion (zero-velocity detection, `motion_events`) says how many steps there are
    and roughly when; the contacts say exactly when, where they agree. Per motion event the
    nearest contact change of its kind within `tolerance_s` (after the trial's own median
    contact-minus-motion offset) is kept; a heel strike whose heel never came down near it but
    whose toe did is a toe-only step (the toe onset); otherwise the motion event stands, moved
    by the offset. Contact changes that belong to no step (a bounce, a loss in stance, a false
    contact in swing, the late offset of a heel held on) are dropped. Samples in `bad` (contact
    dropouts and their guard) are left to the dropout path.

    Args:
        t_ns: sample times.
        contacts: (n, 4) lh, lt, rh, rt.
        events: from `detect_events` (and `correct_sliding_toe_offs`).
        positions: per foot ("L", "R") the (n, 3) foot positions.
        bad: samples to leave alone.
        params: detection parameters (the debounce).
        reconcile: tolerances.

    Returns:
        The reconciled events and heel-offs.
    """
    p = params or GaitParameters()
    r = reconcile or ReconcileParameters()
    n = len(t_ns)
    motion = motion_events(t_ns, positions, [(0, n)])
    motion = motion[~bad[np.clip(motion["sample"].to_numpy(np.int64), 0, max(0, n - 1))]]
    min_samples = max(1, round(p.debounce_s * _rate_hz(t_ns)))
    tolerance = round(r.tolerance_s * NS_PER_S)
    candidates: dict[tuple[str, str], IntArray] = {}
    heel_state: dict[str, Int8Array] = {}
    landings: dict[str, IntArray] = {}
    settled = max(1, round(r.landing_settled_s * _rate_hz(t_ns)))
    wide = round(r.landing_tolerance_s * NS_PER_S)
    for foot, heel_col, toe_col in (("L", 0, 1), ("R", 2, 3)):
        heel = debounce(contacts[:, heel_col], min_samples)
        toe = debounce(contacts[:, toe_col], min_samples)
        heel_state[foot] = heel
        mine = events[events["foot"] == foot]
        for kind in ("HS", "TO"):
            found = mine.loc[mine["event"] == kind, "t_ns"].to_numpy(np.int64)
            candidates[(foot, kind)] = np.sort(found)
        on = _onsets(toe)
        candidates[(foot, "toe")] = change_time(t_ns, on[~bad[on]])
        off = _offsets(heel)
        candidates[(foot, "HO")] = change_time(t_ns, off[~bad[off]])
        starts, ends, values = runs(heel)
        long_runs = ends - starts >= settled
        raw = contacts[:, heel_col]
        clean = [
            int(starts[i])
            for i in range(1, len(starts))
            if values[i] == 1
            and values[i - 1] == 0
            and long_runs[i]
            and long_runs[i - 1]
            and not raw[max(0, int(starts[i]) - settled) : int(starts[i])].any()
        ]
        landing = np.array([i for i in clean if not bad[i]], dtype=np.int64)
        landings[foot] = change_time(t_ns, landing) if len(landing) else landing
    # The trial's own offset of each kind (contact minus motion), from unambiguous pairs.
    offsets: dict[str, float] = {}
    for j, kind in enumerate(("HS", "TO", "HO")):
        diffs: list[int] = []
        for foot in FEET:
            for t in motion.loc[(motion["foot"] == foot) & (motion["event"] == kind), "t_ns"]:
                c = _nearest_within(candidates[(foot, kind)], int(t), 2 * tolerance)
                if c is not None:
                    diffs.append(c - int(t))
        offsets[kind] = (
            float(np.median(diffs)) / NS_PER_S if len(diffs) >= r.min_matches
            else r.default_offset_s[j]
        )  # fmt: skip
    rows: list[tuple[str, str, int, str, int]] = []
    heel_offs: list[tuple[int, str, int]] = []
    for _, row in motion.iterrows():
        foot, kind, t_motion = str(row["foot"]), str(row["event"]), int(row["t_ns"])
        expected = t_motion + round(offsets[kind] * NS_PER_S)
        chosen = _nearest_within(candidates[(foot, kind)], expected, tolerance)
        if chosen is None and kind == "HS":
            # A clean landing (a long swing before, a settled stance after) is the heel
            # strike even where the motion's estimate strays (a slow closing step).
            chosen = _nearest_within(landings[foot], expected, wide)
        source = "contacts"
        if chosen is None and kind == "HS":
            sample = int(np.clip(np.searchsorted(t_ns, expected), 0, n - 1))
            lo = int(np.searchsorted(t_ns, expected - tolerance))
            hi = int(np.searchsorted(t_ns, expected + tolerance))
            heel_down = bool((heel_state[foot][lo : max(hi, lo + 1)] == 1).any())
            toe_strike = _nearest_within(candidates[(foot, "toe")], expected, tolerance)
            if not heel_down and toe_strike is not None and sample < n:
                chosen, source = toe_strike, "toe"
        if chosen is None:
            chosen, source = expected, "motion"
        if kind == "HO":
            heel_offs.append((chosen, source, chosen - expected))
        else:
            rows.append((foot, kind, chosen, source, chosen - expected))
    # Events the motion path does not judge (inside the dropouts' guard) stay as detected.
    kept = events[bad[np.clip(events["sample"].to_numpy(np.int64), 0, max(0, n - 1))]]
    table = pd.DataFrame(
        {
            "foot": pd.Series([x[0] for x in rows] + kept["foot"].tolist(), dtype="string"),
            "event": pd.Series([x[1] for x in rows] + kept["event"].tolist(), dtype="string"),
            "t_ns": np.array([x[2] for x in rows] + kept["t_ns"].tolist(), dtype=np.int64),
            "source": pd.Series([x[3] for x in rows] + ["contacts"] * len(kept), dtype="string"),
            "residual_ns": np.array([x[4] for x in rows] + [0] * len(kept), dtype=np.int64),
        }
    )
    table["sample"] = np.clip(np.searchsorted(t_ns, table["t_ns"].to_numpy(np.int64)), 0, n - 1)
    table = table[["foot", "event", "t_ns", "sample", "source", "residual_ns"]]
    table = table.sort_values(["t_ns", "foot", "event"], kind="stable").reset_index(drop=True)
    heel_offs.sort()
    return ReconciledEvents(
        table,
        np.array([h[0] for h in heel_offs], dtype=np.int64),
        tuple(h[1] for h in heel_offs),
        offsets,
        np.array([h[2] for h in heel_offs], dtype=np.int64),
    )
