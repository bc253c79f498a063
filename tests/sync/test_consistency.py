"""Streams that do not belong together: sync refuses the trial, unless the lab waives the check.

Each case is built from a simulated acquisition (real bags and MVNX files): two trials' MVNX of
equal length and opposite turns swapped, the odometry replaced by a straight drive at another
speed, a recording date shifted by a minute. The pure checks are also run on synthetic arrays
at the edges of what the walker and a person can do.
"""

from __future__ import annotations

import csv
import json
import os
import re
import shutil
import subprocess
import sys
from pathlib import Path
from typing import Any

import bag_factory as bf
import numpy as np
import pytest

from walkit_data import contracts
from walkit_data.acquisition.simulate import SimulateOptions, simulate
from walkit_data.labelling.pipeline import label_qc
from walkit_data.sync import consistency as cons
from walkit_data.sync import sync_acquisition
from walkit_data.sync.clock import TrialEvidence
from walkit_data.sync.errors import SyncError
from walkit_data.sync.trial import AcquisitionConfig, read_xsens

CLI = [sys.executable, "-m", "walkit_data.cli"]
QUARTER = r"(8[5-9]|9[0-5])°"  # a quarter turn as measured


@pytest.fixture(scope="module")
def raw(small_protocol: Path, tmp_path_factory: pytest.TempPathFactory) -> Path:
    """All four circuits of the small protocol (tests/conftest.py) at its one speed."""
    folder = tmp_path_factory.mktemp("consistency")
    simulate(
        folder / "raw",
        subjects=1,
        seed=3,
        protocol_path=small_protocol,
        options=SimulateOptions(),
        show_progress=False,
    )
    return folder / "raw"


def _copy(raw: Path, tmp_path: Path) -> Path:
    # Hard links: a test replaces a file (new inode), never writes into one.
    out = tmp_path / "raw"
    shutil.copytree(raw, out, copy_function=os.link)
    return out


def _trials_by_circuit(raw: Path) -> dict[str, str]:
    with (raw / "S01" / contracts.SCHEDULE_FILE).open(encoding="utf-8") as handle:
        return {row["circuit"]: row["trial"] for row in csv.DictReader(handle)}


def _sync_cli(raw: Path, out: Path) -> subprocess.CompletedProcess[str]:
    env = {**os.environ, "COLUMNS": "400"}  # the failed-trials table on one line per trial
    return subprocess.run(
        [*CLI, "sync", str(raw), "--out", str(out), "-q", "-j", "1"],
        capture_output=True,
        text=True,
        env=env,
    )


def _reasons(out: Path) -> dict[str, str]:
    import pyarrow.parquet as pq  # type: ignore[import-untyped]

    table = pq.read_table(out / contracts.INDEX_FILE).to_pylist()
    return {f"{r['subject']}/{r['trial']}": r["reasons"] for r in table if r["status"] == "failed"}


def _sync_json(out: Path, trial: str) -> dict[str, Any]:
    return json.loads((out / trial / contracts.SYNC_FILE).read_text(encoding="utf-8"))


def _waive(raw: Path, trial: str, **reasons: str) -> None:
    path = raw / contracts.ACQUISITION_FILE
    text = path.read_text(encoding="utf-8").split("\n[sync.waive.")[0]  # an earlier waiver
    path.unlink()  # a hard link to the module's acquisition: write a new file
    lines = "".join(f'{check} = "{reason}"\n' for check, reason in reasons.items())
    path.write_text(f'{text}\n[sync.waive."{trial}"]\n{lines}', encoding="utf-8")


def _swap_mvnx(raw: Path, first: str, second: str) -> None:
    a, b = raw / "S01" / first / contracts.MVNX_FILE, raw / "S01" / second / contracts.MVNX_FILE
    parked = a.with_suffix(".parked")
    a.rename(parked)
    b.rename(a)
    parked.rename(b)


# -- an acquisition whose streams belong together ----------------------------------------------


