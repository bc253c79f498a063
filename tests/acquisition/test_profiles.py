"""The clinical profile's effects, measured in what it writes (MVNX, the scenario's truth)."""

from __future__ import annotations

from dataclasses import dataclass
from pathlib import Path

import numpy as np
import pytest

from walkit_data.acquisition.gait import draw_subjects
from walkit_data.acquisition.mvnx import plan_recording, write_mvnx
from walkit_data.acquisition.profiles import (
    CLINICAL,
    DEFAULT,
    ProfileError,
    SimulationProfile,
    get_profile,
    profile_streams,
)
from walkit_data.acquisition.scenario import TrialScenario
from walkit_data.acquisition.scenario_builder import build_scenario, draw_setup
from walkit_data.acquisition.simulate import SimulateOptions, simulate
from walkit_data.contracts import NS_PER_S
from walkit_data.labelling.gait import detect_events, runs
from walkit_data.labelling.kinematics import quaternion_yaw
from walkit_data.protocols import load_protocol, schedule_for_subject
from walkit_data.sync.mvnx import read_mvnx

SEED = 5
START_NS = 1_700_000_000 * NS_PER_S


@dataclass
class Written:
    scenario: TrialScenario
    contacts: np.ndarray  # (n, 4) int8 as read back from the MVNX
    t_ns: np.ndarray
    pelvis_yaw: np.ndarray  # from the MVNX orientation
    foot_z: np.ndarray  # LeftFoot position z


def _scenario(profile: SimulationProfile, position: int) -> TrialScenario:
    protocol = load_protocol(None)
    subject = draw_subjects(1, SEED, profile)[0]
    spec = schedule_for_subject(protocol, 1, SEED)[position]
    return build_scenario(
        protocol,
        subject,
        spec,
        setup=draw_setup(SEED),
        seed=SEED,
        start_ns=START_NS,
        profile=profile,
    )


def _write(profile: SimulationProfile, position: int, tmp: Path) -> Written:
    scenario = _scenario(profile, position)
    recording = plan_recording(
        scenario,
        np.random.default_rng(1),
        rate_hz=60.0,
        end_ns=int(scenario.trigger_stop_ns or scenario.end_ns),
        dropout_probability=0.0,
        profile=profile,
        artefact_rng=profile_streams(SEED, "S01", scenario.spec.trial)[1],
    )
    path = tmp / f"{profile.name}-{position}.mvnx"
    write_mvnx(path, scenario, recording, label="S01-T01")
    data = read_mvnx(path, channels=("orientation", "position"), segments=("Pelvis", "LeftFoot"))
    assert data.contact_states is not None
    q = data.channel("orientation")[:, data.segments.index("Pelvis"), :]
    return Written(
        scenario=scenario,
        contacts=data.contact_states.astype(np.int8),
        t_ns=recording.frame_times_ns,
        pelvis_yaw=np.unwrap(quaternion_yaw(q)),
        foot_z=data.channel("position")[:, data.segments.index("LeftFoot"), 2],
    )


@pytest.fixture(scope="module")
def written(tmp_path_factory: pytest.TempPathFactory) -> dict[str, Written]:
    tmp = tmp_path_factory.mktemp("profiles")
    return {p.name: _write(p, 0, tmp) for p in (DEFAULT, CLINICAL)}


def _short_runs(channel: np.ndarray, below: int = 4) -> int:
    starts, ends, _ = runs(channel)
    inner = (ends - starts)[1:-1]
    return int(np.sum(inner < below))


def test_profiles_by_name() -> None:
    assert get_profile("clinical") is CLINICAL
    assert DEFAULT.is_default and not CLINICAL.is_default
    with pytest.raises(ProfileError, match="unknown simulation profile"):
        get_profile("athletes")


def test_clinical_mvnx_flickers_and_default_does_not(written: dict[str, Written]) -> None:
    default = sum(_short_runs(written["default"].contacts[:, j]) for j in range(4))
    clinical = sum(_short_runs(written["clinical"].contacts[:, j]) for j in range(4))
    assert default == 0
    assert clinical >= 10  # 1-3 frame bounces at HS/TO and brief false contacts in swing


def _step_times(w: Written) -> np.ndarray:
    events = detect_events(w.t_ns, w.contacts)
    hs = np.sort(events.loc[events["event"] == "HS", "t_ns"].to_numpy(np.int64))
    steps = np.diff(hs) / NS_PER_S
    return steps[2:-2]  # the steady part, without starting and stopping


def test_clinical_steps_are_slower_and_more_variable(written: dict[str, Written]) -> None:
    default, clinical = _step_times(written["default"]), _step_times(written["clinical"])
    cv = {name: float(np.std(s) / np.mean(s)) for name, s in (("d", default), ("c", clinical))}
    assert np.median(clinical) > np.median(default)  # slow cadence
    assert cv["c"] > 2 * cv["d"]


def test_clinical_feet_shuffle(written: dict[str, Written]) -> None:
    lift = {
        name: float(np.percentile(w.foot_z, 99) - np.percentile(w.foot_z, 1))
        for name, w in written.items()
    }
    assert lift["clinical"] < 0.6 * lift["default"]


def test_clinical_heading_is_disturbed(written: dict[str, Written]) -> None:
    for name, w in written.items():
        true_yaw = np.interp(
            w.t_ns.astype(float), w.scenario.t_ns.astype(float), w.scenario.pelvis_yaw
        )
        error_deg = np.degrees(np.abs(w.pelvis_yaw - true_yaw)).max()
        if name == "default":
            assert error_deg < 0.1
        else:
            assert error_deg > 1.0  # drift and steps of a few degrees


def test_clinical_trials_hesitate_and_step_back() -> None:
    hesitations = step_backs = 0
    delays: list[float] = []
    for position in range(8):
        s = _scenario(CLINICAL, position)
        walk_start, stop = s.intervals[1].start_ns, s.intervals[4].start_ns
        hs = np.array([e.t_ns for e in s.gait_events if e.event == "HS"])
        step_backs += int(np.any(hs < walk_start))
        walking = (s.t_ns > walk_start) & (s.t_ns < stop)
        still = walking & (np.abs(s.v_meas) < 0.01)
        rate = 240.0
        if runs(still)[2].size:
            starts, ends, values = runs(still)
            longest = max(
                ((e - b) for b, e, v in zip(starts, ends, values, strict=True) if v), default=0
            )
            hesitations += int(longest / rate >= 0.5)
        truths = [iv.start_ns for iv in s.intervals[1:]]
        delays += [
            (p.t_ns - truths[p.transition]) / NS_PER_S for p in s.joy_presses if p.kind == "normal"
        ]
    assert hesitations >= 1
    assert step_backs >= 1
    assert np.std(delays) > 0.13  # wider than the default operator's 0.1 s


def test_default_simulation_has_no_profile_traces(tmp_path: Path) -> None:
    options = SimulateOptions()
    assert options.simulation_profile() is DEFAULT
    with pytest.raises(Exception, match="unknown simulation profile"):
        simulate(
            tmp_path / "raw",
            subjects=1,
            options=SimulateOptions(profile="nope"),
            show_progress=False,
        )
