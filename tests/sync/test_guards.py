"""Plausibility guards (issue 13): what cannot be right is refused with one line, never synced.

The corpus (`CASES`) starts from one simulated trial and breaks one thing per case, the way a
lab's files go wrong: an Xsens recording from another trial (much shorter, much longer, 240 Hz
MVNX v3 with 4 frames), one cut short, topics of the wrong type for their role, a std_msgs/Bool
trigger, misspelt keys in acquisition.toml, the protocol and the QC thresholds. Each case runs
the real command line in this process and checks its exit code, its first line of output, the
trial's status and reason in synced/index.parquet, and that a refused trial leaves no output.
"""

from __future__ import annotations

import json
import re
import shutil
import sys
from collections.abc import Callable
from dataclasses import dataclass, field
from pathlib import Path
from typing import Any

import bag_factory as bf
import mvnx_factory as mf
import numpy as np
import pandas as pd
import pytest

from walkit_data import cli, contracts
from walkit_data.acquisition.simulate import SimulateOptions, simulate
from walkit_data.config_keys import ConfigKeyError, check_keys, nearest_key
from walkit_data.errors import ProtocolError
from walkit_data.labelling.errors import ThresholdsError
from walkit_data.labelling.qc import load_thresholds
from walkit_data.protocols import load_protocol
from walkit_data.sync import guards
from walkit_data.sync.clock import ClockModel, ClockSolution, TrialEvidence
from walkit_data.sync.errors import BagError, GuardError
from walkit_data.sync.trial import bool_trigger_edges

S = 1_000_000_000
TRIAL = "S01/T01"


# -- the simulated trial every case starts from -----------------------------------------------


@pytest.fixture(scope="module")
def base(small_protocol: Path, tmp_path_factory: pytest.TempPathFactory) -> Path:
    raw = tmp_path_factory.mktemp("guards") / "raw"
    simulate(
        raw,
        subjects=1,
        seed=21,
        trials=1,
        protocol_path=small_protocol,
        options=SimulateOptions(mvn_clock="shared"),
        show_progress=False,
    )
    return raw


def _trial(raw: Path) -> Path:
    return raw / TRIAL


def _normal_frames(text: str) -> list[int]:
    return [m.start() for m in re.finditer(r'<frame [^>]*type="normal"', text)]


def _cut_mvnx(raw: Path, keep: Callable[[int], int]) -> int:
    """Keep the first keep(n) normal frames of the trial's MVNX (a clean file, closed)."""
    path = _trial(raw) / contracts.MVNX_FILE
    text = path.read_text(encoding="utf-8")
    starts = _normal_frames(text)
    kept = keep(len(starts))
    end = text.index("</frames>")
    path.write_text(text[: starts[kept]] + text[end:], encoding="utf-8")
    return kept


def _frames(raw: Path) -> int:
    return len(_normal_frames((_trial(raw) / contracts.MVNX_FILE).read_text(encoding="utf-8")))


def _foreign_mvnx(raw: Path, **spec: Any) -> None:
    """Another recording's MVNX in place of the trial's."""
    mf.write_mvnx(_trial(raw) / contracts.MVNX_FILE, mf.MvnxSpec(**spec))


def _rewrite(
    raw: Path,
    role: str,
    convert: Callable[[int, Any], list[tuple[int, Any]]],
    msgtype: str | None = None,
) -> None:
    """Rewrite the trial's bag, passing the messages of one role's topic through `convert`."""
    bag = _trial(raw) / contracts.BAG_FILE
    topic = _topics(raw)[role]
    original = bag.with_name("original.bag")
    bag.rename(original)
    bf.rewrite_ros1(original, bag, topic, convert, msgtype=msgtype)
    original.unlink()


def _topics(raw: Path) -> dict[str, str]:
    import tomllib

    data = tomllib.loads((raw / contracts.ACQUISITION_FILE).read_text(encoding="utf-8"))
    return {**contracts.DEFAULT_TOPICS, **data.get("topics", {})}