def test_a_simulated_acquisition_passes_every_check(raw: Path, tmp_path: Path) -> None:
    out = tmp_path / "synced"
    summary = sync_acquisition(raw, out, show_progress=False)
    assert summary.ok == 4, [r.reasons for r in summary.results]
    for result in summary.results:
        checks = _sync_json(out, f"{result.subject}/{result.trial}")["consistency"]
        assert list(checks) == list(cons.CHECK_NAMES)
        assert {c["status"] for c in checks.values()} == {"pass"}, checks
        turn = checks["turn"]["evidence"]
        sign = 1 if turn["direction"] == "left" else -1
        assert abs(turn["pelvis_turn_deg"] - sign * 90) < 5
        assert abs(turn["odometry_turn_deg"] - sign * 90) < 5
        odometry = checks["odometry"]["evidence"]
        assert 0.9 < odometry["speed_ratio"] < 1.1 and odometry["correlation"] > 0.95
        assert checks["recording_date"]["evidence"]["session_trials"] == 4
        assert checks["turn"]["limits"]["pelvis_vs_odometry_deg"] == 60.0


# -- an MVNX of another trial ------------------------------------------------------------------


def test_swapped_mvnx_of_equal_length_and_opposite_turns_is_refused(
    raw: Path, tmp_path: Path
) -> None:
    trials = _trials_by_circuit(raw)
    right, left = trials["right-wide"], trials["left-wide"]
    frames = {t: read_xsens(raw / "S01" / t / contracts.MVNX_FILE, trial=t).n_frames
              for t in (right, left)}  # fmt: skip
    # Same circuit length and speed: the duration and drift guards cannot tell them apart.
    assert frames[right] == frames[left], frames
    copy = _copy(raw, tmp_path)
    _swap_mvnx(copy, right, left)
    out = tmp_path / "synced"
    run = _sync_cli(copy, out)
    assert run.returncode == 1, run.stdout + run.stderr
    reasons = _reasons(out)
    assert set(reasons) == {f"S01/{right}", f"S01/{left}"}
    assert re.search(
        rf"xsens\.mvnx turns left {QUARTER} where the odometry in walker\.bag turns right "
        rf"{QUARTER} \(circuit right-wide\)",
        reasons[f"S01/{right}"],
    ), reasons
    assert re.search(
        rf"xsens\.mvnx turns right {QUARTER} where the odometry in walker\.bag turns left "
        rf"{QUARTER} \(circuit left-wide\)",
        reasons[f"S01/{left}"],
    ), reasons
    assert f'[sync.waive."S01/{right}"] turn' in reasons[f"S01/{right}"]
    for trial in (right, left):
        assert not (out / "S01" / trial).exists()  # no synced output for a refused trial
        assert f"S01/{trial}" in run.stderr
    others = set(trials.values()) - {right, left}
    assert all((out / "S01" / t / contracts.SYNC_FILE).is_file() for t in others)


def test_a_waiver_lets_the_trial_through_with_its_reason_in_sync_json_and_the_qc_report(
    raw: Path, tmp_path: Path
) -> None:
    trials = _trials_by_circuit(raw)
    right, left = trials["right-wide"], trials["left-wide"]
    copy = _copy(raw, tmp_path)
    _swap_mvnx(copy, right, left)
    reason = "the participant walked the mirrored circuit (lab book p. 12)"
    _waive(copy, f"S01/{right}", turn=reason)
    out = tmp_path / "synced"
    sync_acquisition(copy, out, show_progress=False)
    # The turn waived, the swapped file's recording date (the other trial's) still refuses it.
    assert "the other 2 trials of S01" in _reasons(out)[f"S01/{right}"]
    date_reason = "the MVN PC's clock was reset between the trials"
    _waive(copy, f"S01/{right}", turn=reason, recording_date=date_reason)
    summary = sync_acquisition(copy, out, show_progress=False)
    assert set(_reasons(out)) == {f"S01/{left}"}  # the waiver is for one trial only
    checks = _sync_json(out, f"S01/{right}")["consistency"]
    turn = checks["turn"]
    assert turn["status"] == "waived" and turn["waiver"] == reason
    assert re.search(rf"xsens\.mvnx turns left {QUARTER}", turn["message"])
    assert checks["recording_date"]["waiver"] == date_reason
    warnings = _sync_json(out, f"S01/{right}")["warnings"]
    assert any(reason in w and "waived" in w for w in warnings), warnings
    assert summary.failed == 1
    reports = tmp_path / "reports"
    label_qc(out, reports, jobs=1, thumbnails=False, show_progress=False)
    qc = (reports / "qc.json").read_text(encoding="utf-8")
    assert reason in qc
    pages = [p.read_text(encoding="utf-8") for p in (reports / "trials").glob("*.html")]
    assert any(reason in page for page in pages)


# -- another robot's odometry ------------------------------------------------------------------


