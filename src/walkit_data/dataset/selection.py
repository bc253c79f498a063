"""Which frames go into the balanced set: 15 Hz by time, sequences away from class boundaries.

Pure functions over numpy/pandas; no file is read here, so the exact counts of the reference
study (720 sequences from 15 subjects × 24 trials) are tested without writing an image.
"""

from __future__ import annotations

from collections.abc import Iterable, Sequence
from dataclasses import dataclass, field

import numpy as np
import numpy.typing as npt
import pandas as pd

from walkit_data.contracts import NO_LABEL, NS_PER_MS, NS_PER_S, Action, expected_actions
from walkit_data.dataset.options import BuildOptions

IntArray = npt.NDArray[np.int64]


@dataclass(frozen=True)
class TrialMeta:
    """What the selection needs to know of one trial (from synced/index.parquet and sync.json)."""

    subject: int
    trial: int
    circuit: str
    direction: str
    speed_mps: float

    @property
    def name(self) -> str:
        return f"S{self.subject:02d}/T{self.trial:02d}"

    @property
    def turn(self) -> Action:
        return Action.TR if self.direction == "right" else Action.TL


@dataclass(frozen=True)
class Candidate:
    """A possible sequence: consecutive dataset-rate frames of one class inside one trial.

    Attributes:
        subject, trial: where it comes from.
        label: its class; every frame's JOY, VEL and final labels equal it.
        segment: which run of that class in the trial (0 = first).
        frame_indices: the 30 Hz frame_index of each frame, in time order.
        margin: dataset frames between the sequence and the nearer boundary of its run.
    """

    subject: int
    trial: int
    label: int
    segment: int
    frame_indices: tuple[int, ...]
    margin: int


@dataclass
class TrialCandidates:
    """The candidates of one trial, or why it gives none."""

    meta: TrialMeta
    candidates: dict[int, list[Candidate]] = field(default_factory=dict)
    skip_reason: str | None = None
    notes: list[str] = field(default_factory=list)


@dataclass(frozen=True)
class Skipped:
    """A trial (or one class of it) left out of the balanced set, and why."""

    subject: int
    trial: int
    reason: str
    label: int | None = None


@dataclass(frozen=True)
class Selected:
    """One sequence of the plan."""

    sequence_id: int
    split: str
    candidate: Candidate


@dataclass
class Plan:
    """The balanced set as a plan: its sequences, and what was left out."""

    sequences: list[Selected]
    skipped: list[Skipped]
    dropped_for_balance: list[Skipped]

    def count(self, *, split: str | None = None, label: int | None = None) -> int:
        """How many sequences match the split and the label (None: any)."""
        return sum(
            1
            for item in self.sequences
            if (split is None or item.split == split)
            and (label is None or item.candidate.label == label)
        )