def _retype(role: str, msgtype: str, **fields: Any) -> Callable[[Path], list[str]]:
    def prepare(raw: Path) -> list[str]:
        def convert(rx: int, message: Any) -> list[tuple[int, Any]]:
            header = getattr(message, "header", None)
            extra = (
                {"header": header} if header is not None and "header" in _fields(msgtype) else {}
            )
            return [(rx, bf.blank_msg(msgtype, **extra, **fields))]

        _rewrite(raw, role, convert, msgtype)
        return []

    return prepare


def _fields(msgtype: str) -> set[str]:
    return {name for name, _ in bf.TS1.fielddefs[msgtype][1]}


def _bool_trigger(levels: dict[str, list[tuple[int, bool]]]) -> Callable[[Path], list[str]]:
    """The trigger as std_msgs/Bool: each Header edge becomes (offset in ms, level) messages."""

    def prepare(raw: Path) -> list[str]:
        def convert(rx: int, message: Any) -> list[tuple[int, Any]]:
            return [
                (rx + offset_ms * 1_000_000, bf.blank_msg("std_msgs/msg/Bool", data=level))
                for offset_ms, level in levels[message.frame_id]
            ]

        _rewrite(raw, "trigger", convert, "std_msgs/msg/Bool")
        return []

    return prepare


def _drop_stop_trigger(raw: Path) -> None:
    _rewrite(raw, "trigger", lambda rx, m: [] if m.frame_id == "stop" else [(rx, m)])


# -- the corpus -------------------------------------------------------------------------------


@dataclass(frozen=True)
class Case:
    """One input of the corpus: how to break the trial, and what must come of it."""

    name: str
    prepare: Callable[[Path], list[str]]  # breaks raw/ in place; returns the command line
    exit_code: int
    first_line: str  # regex the first line of output must match
    reason: str | None = None  # regex of the trial's reason in index.parquet (None: synced)
    check: Callable[[dict[str, Any]], None] | None = None  # on sync.json of a synced trial
    command: str = "sync"  # sync | protocol | label-qc
    notes: list[str] = field(default_factory=list)


def _sync_args(*options: str) -> Callable[[Path], list[str]]:
    def prepare(raw: Path) -> list[str]:
        return list(options)

    return prepare


def _then(
    first: Callable[[Path], Any], args: Callable[[Path], list[str]] | None = None
) -> Callable[[Path], list[str]]:
    def prepare(raw: Path) -> list[str]:
        first(raw)
        return [] if args is None else args(raw)

    return prepare


def _plausible(sync: dict[str, Any]) -> None:
    assert abs(sync["xsens_clock_ppm"]) <= 50.0
    assert sync["guards"]["max_drift_ppm"] == guards.MAX_DRIFT_PPM
    duration = sync["guards"]["duration"]
    assert duration["within"] and not duration["accepted_by_option"]


def _accepted_drift(sync: dict[str, Any]) -> None:
    # 30 frames (0.5 s) missing from the end: the stop edge says the clock ran slow
    assert sync["xsens_clock_ppm"] < -10_000
    assert sync["guards"]["drift_accepted_by_option"] and sync["guards"]["max_drift_ppm"] == 1e5
    assert any("accepted by --allow-clock-drift-ppm" in w for w in sync["warnings"])


def _accepted_duration(sync: dict[str, Any]) -> None:
    assert sync["guards"]["duration"]["accepted_by_option"]
    assert sync["guards"]["allow_duration_mismatch"]
    assert abs(sync["xsens_clock_ppm"]) <= 50.0  # the stop edge did not bound the drift
    assert any("--allow-duration-mismatch" in w for w in sync["warnings"])


def _bool_read(sync: dict[str, Any]) -> None:
    _plausible(sync)
    assert any("std_msgs/Bool" in w for w in sync["warnings"])
    assert sync["evidence"]["trigger_stop_ns"] > sync["evidence"]["trigger_start_ns"]


def _write(path: Path, text: str) -> Path:
    path.write_text(text, encoding="utf-8")
    return path


def _protocol_case(text: str) -> Callable[[Path], list[str]]:
    def prepare(raw: Path) -> list[str]:
        path = _write(raw.parent / "lab-protocol.toml", text)
        return ["show", "--protocol", str(path)]

    return prepare