def _straight_drive(raw: Path, trial: str, speed_mps: float) -> None:
    """Replace the trial's odometry by a straight drive at `speed_mps` on the same stamps."""
    bag = raw / "S01" / trial / contracts.BAG_FILE
    original = bag.with_suffix(".original")
    bag.rename(original)
    first: list[int] = []

    def convert(rx_ns: int, msg: Any) -> list[tuple[int, Any]]:
        t_ns = int(msg.header.stamp.sec) * 1_000_000_000 + int(msg.header.stamp.nanosec)
        if not first:
            first.append(t_ns)
        s = (t_ns - first[0]) / 1e9
        v = min(max(s - 2.0, 0.0) * 0.5, speed_mps, max(12.0 - s, 0.0) * 0.5)  # 0.5 m/s²
        return [(rx_ns, bf.odom_msg(t_ns, v, 0.0))]

    bf.rewrite_ros1(original, bag, "/walker/odom", convert)
    original.unlink()


def test_odometry_of_a_straight_drive_at_another_speed_is_refused(
    raw: Path, tmp_path: Path
) -> None:
    trial = _trials_by_circuit(raw)["left-tight"]
    copy = _copy(raw, tmp_path)
    _straight_drive(copy, trial, 1.6)
    out = tmp_path / "synced"
    run = _sync_cli(copy, out)
    assert run.returncode == 1, run.stdout + run.stderr
    reason = _reasons(out)[f"S01/{trial}"]
    found = re.search(
        r"the odometry in walker\.bag does not follow its velocity commands: mean speed "
        r"(\d\.\d\d) m/s against a commanded (\d\.\d\d) m/s \(ratio (\d+\.\d\d)\), correlation "
        r"(-?\d\.\d\d)",
        reason,
    )
    assert found, reason
    odom, commanded, ratio = (float(found.group(k)) for k in (1, 2, 3))
    assert odom > commanded and ratio > 1.5
    assert re.search(r"; turn(, walking)? also disagree", reason)  # a straight drive: no turn
    assert not (out / "S01" / trial).exists()
    assert len(list(out.glob("S01/T*/sync.json"))) == 3


# -- a recording date a minute off -------------------------------------------------------------


def _shift_recording_date(raw: Path, trial: str, shift_ms: int) -> None:
    path = raw / "S01" / trial / contracts.MVNX_FILE
    text = path.read_text(encoding="utf-8")
    found = re.search(r'recDateMSecsSinceEpoch="(\d+)"', text)
    assert found is not None
    text = text.replace(
        found.group(0), f'recDateMSecsSinceEpoch="{int(found.group(1)) + shift_ms}"'
    )
    path.unlink()
    path.write_text(text, encoding="utf-8")


def test_a_recording_date_a_minute_off_is_refused_and_a_waiver_accepts_it(
    raw: Path, tmp_path: Path
) -> None:
    trial = _trials_by_circuit(raw)["right-tight"]
    copy = _copy(raw, tmp_path)
    _shift_recording_date(copy, trial, 60_000)
    out = tmp_path / "synced"
    run = _sync_cli(copy, out)
    assert run.returncode == 1, run.stdout + run.stderr
    reason = _reasons(out)[f"S01/{trial}"]
    assert re.search(
        r"xsens\.mvnx starts \+60\.0\d\d s from the start trigger in walker\.bag by its recording "
        r"date, the other 3 trials of S01 \+0\.0\d\d s: 60\.0 s off the session's MVN clock",
        reason,
    ), reason
    assert not (out / "S01" / trial).exists()
    # Refused before pooling: the others' clock evidence is not polluted by the foreign date.
    pooled = _sync_json(out, "S01/" + _trials_by_circuit(raw)["left-wide"])["evidence"]["pooled"]
    assert any("only 3 trials with an anchor" in note for note in pooled["notes"]), pooled

    reason_text = "MVN PC clock reset by hand before this trial (lab book)"
    _waive(copy, f"S01/{trial}", recording_date=reason_text)
    summary = sync_acquisition(copy, out, show_progress=False)
    assert summary.all_ok, [r.reasons for r in summary.results]
    record = _sync_json(out, f"S01/{trial}")["consistency"]["recording_date"]
    assert record["status"] == "waived" and record["waiver"] == reason_text
    assert abs(record["evidence"]["deviation_s"] - 60.0) < 0.1


# -- waivers in acquisition.toml ---------------------------------------------------------------


