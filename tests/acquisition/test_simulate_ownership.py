"""`simulate` never writes over recordings: a lab's raw/ is refused, a real trial folder kept."""

from __future__ import annotations

import json
import subprocess
import sys
from pathlib import Path

from shared_acquisition import TINY_SEED, Acquisition
from walkit_data.acquisition.simulate import simulate

CLI = [sys.executable, "-m", "walkit_data.cli"]


def _tree(root: Path) -> dict[str, bytes]:
    return {p.relative_to(root).as_posix(): p.read_bytes() for p in root.rglob("*") if p.is_file()}


def _recording(trial: Path) -> None:
    """A lab's recorded trial: its bag and Xsens export, no truth.json."""
    trial.mkdir(parents=True)
    (trial / "walker.bag").write_bytes(b"#ROSBAG V2.0\n a real recording")
    (trial / "xsens.mvnx").write_text("<mvnx/>\n")


def test_simulate_into_a_folder_of_real_recordings_is_refused(tmp_path: Path) -> None:
    lab = tmp_path / "raw"
    _recording(lab / "S01" / "T01")
    (lab / "subjects.csv").write_text("subject,gender,age,height_cm,mass_kg\nS01,f,30,170,60\n")
    before = _tree(lab)
    result = subprocess.run(
        [*CLI, "simulate", "--subjects", "1", "--trials", "1", "--out", str(lab)],
        capture_output=True,
        text=True,
        check=False,
    )
    assert result.returncode == 2, result.stderr
    first = result.stderr.splitlines()[0]
    assert first.startswith(f"error: {lab}: not empty and not written by walkit-data simulate")
    assert "Traceback" not in result.stderr
    assert _tree(lab) == before


def test_a_recorded_trial_in_a_simulated_folder_is_left_alone(
    one_trial_raw: Acquisition, small_protocol: Path, tmp_path: Path
) -> None:
    protocol = small_protocol
    raw = one_trial_raw.copy(tmp_path).raw  # as `simulate --trials 1 --seed 0` writes it
    reference = _tree(raw)
    _recording(raw / "S02" / "T01")  # a person copied a real subject in
    (raw / "S02" / "schedule.csv").write_text("trial,circuit\nT01,right-wide\n")
    recorded = _tree(raw / "S02")
    seed = str(TINY_SEED)  # one_trial_raw's: its S01 is complete, and stays as it is
    arguments = ["--subjects", "2", "--trials", "1", "--seed", seed, "--protocol", str(protocol)]
    result = subprocess.run(
        [*CLI, "simulate", *arguments, "--out", str(raw)],
        capture_output=True,
        text=True,
        check=False,
    )
    assert result.returncode == 1, result.stderr
    failed = [line for line in result.stderr.splitlines() if line.startswith("failed:")]
    reason = "holds trial folders simulate did not write (T01); left as is"
    assert failed == [f"failed: S02: {raw / 'S02'}: {reason}"]
    assert _tree(raw / "S02") == recorded  # the recording and its schedule are untouched
    # S01 stayed what the first run wrote; the subjects list now has both.
    for name, data in reference.items():
        if name.startswith("S01/"):
            assert (raw / name).read_bytes() == data, name
    marker = json.loads((raw / ".walkit-data").read_text())
    assert marker["stage"] == "simulate"


def test_plan_into_a_persons_folder_is_refused_and_into_its_own_rewritten(tmp_path: Path) -> None:
    mine = tmp_path / "plan"
    mine.mkdir()
    (mine / "trajectory.csv").write_text("t,v\n0,0\n")
    command = [*CLI, "plan", "--circuit", "right-tight", "--speed", "0.7", "--out", str(mine)]
    refused = subprocess.run(command, capture_output=True, text=True, check=False)
    assert refused.returncode == 2, refused.stderr
    assert refused.stderr.splitlines() == [
        f"error: {mine}: not empty and not written by walkit-data plan (no .walkit-data "
        "marker); choose an empty or new folder"
    ]
    assert sorted(p.name for p in mine.iterdir()) == ["trajectory.csv"]
    own = tmp_path / "own-plan"
    command[-1] = str(own)
    first = subprocess.run(command, capture_output=True, text=True, check=False)
    again = subprocess.run(command, capture_output=True, text=True, check=False)
    assert first.returncode == again.returncode == 0, first.stderr + again.stderr
    assert sorted(p.name for p in own.iterdir() if not p.name.startswith(".")) == [
        "plan.csv",
        "plan.png",
    ]


