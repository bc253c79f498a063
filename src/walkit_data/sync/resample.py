"""Resampling onto camera frames (hold, interpolation, state at time) and native-time events."""

from __future__ import annotations

from dataclasses import dataclass
from typing import Any

import numpy as np
import numpy.typing as npt

from walkit_data.contracts import CONTACT_COLUMNS

IntArray = npt.NDArray[np.int64]
FloatArray = npt.NDArray[np.float64]


def hold(times_ns: IntArray, values: FloatArray, at_ns: IntArray) -> FloatArray:
    """Zero-order hold: the last value set at or before each query time (NaN before the first).

    Args:
        times_ns: sorted times at which the value was set.
        values: the value set at each time.
        at_ns: query times.

    Returns:
        The value in force at each query time.
    """
    out = np.full(at_ns.size, np.nan)
    if times_ns.size == 0:
        return out
    position = np.searchsorted(times_ns, at_ns, side="right") - 1
    valid = position >= 0
    out[valid] = values[position[valid]]
    return out


def interpolate(times_ns: IntArray, values: FloatArray, at_ns: IntArray) -> FloatArray:
    """Linear interpolation inside the sampled span, NaN outside it.

    Args:
        times_ns: sorted sample times.
        values: samples.
        at_ns: query times.

    Returns:
        Interpolated values.
    """
    if times_ns.size == 0:
        return np.full(at_ns.size, np.nan)
    base = times_ns[0]
    x = (times_ns - base).astype(np.float64)
    q = (at_ns - base).astype(np.float64)
    out: FloatArray = np.interp(q, x, values).astype(np.float64)
    out[(q < x[0]) | (q > x[-1])] = np.nan
    return out


def state_at(
    times_ns: IntArray, states: npt.NDArray[np.int8], at_ns: IntArray, period_ns: float
) -> npt.NDArray[np.int8]:
    """The state of a sampled signal at each query time: the sample at or just before it.

    A query earlier than the first sample, or later than one period after the last, gets -1.

    Args:
        times_ns: sorted sample times.
        states: one int8 state per sample (-1 = unknown).
        at_ns: query times.
        period_ns: the sampling period.

    Returns:
        int8 states, -1 where no sample covers the time.
    """
    out = np.full(at_ns.size, -1, dtype=np.int8)
    if times_ns.size == 0:
        return out
    position = np.searchsorted(times_ns, at_ns, side="right") - 1
    valid = (position >= 0) & (at_ns < times_ns[-1] + period_ns)
    out[valid] = states[position[valid]]
    return out


@dataclass(frozen=True)
class Events:
    """Native-time events (events.parquet rows): source, kind, t_ns, value, as arrays.

    `events["t_ns"]` gives a column; `to_arrow()` the table written (no pandas needed).
    """

    source: npt.NDArray[np.str_]
    kind: npt.NDArray[np.str_]
    t_ns: IntArray
    value: FloatArray

    @classmethod
    def of(cls, source: str, kind: Any, t_ns: Any, value: Any) -> Events:
        """Rows of one source; `kind` is one string or one per row."""
        t = np.asarray(t_ns, dtype=np.int64)
        kinds = np.full(t.size, kind, dtype=object) if isinstance(kind, str) else kind
        return cls(
            np.full(t.size, source, dtype=object),
            np.asarray(kinds, dtype=object),
            t,
            np.asarray(value, dtype=np.float64),
        )

    @classmethod
    def empty(cls) -> Events:
        return cls.of("", "", np.empty(0, np.int64), np.empty(0))

    def __len__(self) -> int:
        return int(self.t_ns.size)

    def __getitem__(self, column: str) -> npt.NDArray[Any]:
        return np.asarray(getattr(self, column))

    def to_arrow(self) -> Any:
        """The events.parquet table: source, kind (strings), t_ns (int64), value (float64)."""
        import pyarrow as pa  # type: ignore[import-untyped]

        from walkit_data.sync import columns

        return pa.table(
            {
                "source": columns.from_strings(self.source.tolist()),
                "kind": columns.from_strings(self.kind.tolist()),
                "t_ns": columns.from_numpy(self.t_ns, np.int64),
                "value": columns.from_numpy(self.value, np.float64),
            }
        )

    @classmethod
    def from_arrow(cls, table: Any) -> Events:
        """Inverse of `to_arrow`."""
        from walkit_data.sync import columns

        return cls(
            np.asarray(table.column("source").to_pylist(), dtype=object),
            np.asarray(table.column("kind").to_pylist(), dtype=object),
            columns.to_numpy(table.column("t_ns")).astype(np.int64),
            columns.to_numpy(table.column("value")).astype(np.float64),
        )