def _config(tmp_path: Path, table: str) -> AcquisitionConfig:
    (tmp_path / contracts.ACQUISITION_FILE).write_text(table, encoding="utf-8")
    return AcquisitionConfig.load(tmp_path)


def test_waivers_are_read_by_trial_and_check(tmp_path: Path) -> None:
    config = _config(
        tmp_path,
        '[sync.waive."S01/T02"]\nturn = "mirrored"\n\n'
        '[sync.waive."Participant_1/Trial_3"]\nwalking = " walker pushed by hand "\n',
    )
    assert config.waivers.for_trial("S01/T02") == {"turn": "mirrored"}
    assert config.waivers.for_trial("S01/T03", "Participant_1/Trial_3") == {
        "walking": "walker pushed by hand"
    }
    assert config.waivers.for_trial("S01/T01") == {}


@pytest.mark.parametrize(
    ("table", "words"),
    [
        ('[sync.waive."S01/T02"]\nturns = "x"\n', "did you mean 'turn'"),
        ('[sync.waive."S01/T02"]\nturn = ""\n', "non-empty string"),
        ('[sync.waive."S01/T02"]\nturn = 3\n', "non-empty string"),
        ("[sync]\nwaiver = {}\n", "unknown key 'waiver' in [sync]"),
        ('[sync]\nwaive = "all"\n', "must be a table of trials"),
    ],
)
def test_a_bad_waiver_is_one_clear_error(tmp_path: Path, table: str, words: str) -> None:
    with pytest.raises(SyncError, match=re.escape(words)):
        _config(tmp_path, table)


def test_a_waiver_of_a_trial_that_is_not_there_fails_the_run(raw: Path, tmp_path: Path) -> None:
    copy = _copy(raw, tmp_path)
    _waive(copy, "S01/T09", turn="typo")
    run = _sync_cli(copy, tmp_path / "synced")
    assert run.returncode != 0
    assert "[sync.waive] names the trial 'S01/T09'" in run.stderr, run.stderr


# -- the checks on synthetic arrays ------------------------------------------------------------


def _first_order(t: np.ndarray, reference: np.ndarray, tau_s: float) -> np.ndarray:
    out = np.zeros_like(reference)
    for k in range(1, t.size):
        alpha = 1.0 - np.exp(-(t[k] - t[k - 1]) / tau_s)
        out[k] = out[k - 1] + alpha * (reference[k - 1] - out[k - 1])
    return out


def _trapezoid(t: np.ndarray, speed: float, start: float, stop: float) -> np.ndarray:
    return np.clip(np.minimum((t - start) * 0.5, (stop - t) * 0.5), 0.0, speed)


def _streams(**fields: Any) -> cons.TrialStreams:
    t = np.arange(0.0, 30.0, 0.02)
    cmd = _trapezoid(t, 0.7, 5.0, 22.0)
    base: dict[str, Any] = {
        "trial": "S01/T01",
        "walker_name": "walker.bag",
        "xsens_name": "xsens.mvnx",
        "schedule": {"circuit": "left-wide", "direction": "left", "radius_m": 1.5},
        "turn_angle_deg": 90.0,
        "time_base": "start trigger",
        "odom_s": t,
        "odom_v": _first_order(t, cmd, 0.3),
        "odom_w": np.zeros_like(t),
        "cmd_s": t,
        "cmd_v": cmd,
        "xsens_s": np.arange(0.0, 30.0, 1 / 60),
        "pelvis_yaw": None,
        "pelvis_speed": None,
        "xsens_truncated": False,
    }
    base.update(fields)
    return cons.TrialStreams(**base)


@pytest.mark.parametrize("tau_s", [0.3, 0.9])  # the PID's lag, and three times it (a heavy user)
def test_odometry_following_its_commands_through_a_pid_lag_passes(tau_s: float) -> None:
    s = _streams()
    s = _streams(odom_v=_first_order(s.odom_s, s.cmd_v, tau_s))
    verdict = cons.check_odometry(s)
    assert verdict.status is cons.Status.PASS, verdict
    assert 0.0 < verdict.evidence["lag_s"] <= tau_s + 0.1


