"""Resampling onto camera frames (hold, interpolation, state at time) and native-time events."""

from __future__ import annotations

import numpy as np
import numpy.typing as npt
import pandas as pd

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


def contact_events(times_ns: IntArray, contacts: dict[str, npt.NDArray[np.int8]]) -> pd.DataFrame:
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
        parts.append(
            pd.DataFrame(
                {
                    "source": "gait",
                    "kind": column,
                    "t_ns": times_ns[where].astype(np.int64),
                    "value": state[where].astype(np.float64),
                }
            )
        )
    return _concat(parts)


def press_events(times_ns: IntArray, buttons: list[npt.NDArray[np.int32]]) -> pd.DataFrame:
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
    return pd.DataFrame(
        {"source": "joy", "kind": "press", "t_ns": np.asarray(rows_t, np.int64), "value": rows_v}
    )


def reference_events(times_ns: IntArray, v: FloatArray, w: FloatArray) -> pd.DataFrame:
    """One `vel` `v` and one `vel` `w` row per cmd_vel message, at the message time."""
    n = times_ns.size
    return pd.DataFrame(
        {
            "source": np.repeat("vel", 2 * n),
            "kind": np.tile(np.array(["v", "w"]), n),
            "t_ns": np.repeat(times_ns.astype(np.int64), 2),
            "value": np.column_stack([v, w]).reshape(-1).astype(np.float64),
        }
    )


def trigger_events(times_ns: IntArray, edges: list[str]) -> pd.DataFrame:
    """`trigger` rows (`start` / `stop`, value 1.0) at the edge times."""
    return pd.DataFrame(
        {
            "source": "trigger",
            "kind": pd.Series(edges, dtype=object),
            "t_ns": times_ns.astype(np.int64),
            "value": np.ones(len(edges)),
        }
    )


def merge_events(*parts: pd.DataFrame) -> pd.DataFrame:
    """All events sorted by time (stable: equal times keep the source order given)."""
    events = _concat(list(parts))
    events = events.sort_values("t_ns", kind="stable").reset_index(drop=True)
    events["t_ns"] = events["t_ns"].astype(np.int64)
    events["value"] = events["value"].astype(np.float64)
    events["source"] = events["source"].astype(str)
    events["kind"] = events["kind"].astype(str)
    return events


def _concat(parts: list[pd.DataFrame]) -> pd.DataFrame:
    parts = [part for part in parts if len(part)]
    if not parts:
        return pd.DataFrame(
            {
                "source": pd.Series([], dtype=str),
                "kind": pd.Series([], dtype=str),
                "t_ns": pd.Series([], dtype=np.int64),
                "value": pd.Series([], dtype=np.float64),
            }
        )
    return pd.concat(parts, ignore_index=True)
