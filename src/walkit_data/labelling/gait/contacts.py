"""Heel strikes and toe offs from the debounced foot contacts, the contacts' dropouts, and the
strides no walk makes."""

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