def _thresholds_case(text: str) -> Callable[[Path], list[str]]:
    def prepare(raw: Path) -> list[str]:
        path = _write(raw.parent / "lab-qc.toml", text)
        (raw.parent / "synced").mkdir()
        return [str(raw.parent / "synced"), "--out", str(raw.parent / "reports"),
                "--thresholds", str(path)]  # fmt: skip

    return prepare


def _topics_key(raw: Path) -> None:
    path = raw / contracts.ACQUISITION_FILE
    text = path.read_text(encoding="utf-8")
    _write(path, text.replace("[topics]\n", '[topics]\nodometry = "/walker/odom"\n', 1))


def _no_trigger_no_motion(raw: Path) -> None:
    """No trigger, an MVNX without pelvis kinematics and no trusted anchor: nothing aligns.

    Without orientation either: the consistency checks then have nothing to compare (a random
    orientation turns where the walker does not, and would refuse the trial first)."""
    n = _frames(raw)
    _rewrite(raw, "trigger", lambda rx, m: [])
    kept_out = ("position", "velocity", "orientation")
    channels = tuple(c for c in mf.ALL_CHANNELS if c not in kept_out)
    # the bag's span runs from the first camera frame, a pre-roll before the suit started
    _foreign_mvnx(raw, n_frames=n + 20, channels=channels, start_ms=1_000)