def test_odometry_held_by_its_user_and_resuming_late_passes() -> None:
    # A patient holds the frame for 2 s at 12 s: the walker resumes its path late by the hold
    # (acquisition.planner.hold_motion), 2 s behind its commands for the rest of the trial.
    s = _streams()
    t = s.odom_s
    lagged = _first_order(t, s.cmd_v, 0.9)
    retimed = np.where(t < 12.0, t, np.where(t < 14.0, 12.0, t - 2.0))
    held = np.interp(retimed, t, lagged) * ((t < 12.0) | (t >= 14.0))
    verdict = cons.check_odometry(_streams(odom_v=held))
    assert verdict.status is cons.Status.PASS, verdict
    assert verdict.evidence["lag_max_s"] > 2.0


@pytest.mark.parametrize(
    ("odom", "words", "lag_s"),
    [
        (lambda t, cmd: 2.0 * cmd, "ratio 2.00", None),  # another speed
        (lambda t, cmd: np.roll(cmd, 150), "it starts +", 3.0),  # no PID is 3 s late
        (lambda t, cmd: np.roll(cmd, -50), "it starts -", -1.0),  # nor 1 s early
        (lambda t, cmd: _trapezoid(t, 0.7, 15.0, 28.0), "it starts +", None),  # another drive
        (lambda t, cmd: np.zeros_like(t), "(ratio 0.00), it does not move", None),
    ],
)
def test_odometry_that_does_not_follow_its_commands_is_a_contradiction(
    odom: Any, words: str, lag_s: float | None
) -> None:
    s = _streams()
    verdict = cons.check_odometry(_streams(odom_v=odom(s.odom_s, s.cmd_v)))
    assert verdict.status is cons.Status.CONTRADICTION
    assert words in verdict.message, verdict.message
    if lag_s is not None:
        assert abs(verdict.evidence["lag_s"] - lag_s) < 0.05


TURN_S = np.pi / 2 * 1.5 / 0.7  # a quarter turn on R = 1.5 m at 0.7 m/s


def _turning(
    t: np.ndarray, degrees: float, start: float = 10.0, length: float = TURN_S
) -> np.ndarray:
    return np.radians(degrees) * np.clip((t - start) / length, 0.0, 1.0)


def test_turn_without_odometry_compares_the_pelvis_with_the_circuit() -> None:
    empty = np.empty(0)
    xs = np.arange(0.0, 30.0, 1 / 60)
    no_bag = {"odom_s": empty, "odom_v": empty, "odom_w": empty, "cmd_s": empty, "cmd_v": empty}
    right = cons.check_turn(_streams(**no_bag, pelvis_yaw=_turning(xs, -90.0)))
    assert right.status is cons.Status.CONTRADICTION
    assert "xsens.mvnx turns right 90° where circuit left-wide turns left 90°" in right.message
    left = cons.check_turn(_streams(**no_bag, pelvis_yaw=_turning(xs, 80.0)))
    assert left.status is cons.Status.PASS, left


def test_turn_tolerates_the_suits_heading_drift_but_not_a_missing_turn() -> None:
    s = _streams()
    t, xs = s.odom_s, s.xsens_s
    heading_rate = np.gradient(_turning(t, 90.0), t)  # the walker turns left 90°
    # A magnetic drift of 10°/min and a 6° step: the pelvis still turns left with the walker.
    drift = np.radians(10.0 / 60.0) * xs + np.radians(6.0) * (xs > 20.0)
    ok = cons.check_turn(_streams(odom_w=heading_rate, pelvis_yaw=_turning(xs, 90.0) + drift))
    assert ok.status is cons.Status.PASS, ok
    straight = cons.check_turn(_streams(odom_w=heading_rate, pelvis_yaw=np.zeros_like(xs)))
    assert straight.status is cons.Status.CONTRADICTION
    assert "xsens.mvnx does not turn (+0°) where the odometry in walker.bag turns left 90°" in (
        straight.message
    )


def test_the_odometry_turning_another_way_or_radius_than_the_circuit() -> None:
    s = _streams()
    t = s.odom_s
    right = cons.check_turn(_streams(odom_w=np.gradient(_turning(t, -90.0), t)))
    assert "the odometry in walker.bag turns right 90° where circuit left-wide turns left" in (
        right.message
    )
    # A quarter turn at 0.7 m/s and 0.47 rad/s: R = 1.5 m as scheduled; R = 0.7 m is not.
    w = np.gradient(_turning(t, 90.0, start=10.0, length=np.pi / 2 / 0.47), t)
    wide = cons.check_turn(_streams(odom_w=w, odom_v=np.where(w > 0, 0.7, s.odom_v)))
    assert wide.status is cons.Status.PASS and abs(wide.evidence["odometry_radius_m"] - 1.5) < 0.1
    tight = cons.check_turn(_streams(odom_w=w, odom_v=np.where(w > 0, 0.33, s.odom_v)))
    assert "turns on a radius of 0.70 m where circuit left-wide has R = 1.5 m" in tight.message