def grid_rows(
    t_ns: IntArray, usable: npt.NDArray[np.bool_], *, fps: float, tolerance_ns: int
) -> IntArray:
    """Pick, for each time of a regular `fps` grid, the row of the frame taken nearest to it.

    The grid starts at the first frame; a grid time with no usable frame within `tolerance_ns`
    (a dropped, duplicated or reference-less frame) gets -1, so a sequence cannot span it.

    Args:
        t_ns: frame times, increasing.
        usable: whether each frame may be used.
        fps: the grid rate.
        tolerance_ns: the largest distance from a grid time to its frame.

    Returns:
        One row index (into `t_ns`) or -1 per grid time.
    """
    if len(t_ns) == 0:
        return np.zeros(0, dtype=np.int64)
    if np.any(np.diff(t_ns) < 0):
        raise ValueError("frame times are not increasing")
    rows = np.flatnonzero(usable).astype(np.int64)
    t0, t1 = int(t_ns[0]), int(t_ns[-1])
    count = int((t1 - t0) * fps // NS_PER_S) + 1
    grid = t0 + np.round(np.arange(count, dtype=np.float64) * (NS_PER_S / fps)).astype(np.int64)
    if len(rows) == 0:
        return np.full(count, -1, dtype=np.int64)
    times = t_ns[rows]
    right = np.clip(np.searchsorted(times, grid), 0, len(times) - 1)
    left = np.clip(right - 1, 0, len(times) - 1)
    nearer = np.where(np.abs(times[left] - grid) <= np.abs(times[right] - grid), left, right)
    picked = rows[nearer]
    picked[np.abs(t_ns[picked] - grid) > tolerance_ns] = -1
    return picked


def _runs(values: IntArray) -> Iterable[tuple[int, int, int]]:
    """(value, start, stop) of each run of equal values, stop exclusive."""
    if len(values) == 0:
        return
    edges = np.flatnonzero(np.diff(values)) + 1
    starts = np.concatenate(([0], edges))
    stops = np.concatenate((edges, [len(values)]))
    for start, stop in zip(starts, stops, strict=True):
        yield int(values[start]), int(start), int(stop)


def _order(labels: IntArray) -> tuple[int, ...]:
    """The order of the actions, a freeze (a STOP inside an action: X, STOP, X) counted as
    the action it interrupts (labelling's freeze rule, contracts.FREEZE_MIN_S)."""
    known = labels[labels != NO_LABEL]
    order = [value for value, _, _ in _runs(known.astype(np.int64))]
    stop = int(Action.STOP)
    i = 1
    while i < len(order) - 1:
        if order[i] == stop and order[i - 1] == order[i + 1] != stop:
            order[i : i + 2] = []
        else:
            i += 1
    return tuple(order)


def trial_candidates(
    meta: TrialMeta,
    frames: pd.DataFrame,
    labels: pd.DataFrame,
    options: BuildOptions,
    doubtful: Sequence[tuple[int, int]] = (),
) -> TrialCandidates:
    """Find the sequences one trial can give, per class.

    A frame is usable when it has both image references and is no duplicate. On the dataset-rate
    grid, a frame counts for class c when its JOY, VEL and final labels all equal c (so a class
    starts at the later of JOY and VEL and ends at the earlier); where JOY has no label (-1, a
    missed press) VEL and the final label must agree alone. Each run of such frames gives one
    candidate starting `margin_frames` after the run's start (the margin reduced, down to
    `min_margin_frames`, when the run is short). No sequence frame lies inside a `doubtful`
    span (the final transitions' 95 % intervals): where one reaches past the margin, the
    sequence moves away from it inside its run, or the run gives none.

    Args:
        meta: the trial.
        frames: synced frames.parquet columns frame_index, t_ns and optionally rgb_ref, depth_ref,
            duplicate.
        labels: labels.parquet columns frame_index, label_joy, label_vel, label.
        options: the build options.
        doubtful: (t_lo_ns, t_hi_ns) spans no sequence frame may fall in.

    Returns:
        The candidates, or a skip reason (labels out of order, no frames).
    """
    result = TrialCandidates(meta)
    if frames.empty:
        result.skip_reason = "no camera frames"
        return result
    merged = frames.merge(
        labels[["frame_index", "label_joy", "label_vel", "label"]], on="frame_index", how="left"
    ).sort_values("t_ns", kind="stable")
    for column in ("label_joy", "label_vel", "label"):
        merged[column] = merged[column].fillna(NO_LABEL).astype(np.int64)

    expected = tuple(int(action) for action in expected_actions(meta.direction))
    final_order = _order(merged["label"].to_numpy(np.int64))
    if final_order != expected:
        names = ",".join(Action(v).name for v in final_order) or "none"
        result.skip_reason = f"labels fail QC: final labels run {names}, expected " + ",".join(
            Action(v).name for v in expected
        )
        return result

    usable = np.ones(len(merged), dtype=bool)
    for column in ("rgb_ref", "depth_ref"):
        if column in merged:
            usable &= merged[column].notna().to_numpy()
    if "duplicate" in merged:
        usable &= ~merged["duplicate"].fillna(False).to_numpy(bool)
    rows = grid_rows(
        merged["t_ns"].to_numpy(np.int64),
        usable,
        fps=options.fps,
        tolerance_ns=round(options.time_tolerance_ms * NS_PER_MS),
    )
    joy = merged["label_joy"].to_numpy(np.int64)
    vel = merged["label_vel"].to_numpy(np.int64)
    final = merged["label"].to_numpy(np.int64)
    frame_index = merged["frame_index"].to_numpy(np.int64)
    present = rows >= 0
    safe = np.where(present, rows, 0)
    # A JOY label of -1 is no evidence (a missed or unmatched press): VEL and final decide.
    joy_ok = (joy[safe] == final[safe]) | (joy[safe] == NO_LABEL)
    agree = present & joy_ok & (vel[safe] == final[safe])
    grid_label = np.where(agree, final[safe], NO_LABEL).astype(np.int64)

    blocked = _in_spans(merged["t_ns"].to_numpy(np.int64)[safe], doubtful) & present
    _add_run_candidates(result, grid_label, blocked, frame_index[safe], options)
    return result


def _add_run_candidates(
    result: TrialCandidates,
    grid_label: IntArray,
    blocked: npt.NDArray[np.bool_],
    grid_frames: IntArray,
    options: BuildOptions,
) -> None:
    """One candidate per run of a class on the grid, `margin_frames` in from its start and
    clear of the doubtful spans (`blocked`); a run too short gives a note instead."""
    meta = result.meta
    length = options.sequence_length
    segments: dict[int, int] = {}
    for value, start, stop in _runs(grid_label):
        if value == NO_LABEL:
            continue
        segment = segments.get(value, 0)
        segments[value] = segment + 1
        spare = stop - start - length
        margin = min(options.margin_frames, spare // 2)
        if margin < options.min_margin_frames:
            result.notes.append(
                f"{Action(value).name} run {segment} has {stop - start} frames at "
                f"{options.fps:g} Hz, too short for {length} + 2×{options.min_margin_frames}"
            )
            continue
        first = _clear_start(blocked, start, stop, start + margin, length, options)
        if first is None:
            result.notes.append(
                f"{Action(value).name} run {segment}: no {length} frames outside the "
                "transitions' 95 % intervals"
            )
            continue
        margin = min(first - start, stop - first - length)
        picked = grid_frames[first : first + length]
        result.candidates.setdefault(value, []).append(
            Candidate(
                meta.subject, meta.trial, value, segment, tuple(int(i) for i in picked), margin
            )
        )


def _in_spans(t_ns: IntArray, spans: Sequence[tuple[int, int]]) -> npt.NDArray[np.bool_]:
    """Whether each time lies inside one of the closed spans."""
    inside = np.zeros(len(t_ns), dtype=bool)
    for lo, hi in spans:
        inside |= (t_ns >= lo) & (t_ns <= hi)
    return inside


def _clear_start(
    blocked: npt.NDArray[np.bool_],
    start: int,
    stop: int,
    preferred: int,
    length: int,
    options: BuildOptions,
) -> int | None:
    """The window start nearest `preferred` whose `length` grid frames are all unblocked and
    keep `min_margin_frames` from both ends of the run [start, stop); None when there is none."""
    lowest, highest = start + options.min_margin_frames, stop - options.min_margin_frames - length
    clear = ~blocked[start:stop]
    for first in sorted(range(lowest, highest + 1), key=lambda f: (abs(f - preferred), f)):
        if clear[first - start : first - start + length].all():
            return first
    return None


def _pick(rng: np.random.Generator, items: Sequence[TrialCandidates]) -> TrialCandidates:
    return items[int(rng.integers(len(items)))]


def plan_balanced(trials: Sequence[TrialCandidates], options: BuildOptions) -> Plan:
    """Draw the balanced set: every turn trial's turn, and as many STOP and WALK, per subject.

    Per subject, k = the smallest of (trials giving TR, trials giving TL, trials giving STOP,
    trials giving WALK); turn sequences beyond k are dropped (seeded), recorded as dropped for
    balance. STOP and WALK are drawn k each, stratified by circuit and speed: one pass over the
    (circuit, speed) cells in seeded order, each cell giving one STOP and one WALK, preferring
    trials that give neither yet; repeated until k. Seeds are per subject, so one subject's
    trials never change another's draw; the sequence
    taken from a chosen trial is drawn per trial, so a trial's labels never change another's.

    Args:
        trials: the candidates of every trial.
        options: seed and splits.

    Returns:
        The plan, sequence ids numbered in (subject, trial, first frame) order.
    """
    skipped: list[Skipped] = []
    dropped: list[Skipped] = []
    by_subject: dict[int, list[TrialCandidates]] = {}
    for item in trials:
        if item.skip_reason is not None:
            skipped.append(Skipped(item.meta.subject, item.meta.trial, item.skip_reason))
            continue
        by_subject.setdefault(item.meta.subject, []).append(item)
        turn = int(item.meta.turn)
        if not item.candidates.get(turn):
            detail = "; ".join(item.notes) or "no frames where JOY, VEL and final labels agree"
            skipped.append(
                Skipped(
                    item.meta.subject,
                    item.meta.trial,
                    f"no {item.meta.turn.name} sequence: {detail}",
                    label=turn,
                )
            )

    chosen: list[Candidate] = []
    for subject in sorted(by_subject):
        rng = np.random.default_rng([options.seed, subject])
        items = sorted(by_subject[subject], key=lambda t: t.meta.trial)
        giving = {int(c): [t for t in items if t.candidates.get(int(c))] for c in Action}
        turns = {
            Action.TR: [t for t in giving[Action.TR] if t.meta.turn == Action.TR],
            Action.TL: [t for t in giving[Action.TL] if t.meta.turn == Action.TL],
        }
        k = min(
            len(turns[Action.TR]),
            len(turns[Action.TL]),
            len(giving[Action.STOP]),
            len(giving[Action.WALK]),
        )
        for action, turn_trials in turns.items():
            keep = set(rng.permutation(len(turn_trials))[:k].tolist())
            for index, item in enumerate(turn_trials):
                candidates = item.candidates[int(action)]
                if index in keep:
                    chosen.append(_pick_candidate(options.seed, candidates))
                else:
                    dropped.append(
                        Skipped(
                            subject,
                            item.meta.trial,
                            f"{action.name} dropped to keep the classes balanced "
                            f"({k} per class for subject {subject})",
                            label=int(action),
                        )
                    )
        chosen.extend(_draw_stop_walk(rng, items, k, options.seed))

    chosen.sort(key=lambda c: (c.subject, c.trial, c.frame_indices[0]))
    sequences = [
        Selected(index, options.split_of(candidate.subject), candidate)
        for index, candidate in enumerate(chosen)
    ]
    return Plan(sequences, skipped, dropped)


def _pick_candidate(seed: int, candidates: Sequence[Candidate]) -> Candidate:
    """One of a trial's candidates of one class, drawn from a generator of its own.

    Seeded by (seed, subject, trial, class): a trial whose labels change (a correction) changes
    its own pick only, and the subject's draw of trials stays the same for every other trial.
    """
    first = candidates[0]
    rng = np.random.default_rng([seed, first.subject, first.trial, first.label])
    return candidates[int(rng.integers(len(candidates)))]


def _draw_stop_walk(
    rng: np.random.Generator, items: Sequence[TrialCandidates], k: int, seed: int
) -> list[Candidate]:
    cells: dict[tuple[str, float], list[TrialCandidates]] = {}
    for item in items:
        cells.setdefault((item.meta.circuit, item.meta.speed_mps), []).append(item)
    order = [list(cells)[i] for i in rng.permutation(len(cells))]
    given: dict[int, set[int]] = {item.meta.trial: set() for item in items}
    counts = {int(Action.STOP): 0, int(Action.WALK): 0}
    chosen: list[Candidate] = []
    while min(counts.values()) < k:
        progressed = False
        for cell in order:
            for label in (int(Action.STOP), int(Action.WALK)):
                if counts[label] >= k:
                    continue
                options = [
                    t
                    for t in cells[cell]
                    if t.candidates.get(label) and label not in given[t.meta.trial]
                ]
                if not options:
                    continue
                fewest = min(len(given[t.meta.trial]) for t in options)
                item = _pick(rng, [t for t in options if len(given[t.meta.trial]) == fewest])
                chosen.append(_pick_candidate(seed, item.candidates[label]))
                given[item.meta.trial].add(label)
                counts[label] += 1
                progressed = True
        if not progressed:
            break
    return chosen


def transition_spans(
    frame_index: npt.ArrayLike,
    t_ns: npt.ArrayLike,
    labels: npt.ArrayLike,
    *,
    seconds: float,
    fps: float,
    camera_hz: float = 30.0,
) -> list[list[int]]:
    """The frames around every label change of a trial, at the dataset rate.

    Each change (both sides labelled) opens the interval ±`seconds` around its first frame;
    overlapping intervals merge into one span. Inside a span the frames are picked by time as
    the online decoder picks them (a frame is taken once 1/fps less half a camera period has
    passed since the last one), so a dropped frame does not shift the rhythm.

    Args:
        frame_index: the 30 Hz frame index of every frame.
        t_ns: its time (any order; spans are built in time order).
        labels: its final label (-1: none).
        seconds: half-width of the interval around a change.
        fps: the dataset rate.
        camera_hz: the stream's nominal rate.

    Returns:
        One list of frame indices (in time order) per span; empty when `seconds` is 0 or the
        labels never change.
    """
    index = np.asarray(frame_index, dtype=np.int64)
    times = np.asarray(t_ns, dtype=np.int64)
    label = np.asarray(labels, dtype=np.int64)
    if seconds <= 0 or index.size < 2:
        return []
    order = np.argsort(times, kind="stable")
    index, times, label = index[order], times[order], label[order]
    change = (
        np.flatnonzero(
            (label[1:] != label[:-1]) & (label[1:] != NO_LABEL) & (label[:-1] != NO_LABEL)
        )
        + 1
    )
    half = round(seconds * NS_PER_S)
    intervals: list[list[int]] = []
    for at in times[change]:
        lo, hi = int(at) - half, int(at) + half
        if intervals and lo <= intervals[-1][1]:
            intervals[-1][1] = hi
        else:
            intervals.append([lo, hi])
    min_gap = round((1.0 / fps - 0.5 / camera_hz) * NS_PER_S)
    spans: list[list[int]] = []
    for lo, hi in intervals:
        picked: list[int] = []
        last: int | None = None
        for row in np.flatnonzero((times >= lo) & (times <= hi)):
            if last is None or times[row] - last >= min_gap:
                picked.append(int(index[row]))
                last = int(times[row])
        if picked:
            spans.append(picked)
    return spans