# the schedule lists the protocol's 4 trials, 1 is simulated: the others are skipped
ONE_LINE = r"^sync: 0 ok, 1 failed, 3 skipped \(1 failed, 3 no raw data\)"
SYNCED = r"^sync: 1 ok, 0 failed, 3 skipped \(3 no raw data, 1 synced\)"
CASES = [
    Case("correct trial", _sync_args(), 0, SYNCED, check=_plausible),
    Case(
        "mvnx from another recording, much shorter (30 %)",
        _then(lambda raw: _foreign_mvnx(raw, n_frames=int(0.3 * _frames(raw)))),
        1, ONE_LINE,
        r"xsens\.mvnx lasts \d+\.\d s but the trial's trigger span is \d+\.\d s: another "
        r"recording, or cut\? \(--allow-duration-mismatch accepts it\)",
    ),
    Case(
        "mvnx from another recording, much longer (+10 s)",
        _then(lambda raw: _foreign_mvnx(raw, n_frames=_frames(raw) + 600)),
        1, ONE_LINE, r"xsens\.mvnx lasts \d+\.\d s but the trial's trigger span is",
    ),
    Case(
        "mvnx v3 at 240 Hz with 4 frames",
        _then(lambda raw: _foreign_mvnx(raw, n_frames=4, frame_rate=240, version=3)),
        1, ONE_LINE, r"xsens\.mvnx lasts 0\.017 s but the trial's trigger span is",
    ),
    Case(
        "mvnx cut to half",
        _then(lambda raw: _cut_mvnx(raw, lambda n: n // 2)),
        1, ONE_LINE, r"lasts \d+\.\d s but the trial's trigger span is .*another recording, or cut",
    ),
    Case(
        "mvnx missing its last 0.5 s (within the length allowance): the drift guard",
        _then(lambda raw: _cut_mvnx(raw, lambda n: n - 30)),
        1, ONE_LINE,
        r"xsens\.mvnx: \d+ frames at 60 Hz in a \d+\.\d\d s trigger span mean an Xsens clock "
        r"drift of -\d+ ppm, beyond \+-200 ppm .*--allow-clock-drift-ppm N accepts it",
    ),
    Case(
        "mvnx missing its last 0.5 s, --allow-clock-drift-ppm 100000",
        _then(
            lambda raw: _cut_mvnx(raw, lambda n: n - 30),
            _sync_args("--allow-clock-drift-ppm", "100000"),
        ),
        0, SYNCED, check=_accepted_drift,
    ),
    Case(
        "mvnx cut to half, --allow-duration-mismatch",
        _then(
            lambda raw: _cut_mvnx(raw, lambda n: n // 2), _sync_args("--allow-duration-mismatch")
        ),
        0, SYNCED, check=_accepted_duration,
    ),
    Case(
        "no stop trigger, correct mvnx",
        _then(_drop_stop_trigger), 0, SYNCED,
        check=lambda sync: (
            _plausible(sync),
            sync["guards"]["duration"]["reference"].startswith("recording's span"),
        ),
    ),
    Case(
        "no stop trigger, mvnx cut to half: compared with the bag's span",
        _then(lambda raw: (_drop_stop_trigger(raw), _cut_mvnx(raw, lambda n: n // 2))),
        1, ONE_LINE,
        r"lasts \d+\.\d s but the trial's recording's span from the start trigger \(no stop "
        r"trigger\) is \d+\.\d s",
    ),
    Case(
        "rgb topic carrying sensor_msgs/CameraInfo",
        _retype("rgb", "sensor_msgs/msg/CameraInfo"), 1, ONE_LINE,
        r"walker\.bag: topic /camera_lower/color/image_raw/compressed has type "
        r"sensor_msgs/msg/CameraInfo, but its role rgb needs sensor_msgs/Image or "
        r"sensor_msgs/CompressedImage",
    ),
    Case(
        "depth topic carrying sensor_msgs/CameraInfo",
        _retype("depth", "sensor_msgs/msg/CameraInfo"), 1, ONE_LINE,
        r"topic /camera_lower/depth/\S+ has type sensor_msgs/msg/CameraInfo, but its role depth",
    ),
    Case(
        "odom topic carrying geometry_msgs/Twist",
        _retype("odom", "geometry_msgs/msg/Twist"), 1, ONE_LINE,
        r"topic /walker/odom has type geometry_msgs/msg/Twist, but its role odom needs "
        r"nav_msgs/Odometry",
    ),
    Case(
        "cmd_vel topic carrying geometry_msgs/TwistStamped",
        _retype("cmd_vel", "geometry_msgs/msg/TwistStamped"), 1, ONE_LINE,
        r"topic /walker/cmd_vel has type geometry_msgs/msg/TwistStamped, but its role cmd_vel "
        r"needs geometry_msgs/Twist",
    ),
    Case(
        "joy topic carrying std_msgs/String",
        _retype("joy", "std_msgs/msg/String", data="press"), 1, ONE_LINE,
        r"topic /joy has type std_msgs/msg/String, but its role joy needs sensor_msgs/Joy",
    ),
    Case(
        "trigger topic carrying std_msgs/String",
        _retype("trigger", "std_msgs/msg/String", data="start"), 1, ONE_LINE,
        r"topic /walker/trigger has type std_msgs/msg/String, but its role trigger needs "
        r"std_msgs/Header, a message with a header, or std_msgs/Bool",
    ),
    Case(
        "trigger as std_msgs/Bool (rising start, falling stop)",
        _bool_trigger({"start": [(0, True)], "stop": [(0, False)]}), 0, SYNCED, check=_bool_read,
    ),
    Case(
        "trigger as std_msgs/Bool published as a level (repeats)",
        _bool_trigger(
            {"start": [(-200, False), (-100, False), (0, True), (100, True)],
             "stop": [(0, False), (100, False)]}
        ),
        0, SYNCED, check=_bool_read,
    ),
    Case(
        "trigger as std_msgs/Bool with two pulses",
        _bool_trigger({"start": [(0, True), (50, False), (100, True)], "stop": [(0, False)]}),
        1, ONE_LINE,
        r"trigger topic /walker/trigger is std_msgs/Bool with 2 rising and 2 falling edges",
    ),
    Case(
        "trigger as sensor_msgs/TimeReference (edge in its header)",
        _retype("trigger", "sensor_msgs/msg/TimeReference"), 0, SYNCED, check=_plausible,
    ),
    Case(
        "no trigger, no pelvis motion, no trusted anchor",
        _then(_no_trigger_no_motion), 1, ONE_LINE,
        r"^S01/T01: cannot align the Xsens clock of \S+xsens\.mvnx and \S+walker\.bag: no start "
        r"trigger",
    ),
    Case(
        "acquisition.toml [topics] odometry = ...",
        _then(_topics_key), 1,
        r"^error: \S+acquisition\.toml: unknown key 'odometry' in \[topics\] \(did you mean "
        r"'odom'\?\)$",
    ),
    Case(
        "protocol with speedz = [...]",
        _protocol_case('extends = "walkit"\nname = "lab"\nspeedz = [0.4]\n'), 1,
        r"^error: \S+lab-protocol\.toml: unknown key 'speedz' in the protocol \(did you mean "
        r"'speeds_mps'\?\)$",
        command="protocol",
    ),
    Case(
        "protocol [phases] standing_befor_s",
        _protocol_case('extends = "walkit"\nname = "lab"\n[phases]\nstanding_befor_s = 4.0\n'),
        1, r"unknown key 'standing_befor_s' in \[phases\] \(did you mean 'standing_before_s'\?\)",
        command="protocol",
    ),
    Case(
        "QC thresholds [joy_xsens] (a misspelt check)",
        _thresholds_case("[joy_xsens]\nwarn = 500\n"), 1,
        r"^error: \S+lab-qc\.toml: unknown key 'joy_xsens' in the QC thresholds \(did you mean "
        r"'joy_xsens_ms'\?\)$",
        command="label-qc",
    ),
    Case(
        "QC thresholds [joy_xsens_ms] wran = 500",
        _thresholds_case("[joy_xsens_ms]\nwran = 500\n"), 1,
        r"unknown key 'wran' in \[joy_xsens_ms\] \(did you mean 'warn'\?\)", command="label-qc",
    ),
    Case(
        "QC thresholds [durations] turns",
        _thresholds_case("[durations]\nturns = [1.0, 9.0]\n"), 1,
        r"unknown key 'turns' in \[durations\] \(did you mean 'turn'\?\)", command="label-qc",
    ),
]  # fmt: skip


def _run(args: list[str], capsys: pytest.CaptureFixture[str]) -> tuple[int, list[str]]:
    """The console script's main() in this process: exit code and lines of output."""
    old = sys.argv
    sys.argv = ["walkit-data", *args]
    try:
        cli.main()
        code = 0
    except SystemExit as exc:
        code = int(exc.code or 0)
    finally:
        sys.argv = old
    captured = capsys.readouterr()
    lines = [line for line in (captured.err + captured.out).splitlines() if line.strip()]
    return code, lines


@pytest.mark.parametrize("case", CASES, ids=[case.name for case in CASES])
def test_corpus_case(
    case: Case,
    base: Path,
    tmp_path: Path,
    capsys: pytest.CaptureFixture[str],
    monkeypatch: pytest.MonkeyPatch,
) -> None:
    monkeypatch.setenv("COLUMNS", "400")  # rich wraps at the terminal width
    raw = tmp_path / "raw"
    shutil.copytree(base, raw)
    out = tmp_path / "synced"
    options = case.prepare(raw)
    if case.command == "sync":
        args = ["sync", str(raw), "--out", str(out), "--quiet", *options]
    else:
        args = [case.command, *options]
    code, lines = _run(args, capsys)
    assert lines, "no output"
    assert re.search(case.first_line, lines[0]), lines[0]
    assert code == case.exit_code, lines
    assert not any("Traceback" in line for line in lines)
    if case.command != "sync" or (code != 0 and case.reason is None):
        assert len(lines) == 1, lines  # a configuration error: one line, nothing synced
        assert not (out / TRIAL).exists()
        return
    index = pd.read_parquet(out / contracts.INDEX_FILE)
    (row,) = index[index.trial == "T01"].itertuples()
    if case.reason is None:
        assert row.status == "ok", row.reasons
        sync = json.loads((out / TRIAL / contracts.SYNC_FILE).read_text())
        assert case.check is not None
        case.check(sync)
        return
    assert row.status == "failed"
    assert re.search(case.reason, row.reasons), row.reasons
    assert "\n" not in row.reasons and row.reasons.startswith(f"{TRIAL}: ")
    assert not (out / TRIAL).exists()  # nothing half-written, no stale output


def test_corpus_has_the_issue_cases() -> None:
    assert len(CASES) >= 15
    assert len({case.name for case in CASES}) == len(CASES)


# -- the guards as functions ------------------------------------------------------------------


def _evidence(**fields: Any) -> TrialEvidence:
    values: dict[str, Any] = dict(
        key=TRIAL, subject="S01", trigger_start_ns=100 * S, trigger_stop_ns=127 * S,
        rec_date_ms=None, n_frames=27 * 60, rate_hz=60.0, duration_s=27.0, bag_start_ns=None,
        motion=None, xsens_file="raw/S01/T01/xsens.mvnx", walker_file="raw/S01/T01/walker.bag",
        walker_first_ns=99 * S, walker_last_ns=128 * S,
    )  # fmt: skip
    values.update(fields)
    return TrialEvidence(**values)


def test_the_issue_message_for_a_nine_second_recording() -> None:
    evidence = _evidence(n_frames=int(9.3 * 60), trigger_stop_ns=100 * S + int(27.4 * S))
    with pytest.raises(GuardError) as info:
        guards.check_duration(evidence, guards.GuardOptions())
    assert str(info.value) == (
        "S01/T01: raw/S01/T01/xsens.mvnx lasts 9.3 s but the trial's trigger span is 27.4 s: "
        "another recording, or cut? (--allow-duration-mismatch accepts it)"
    )


@pytest.mark.parametrize(
    ("span_s", "mismatch_s", "within"),
    [
        (27.0, 0.99, True),  # 1 s rules below 50 s
        (27.0, -1.01, False),
        (27.0, 1.01, False),
        (100.0, 1.9, True),  # 2 % rules above 50 s
        (100.0, -2.1, False),
    ],
)
def test_the_allowance_is_the_larger_of_two_percent_and_one_second(
    span_s: float, mismatch_s: float, within: bool
) -> None:
    evidence = _evidence(
        trigger_stop_ns=100 * S + int(span_s * S), n_frames=round((span_s + mismatch_s) * 60)
    )
    if within:
        check = guards.check_duration(evidence, guards.GuardOptions())
        assert check is not None and check.within and check.allowance_s == max(1.0, span_s / 50)
    else:
        with pytest.raises(GuardError):
            guards.check_duration(evidence, guards.GuardOptions())
        check = guards.check_duration(evidence, guards.GuardOptions(allow_duration_mismatch=True))
        assert check is not None and check.accepted_by_option


def test_a_truncated_recording_may_be_short_but_not_long() -> None:
    short = _evidence(n_frames=10 * 60, mvnx_truncated=True)
    check = guards.check_duration(short, guards.GuardOptions())
    assert check is not None and check.within and check.one_sided
    with pytest.raises(GuardError, match="truncated, yet longer than the trial"):
        guards.check_duration(
            _evidence(n_frames=40 * 60, mvnx_truncated=True), guards.GuardOptions()
        )


def test_without_triggers_the_recording_span_is_the_reference() -> None:
    evidence = _evidence(trigger_start_ns=None, trigger_stop_ns=None, n_frames=10 * 60)
    with pytest.raises(GuardError, match=r"recording's span \(no trigger\) is 29\.0 s"):
        guards.check_duration(evidence, guards.GuardOptions())
    assert (
        guards.check_duration(
            _evidence(walker_last_ns=None, trigger_stop_ns=None), guards.GuardOptions()
        )
        is None
    )


def test_stop_edge_drift_guard_and_its_option() -> None:
    cut = _evidence(n_frames=27 * 60 - 30)  # 0.5 s missing: about -18 500 ppm
    with pytest.raises(GuardError, match=r"drift of -1[78]\d{3} ppm, beyond \+-200 ppm"):
        guards.check_stop_drift(cut, guards.GuardOptions())
    guards.check_stop_drift(cut, guards.GuardOptions(max_drift_ppm=20_000))
    guards.check_stop_drift(_evidence(), guards.GuardOptions())  # the true length passes
    # accepting a length mismatch: the stop edge no longer bounds the drift
    guards.check_stop_drift(
        _evidence(n_frames=27 * 60 - 30, duration_mismatch_accepted=True), guards.GuardOptions()
    )


def test_solved_drift_beyond_the_limit_fails_naming_its_source() -> None:
    evidence = _evidence(trigger_stop_ns=None)

    def solution(ppm: float) -> ClockSolution:
        return ClockSolution(
            ClockModel(100 * S, ppm), "trigger+pooled-latency+motion", 1.0, 10.0, {}, []
        )

    guards.check_drift(evidence, solution(-199.0), guards.GuardOptions())
    with pytest.raises(
        GuardError, match=r"drift \+350 ppm \(from the motion fit\) is beyond \+-200"
    ):
        guards.check_drift(evidence, solution(350.0), guards.GuardOptions())
    guards.check_drift(evidence, solution(350.0), guards.GuardOptions(max_drift_ppm=400))


@pytest.mark.parametrize(
    ("levels", "edges"),
    [
        ([True, False], ["start", "stop"]),
        ([False, False, True, True, True, False, False], ["start", "stop"]),
        ([True], ["start"]),  # no stop: like a Header trigger without its stop edge
        ([False, True, True], ["start"]),
        ([False, False], []),
    ],
)
def test_bool_trigger_levels_become_edges(levels: list[bool], edges: list[str]) -> None:
    times = [10 * k for k in range(len(levels))]
    found = bool_trigger_edges(times, levels, topic="/t", path=Path("w.bag"), trial=TRIAL)
    assert [edge for _, edge in found] == edges
    first_true = levels.index(True) if True in levels else None
    if first_true is not None:
        assert found[0][0] == times[first_true]


def test_bool_trigger_with_two_pulses_or_opening_high_is_refused() -> None:
    with pytest.raises(BagError, match="already high when the bag starts"):
        bool_trigger_edges(
            [0, 1, 2, 3], [True, True, False, False], topic="/t", path=Path("w.bag"), trial=TRIAL
        )
    with pytest.raises(BagError, match="2 rising and 1 falling"):
        bool_trigger_edges(
            [0, 1, 2], [True, False, True], topic="/t", path=Path("w.bag"), trial=TRIAL
        )


# -- configuration keys -----------------------------------------------------------------------


@pytest.mark.parametrize(
    ("key", "nearest"),
    [("speedz", "speeds_mps"), ("Speeds_MPS", "speeds_mps"), ("repetition", "repetitions"),
     ("lightning", "lighting"), ("circuit", "circuits"), ("zzz", None)],
)  # fmt: skip
def test_nearest_key(key: str, nearest: str | None) -> None:
    allowed = ("name", "description", "circuits", "speeds_mps", "repetitions", "lighting")
    assert nearest_key(key, allowed) == nearest


def test_check_keys_names_the_key_the_table_and_the_file() -> None:
    check_keys({"rgb": "/a"}, contracts.DEFAULT_TOPICS, "[topics]")
    with pytest.raises(ConfigKeyError) as info:
        check_keys({"rgb": "/a", "trig": "/b"}, contracts.DEFAULT_TOPICS, "[topics]", path="a.toml")
    assert str(info.value) == "a.toml: unknown key 'trig' in [topics] (did you mean 'trigger'?)"
    with pytest.raises(ConfigKeyError, match=r"valid keys: cmd_vel, depth, joy"):
        check_keys({"zzzzzz": 1}, contracts.DEFAULT_TOPICS, "[topics]")


def test_protocol_and_thresholds_loaders_refuse_unknown_keys(tmp_path: Path) -> None:
    protocol = _write(tmp_path / "p.toml", 'extends = "walkit"\nname = "p"\nspeedz = [0.4]\n')
    with pytest.raises(ProtocolError, match="unknown key 'speedz' in the protocol"):
        load_protocol(protocol)
    circuit = _write(
        tmp_path / "c.toml",
        'extends = "walkit"\nname = "c"\n[[circuits]]\nname = "x"\ndirection = "left"\n'
        "radius = 1.0\n",
    )
    with pytest.raises(
        ProtocolError, match=r"'radius' in \[circuits\[0\]\] \(did you mean 'radius_m'"
    ):
        load_protocol(circuit)
    thresholds = _write(tmp_path / "t.toml", "[balance]\nmargin = 2\n")
    with pytest.raises(
        ThresholdsError, match=r"'margin' in \[balance\] \(did you mean 'margin_frames'"
    ):
        load_thresholds(thresholds)
    assert (
        load_thresholds(
            _write(tmp_path / "ok.toml", "[balance]\nmargin_frames = 2\n")
        ).margin_frames
        == 2
    )


def test_the_shipped_files_pass_the_key_checks() -> None:
    assert load_protocol().speeds_mps == (0.5, 0.7, 1.0)
    assert load_thresholds().limits
    assert np.isfinite(guards.allowance_s(27.0))