def _walking_streams(suit_start: float, suit_stop: float) -> cons.TrialStreams:
    s = _streams()
    xs = s.xsens_s
    # The walker drives from 5 to 22 s; the suit's pelvis with a gait sway on its speed.
    pelvis = _trapezoid(xs, 0.7, suit_start, suit_stop) * (1 + 0.2 * np.sin(2 * np.pi * 1.8 * xs))
    return _streams(pelvis_speed=pelvis)


def test_walking_with_the_walker_passes_and_standing_while_it_drives_does_not() -> None:
    with_it = cons.check_walking(_walking_streams(5.5, 22.5))  # half a second behind it
    assert with_it.status is cons.Status.PASS, with_it
    short = cons.check_walking(_walking_streams(5.5, 14.0))  # a faster trial's recording
    assert short.status is cons.Status.CONTRADICTION
    assert "xsens.mvnx stands still for" in short.message
    assert "while the walker drives at" in short.message
    late = cons.check_walking(_walking_streams(10.0, 28.0))
    assert "walks at" in late.message and "while the walker stands" in late.message


def _evidence(key: str, trigger_s: float, offset_s: float | None) -> TrialEvidence:
    trigger_ns = round((1_700_000_000 + trigger_s) * 1e9)
    rec_ms = None if offset_s is None else round((trigger_ns + offset_s * 1e9) / 1e6)
    return TrialEvidence(
        key=key, subject=key.split("/")[0], trigger_start_ns=trigger_ns, trigger_stop_ns=None,
        rec_date_ms=rec_ms, n_frames=1200, rate_hz=60.0, duration_s=20.0, bag_start_ns=trigger_ns,
        motion=None, xsens_file="/raw/S01/T01/xsens.mvnx", walker_file="/raw/S01/T01/walker.bag",
    )  # fmt: skip


def test_recording_dates_pool_per_subject_and_judge_only_with_a_majority() -> None:
    # S01's MVN PC runs 1.234 s ahead, with start-up jitter; S02 another day, 40 s ahead: each
    # session has its own clock. S01/T04 is 61 s off its session.
    evidences = [
        _evidence("S01/T01", 0, 1.234), _evidence("S01/T02", 90, 1.250),
        _evidence("S01/T03", 180, 1.241), _evidence("S01/T04", 270, 62.2),
        _evidence("S02/T01", 7200, 40.0), _evidence("S02/T02", 7290, 40.01),
        _evidence("S02/T03", 7380, 40.002),
        _evidence("S03/T01", 0, 3.0), _evidence("S03/T02", 90, 33.0),  # too few to pool
        _evidence("S04/T01", 0, 1.0), _evidence("S04/T02", 90, 30.0),  # no majority
        _evidence("S04/T03", 180, 60.0), _evidence("S04/T04", 270, None),
    ]  # fmt: skip
    verdicts = cons.check_recording_dates(evidences)
    statuses = {key: v.status for key, v in verdicts.items()}
    contradicted = {k for k, s in statuses.items() if s is cons.Status.CONTRADICTION}
    assert contradicted == {"S01/T04"}
    assert abs(verdicts["S01/T04"].evidence["deviation_s"] - (62.2 - 1.241)) < 0.01
    assert all(statuses[f"S02/T0{k}"] is cons.Status.PASS for k in (1, 2, 3))
    assert "too few" in verdicts["S03/T01"].message
    assert "scatter" in verdicts["S04/T01"].message
    assert "no recording date" in verdicts["S04/T04"].message


def test_every_limit_is_in_the_docs_thresholds_table() -> None:
    from dataclasses import fields

    docs = Path(__file__).resolve().parents[2] / "docs" / "internals.md"
    text = docs.read_text(encoding="utf-8")
    table = text[text.index("The thresholds (`consistency.LIMITS`)") :]
    table = table[: table.index("\nCost:")]
    rows = [line.split("|")[1] for line in table.splitlines() if line.startswith("| `")]
    named = set(re.findall(r"`(\w+)`", " ".join(rows)))
    assert named == {f.name for f in fields(cons.Limits)}