def test_a_subject_folder_holding_a_participants_zip_and_schedule_is_left_whole(
    one_trial_raw: Acquisition, small_protocol: Path, tmp_path: Path
) -> None:
    protocol = small_protocol
    raw = one_trial_raw.copy(tmp_path).raw  # as `simulate --trials 1 --seed 0` writes it
    (raw / "S02").mkdir()
    (raw / "S02" / "Participant_2.zip").write_bytes(b"PK\x05\x06" + bytes(18))  # a real export
    (raw / "S02" / "schedule.csv").write_text("trial,circuit\nT01,left-tight\n")  # theirs
    (raw / "S03").mkdir()
    (raw / "S03" / "schedule.csv").write_text("trial,circuit\nT01,right-wide\n")  # planned
    before = _tree(raw)
    seed = str(TINY_SEED)  # one_trial_raw's: its S01 is complete, and stays as it is
    arguments = ["--subjects", "3", "--trials", "1", "--seed", seed, "--protocol", str(protocol)]
    result = subprocess.run(
        [*CLI, "simulate", *arguments, "--out", str(raw), "-q"],
        capture_output=True,
        text=True,
        check=False,
    )
    assert result.returncode == 1, result.stderr
    failed = [line for line in result.stderr.splitlines() if line.startswith("failed:")]
    assert failed == [
        f"failed: S02: {raw / 'S02'}: holds files simulate did not write "
        "(Participant_2.zip, schedule.csv); left as is",
        f"failed: S03: {raw / 'S03'}: holds files simulate did not write (schedule.csv); "
        "left as is",
    ]
    after = _tree(raw)
    for name, data in before.items():
        if name not in (".walkit-data", "subjects.csv"):  # simulate's own: the marker lists them
            assert after[name] == data, name
    assert not [name for name in after if name.startswith(("S02/T", "S03/T"))]
    assert sorted(json.loads((raw / ".walkit-data").read_text())["files"]) == [
        "S01/schedule.csv",
        "acquisition.toml",
        "subjects.csv",
    ]


def test_a_raw_folder_of_an_earlier_simulate_is_still_simulates(
    one_trial_raw: Acquisition, small_protocol: Path, tmp_path: Path
) -> None:
    protocol = small_protocol
    raw = one_trial_raw.copy(tmp_path).raw  # as `simulate --trials 1 --seed 0` writes it
    marker = json.loads((raw / ".walkit-data").read_text())
    del marker["files"]  # as an earlier walkit-data wrote it: no list of files
    (raw / ".walkit-data").write_text(json.dumps(marker))
    schedule = (raw / "S01" / "schedule.csv").read_text()
    other = simulate(raw, subjects=1, seed=4, trials=1, protocol_path=protocol, show_progress=False)
    assert other.ok and [r.label for r in other.written] == ["S01/T01"]
    assert (raw / "S01" / "schedule.csv").read_text() != schedule  # its own, rewritten


def test_a_persons_acquisition_file_in_a_simulated_folder_is_refused(
    one_trial_raw: Acquisition, small_protocol: Path, tmp_path: Path
) -> None:
    protocol = small_protocol
    raw = one_trial_raw.copy(tmp_path).raw  # as `simulate --trials 1 --seed 0` writes it
    marker = json.loads((raw / ".walkit-data").read_text())
    del marker["files"]  # an earlier simulate's folder, and then a lab's own acquisition.toml
    (raw / ".walkit-data").write_text(json.dumps(marker))
    (raw / "acquisition.toml").write_text('[topics]\nodom = "/odom"\n')
    before = _tree(raw)
    result = subprocess.run(
        [*CLI, "simulate", "--subjects", "1", "--trials", "1", "--protocol", str(protocol),
         "--out", str(raw), "-q"],
        capture_output=True,
        text=True,
        check=False,
    )  # fmt: skip
    assert result.returncode == 2, result.stderr
    assert result.stderr.strip() == (
        f"error: {raw / 'acquisition.toml'}: not written by walkit-data simulate; left as is "
        "(choose another --out)"
    )
    assert _tree(raw) == before