def contact_events(times_ns: IntArray, contacts: dict[str, npt.NDArray[np.int8]]) -> Events:
    """Foot-contact onsets (1.0) and offsets (0.0) at Xsens frame times on the walker clock.

    A change into or out of an unknown state (-1) is not an event.

    Args:
        times_ns: walker-clock time of each Xsens frame.
        contacts: column (lh, lt, rh, rt) -> int8 state per frame.

    Returns:
        events rows: source "gait", kind the column, t_ns, value.
    """
    parts = []
    for column in CONTACT_COLUMNS:
        state = contacts.get(column)
        if state is None or state.size < 2:
            continue
        before, after = state[:-1], state[1:]
        change = (before != after) & (before >= 0) & (after >= 0)
        where = np.flatnonzero(change) + 1
        parts.append(Events.of("gait", column, times_ns[where], state[where]))
    return _concat(parts)


def press_events(times_ns: IntArray, buttons: list[npt.NDArray[np.int32]]) -> Events:
    """One `joy` `press` row per 0->1 edge of any button (all start released).

    Args:
        times_ns: time of each Joy message.
        buttons: the buttons array of each message.

    Returns:
        events rows with the button index as value.
    """
    rows_t: list[int] = []
    rows_v: list[float] = []
    previous = np.zeros(0, dtype=np.int32)
    for t, state in zip(times_ns, buttons, strict=True):
        now = np.asarray(state, dtype=np.int32)
        padded = np.zeros(now.size, dtype=np.int32)
        padded[: min(previous.size, now.size)] = previous[: now.size]
        for button in np.flatnonzero((now == 1) & (padded == 0)):
            rows_t.append(int(t))
            rows_v.append(float(button))
        previous = now
    return Events.of("joy", "press", rows_t, rows_v)


def reference_events(times_ns: IntArray, v: FloatArray, w: FloatArray) -> Events:
    """One `vel` `v` and one `vel` `w` row per cmd_vel message, at the message time."""
    n = times_ns.size
    return Events.of(
        "vel",
        np.tile(np.array(["v", "w"], dtype=object), n),
        np.repeat(times_ns.astype(np.int64), 2),
        np.column_stack([v, w]).reshape(-1),
    )


def trigger_events(times_ns: IntArray, edges: list[str]) -> Events:
    """`trigger` rows (`start` / `stop`, value 1.0) at the edge times."""
    return Events.of("trigger", np.asarray(edges, dtype=object), times_ns, np.ones(len(edges)))


def merge_events(*parts: Events) -> Events:
    """All events sorted by time (stable: equal times keep the source order given)."""
    events = _concat(list(parts))
    order = np.argsort(events.t_ns, kind="stable")
    return Events(events.source[order], events.kind[order], events.t_ns[order], events.value[order])


def _concat(parts: list[Events]) -> Events:
    parts = [part for part in parts if len(part)]
    if not parts:
        return Events.empty()
    return Events(
        np.concatenate([p.source for p in parts]),
        np.concatenate([p.kind for p in parts]),
        np.concatenate([p.t_ns for p in parts]),
        np.concatenate([p.value for p in parts]),
    )
