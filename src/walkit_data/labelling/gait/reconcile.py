"""The contact events checked against the feet's motion: one heel strike, toe off and heel-off per
step, from the contacts where they agree with it."""

from __future__ import annotations

from dataclasses import dataclass

import numpy as np
import pandas as pd

from walkit_data.contracts import NS_PER_S
from walkit_data.labelling.gait.contacts import (
    FEET,
    BoolArray,
    FloatArray,
    GaitParameters,
    Int8Array,
    IntArray,
    _offsets,
    _onsets,
    _rate_hz,
    change_time,
    debounce,
    runs,
)
from walkit_data.labelling.gait.foot_motion import motion_events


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
