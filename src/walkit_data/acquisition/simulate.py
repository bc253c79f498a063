"""`walkit-data simulate`: a whole acquisition written as raw/ (docs/contracts.md), trial by trial.

Each trial is built in a temporary folder beside its final place and renamed when complete, so
an interrupted run leaves no partial trial. truth.json is written last and carries the hash of
everything the trial was made from (seed, subject, schedule row, setup, options, protocol,
simulator version): a rerun skips the trials whose truth.json matches and redoes the others.

Seeds: the scenario streams are acquisition.scenario_builder's; the sensor streams (camera
appearance and schedule, bag delays, Xsens contacts, faults) come from
`SeedSequence(entropy=seed, spawn_key=(4, subject, trial))`.
"""

from __future__ import annotations

import csv
import hashlib
import io
import json
import shutil
import time
import tomllib
from dataclasses import asdict, dataclass, field, replace
from pathlib import Path
from typing import Any, Literal

import numpy as np

from walkit_data.acquisition.bag import (
    BagFormat,
    BagOptions,
    DepthEncoding,
    RgbEncoding,
    camera_capture_times,
    plan_camera,
    write_walker_bag,
)
from walkit_data.acquisition.camera import CameraModel
from walkit_data.acquisition.faults import FaultRates, draw_faults
from walkit_data.acquisition.gait import draw_subjects
from walkit_data.acquisition.mvnx import plan_recording, write_mvnx
from walkit_data.acquisition.profiles import SimulationProfile, get_profile, profile_streams
from walkit_data.acquisition.scenario import SubjectProfile, TrialScenario
from walkit_data.acquisition.scenario_builder import AcquisitionSetup, build_scenario, draw_setup
from walkit_data.acquisition.truth import build_truth
from walkit_data.atomic import RUN_TAG, atomic_dir, run_id, temporary_parts, write_json, write_text
from walkit_data.contracts import (
    ACQUISITION_FILE,
    BAG_FILE,
    MVNX_FILE,
    NS_PER_S,
    ROS2_BAG_DIR,
    SCHEDULE_FILE,
    SCHEMA_VERSION,
    SUBJECTS_FILE,
    TRUTH_FILE,
    subject_id,
)
from walkit_data.errors import OutputRefusedError, WalkitError
from walkit_data.ownership import OutputClaim, Stage, own_output
from walkit_data.parallel import run_all
from walkit_data.protocols import Protocol, TrialSpec, load_protocol, schedule_for_subject
from walkit_data.protocols.schedule import schedule_text

SIMULATOR_VERSION = "a2-3"  # bump when the output of the same inputs changes
BASE_START_NS = 1_700_000_000 * NS_PER_S  # walker clock of the first trial (Nov 2023)
SUBJECT_SPACING_NS = 2 * 3600 * NS_PER_S
TRIAL_SPACING_NS = 90 * NS_PER_S


class SimulationError(WalkitError):
    """The simulation cannot start (bad options, unwritable output)."""


MvnClock = Literal["independent", "shared"]


@dataclass(frozen=True)
class SimulateOptions:
    """Storage and fault options of a simulation."""

    format: BagFormat = "rosbag1"
    rgb: RgbEncoding = "jpeg"
    depth: DepthEncoding = "compressedDepth"
    faults: bool = False
    fault_rates: FaultRates = field(default_factory=FaultRates)
    # "independent": the MVN PC's clock (recDateMSecsSinceEpoch) is offset from the walker's and
    # jitters by its software start-up; "shared": the PC shares the walker's clock (e.g. NTP).
    mvn_clock: MvnClock = "independent"
    profile: str = "default"  # acquisition.profiles: "default" | "clinical"

    def simulation_profile(self) -> SimulationProfile:
        return get_profile(self.profile)

    def bag_options(self) -> BagOptions:
        return BagOptions(format=self.format, rgb=self.rgb, depth=self.depth)


@dataclass(frozen=True)
class TrialJob:
    """Everything one worker needs to simulate one trial (picklable)."""

    out: Path
    protocol: Protocol
    subject: SubjectProfile
    subject_number: int
    spec: TrialSpec
    position: int  # 0-based order in the subject's schedule
    setup: AcquisitionSetup
    seed: int
    options: SimulateOptions

    @property
    def label(self) -> str:
        return f"{self.subject.subject}/{self.spec.trial}"

    @property
    def folder(self) -> Path:
        return self.out / self.subject.subject / self.spec.trial

    @property
    def start_ns(self) -> int:
        return (
            BASE_START_NS
            + (self.subject_number - 1) * SUBJECT_SPACING_NS
            + self.position * TRIAL_SPACING_NS
        )


@dataclass(frozen=True)
class TrialResult:
    """What one trial gave."""

    label: str
    skipped: bool
    bytes: int
    camera_frames: int
    xsens_frames: int
    faults: tuple[str, ...]
    seconds: float


@dataclass
class SimulationSummary:
    """The outcome of `simulate`: counts, failures (one line each), time and disk use."""

    out: Path
    subjects: int
    trials: int
    written: list[TrialResult]
    skipped: list[TrialResult]
    failed: list[tuple[str, str]]
    seconds: float
    stale: list[str] = field(default_factory=list)  # trial folders left from other settings

    @property
    def ok(self) -> bool:
        return not self.failed

    @property
    def bytes_written(self) -> int:
        return sum(result.bytes for result in self.written)


def options_hash(job: TrialJob) -> str:
    """The hash a complete trial's truth.json carries: what the trial was made from."""
    protocol = asdict(job.protocol)
    protocol.pop("source", None)
    payload = {
        "simulator": SIMULATOR_VERSION,
        "seed": job.seed,
        "subject": asdict(job.subject),
        "spec": asdict(job.spec),
        "start_ns": job.start_ns,
        "setup": asdict(job.setup),
        "options": _hashed_options(job.options),
        "protocol": protocol,
    }
    text = json.dumps(payload, sort_keys=True, default=str)
    return hashlib.sha256(text.encode("utf-8")).hexdigest()


def _hashed_options(options: SimulateOptions) -> dict[str, Any]:
    table = asdict(options)
    if table["profile"] == "default":
        del table["profile"]  # the hash of a default trial is what it was before profiles
    return table


def trial_is_complete(folder: Path, expected_hash: str, options: SimulateOptions) -> bool:
    """A trial folder whose truth.json matches `expected_hash` and whose files are as written.

    The bag and MVNX sizes recorded in truth.json must match the files (a file cut or replaced
    after the run makes the trial incomplete).
    """
    truth = folder / TRUTH_FILE
    bag = folder / (BAG_FILE if options.format == "rosbag1" else ROS2_BAG_DIR)
    mvnx = folder / MVNX_FILE
    if not (truth.is_file() and bag.exists() and mvnx.is_file()):
        return False
    try:
        content = json.loads(truth.read_text(encoding="utf-8"))
        bag_file = bag if bag.is_file() else next(iter(sorted(bag.glob("*.mcap"))), None)
        if bag_file is None:
            return False
        return bool(
            isinstance(content, dict)
            and content.get("options_hash") == expected_hash
            and content["bag"]["bytes"] == bag_file.stat().st_size
            and content["mvnx"]["bytes"] == mvnx.stat().st_size
        )
    except (OSError, ValueError, KeyError, TypeError):
        return False


def _streams(seed: int, subject: int, trial: int) -> list[np.random.Generator]:
    sequence = np.random.SeedSequence(entropy=seed, spawn_key=(4, subject, trial))
    return [np.random.default_rng(child) for child in sequence.spawn(5)]


def _number(name: str) -> int:
    digits = "".join(ch for ch in name if ch.isdigit())
    return int(digits) if digits else 0


def trial_camera(job: TrialJob) -> tuple[TrialScenario, CameraModel]:
    """The scenario and camera model of a trial exactly as `simulate_trial` makes them.

    For evaluation: render any frame's true foreground mask (`CameraModel.render(t).mask`) at
    a capture time read from the bag.
    """
    protocol = job.protocol
    scenario = build_scenario(
        protocol,
        job.subject,
        job.spec,
        setup=job.setup,
        seed=job.seed,
        start_ns=job.start_ns,
        profile=job.options.simulation_profile(),
    )
    camera_rng = _streams(job.seed, job.subject_number, _number(job.spec.trial))[0]
    camera = CameraModel(
        scenario,
        width=protocol.camera.width,
        height=protocol.camera.height,
        seed=int(camera_rng.integers(2**31)),
    )
    return scenario, camera


def simulate_trial(job: TrialJob) -> TrialResult:
    """Simulate and write one trial (or skip it when already complete).

    Args:
        job: the trial's inputs.

    Returns:
        What was written or skipped.

    Raises:
        WalkitError: the trial cannot be simulated or written (it leaves no trial folder).
    """
    started = time.perf_counter()
    expected = options_hash(job)
    folder = job.folder
    if trial_is_complete(folder, expected, job.options):
        return TrialResult(job.label, True, 0, 0, 0, (), 0.0)
    if _is_foreign(folder):
        raise SimulationError("not a simulated trial (no truth.json); left as is", path=folder)
    for stale in folder.parent.glob(f".{folder.name}.{RUN_TAG}*.tmp"):
        if (parts := temporary_parts(stale.name)) is not None and parts[1] != run_id():
            shutil.rmtree(stale, ignore_errors=True)  # left by a killed run
    protocol = job.protocol
    scenario, camera = trial_camera(job)
    _, bag_rng, xsens_rng, fault_rng, schedule_rng = _streams(
        job.seed, job.subject_number, _number(job.spec.trial)
    )
    rate = protocol.camera.rate_hz
    capture = camera_capture_times(scenario, rate, schedule_rng)
    faults = draw_faults(
        len(capture), fault_rng, enabled=job.options.faults, rates=job.options.fault_rates
    )
    schedule = plan_camera(capture, rate, faults, schedule_rng)
    if scenario.trigger_stop_ns is not None and not faults.missing_stop_trigger:
        latency = scenario.xsens_start_ns - scenario.trigger_start_ns
        xsens_end = scenario.trigger_stop_ns + latency
    else:
        xsens_end = scenario.end_ns  # no stop edge reached the suit: stopped by hand at the end
    recording = plan_recording(
        scenario,
        xsens_rng,
        rate_hz=protocol.xsens.rate_hz,
        end_ns=xsens_end,
        extra_dropouts=faults.extra_xsens_dropouts,
        profile=job.options.simulation_profile(),
        artefact_rng=profile_streams(job.seed, job.subject.subject, job.spec.trial)[1],
    )
    bag_options = job.options.bag_options()
    label = f"{job.subject.subject}-{job.spec.trial}"
    try:
        with atomic_dir(folder) as tmp:
            bag_path = tmp / (BAG_FILE if bag_options.format == "rosbag1" else ROS2_BAG_DIR)
            bag = write_walker_bag(
                bag_path,
                scenario,
                camera,
                schedule,
                bag_options,
                bag_rng,
                stop_trigger=not faults.missing_stop_trigger,
                truncate_fraction=faults.truncate_bag_fraction,
            )
            mvnx = write_mvnx(
                tmp / MVNX_FILE,
                scenario,
                recording,
                label=label,
                configuration=protocol.xsens.configuration,
                truncate_fraction=faults.truncate_mvnx_fraction,
            )
            truth = build_truth(
                scenario,
                subject=job.subject.subject,
                schedule=schedule,
                faults=faults,
                recording=recording,
                bag=bag,
                mvnx=mvnx,
                options=bag_options,
                options_hash=expected,
                seed=job.seed,
                width=protocol.camera.width,
                height=protocol.camera.height,
            )
            write_json(tmp / TRUTH_FILE, truth)
    except WalkitError as exc:
        raise WalkitError(exc.reason, path=exc.path, trial=job.label) from exc
    except OSError as exc:
        raise WalkitError(f"cannot write trial: {exc}", path=folder, trial=job.label) from exc
    kinds = tuple(sorted({str(record["kind"]) for record in truth["faults"]}))
    return TrialResult(
        label=job.label,
        skipped=False,
        bytes=_folder_bytes(folder),
        camera_frames=int(truth["camera"]["frames_written"]),
        xsens_frames=recording.n_frames,
        faults=kinds,
        seconds=time.perf_counter() - started,
    )


def _folder_bytes(folder: Path) -> int:
    return sum(path.stat().st_size for path in folder.rglob("*") if path.is_file())


def simulate(
    out: Path,
    *,
    subjects: int,
    seed: int = 0,
    jobs: int = 1,
    protocol_path: Path | None = None,
    options: SimulateOptions | None = None,
    trials: int | None = None,
    show_progress: bool = True,
) -> SimulationSummary:
    """Simulate an acquisition and write raw/ (docs/contracts.md).

    Args:
        out: the raw/ folder to write (created; complete trials already there are kept).
        subjects: number of participants (S01..).
        seed: the acquisition seed (subjects, schedules, setup, every trial).
        jobs: worker processes.
        protocol_path: a protocol TOML file (the shipped WALKit protocol when None).
        options: storage format, image encodings, faults.
        trials: simulate only the first `trials` trials of each subject's schedule (quick runs);
            schedule.csv still lists them all.
        show_progress: draw the progress bar.

    Returns:
        The summary; a failed trial is listed there and does not stop the others.

    Raises:
        SimulationError: bad arguments or an unwritable output folder.
        ProtocolError: the protocol file is invalid.
    """
    started = time.perf_counter()
    options = options or SimulateOptions()
    if subjects <= 0:
        raise SimulationError(f"--subjects must be positive, got {subjects}")
    if jobs <= 0:
        raise SimulationError(f"--jobs must be positive, got {jobs}")
    if trials is not None and trials <= 0:
        raise SimulationError(f"--trials must be positive, got {trials}")
    try:
        options.simulation_profile()
    except WalkitError as exc:
        raise SimulationError(exc.reason) from exc
    protocol = load_protocol(protocol_path)
    with own_output(Path(out), Stage.SIMULATE, recognise=_earlier_simulation) as claim:
        return _simulate(
            claim, protocol, subjects, seed, jobs, options, trials, show_progress, started
        )


def _earlier_simulation(folder: Path) -> bool:
    """raw/ of an earlier simulate (no marker yet): its acquisition.toml names the simulator."""
    try:
        return "simulator" in tomllib.loads((folder / ACQUISITION_FILE).read_text("utf-8"))
    except (OSError, ValueError):
        return False


def _simulate(
    claim: OutputClaim,
    protocol: Protocol,
    subjects: int,
    seed: int,
    jobs: int,
    options: SimulateOptions,
    trials: int | None,
    show_progress: bool,
    started: float,
) -> SimulationSummary:
    out = claim.out
    profiles = draw_subjects(subjects, seed, options.simulation_profile())
    setup = draw_setup(seed)
    if options.mvn_clock == "shared":
        setup = replace(setup, mvn_pc_offset_ns=0, mvn_pc_jitter_max_ns=0)
    top = {
        ACQUISITION_FILE: acquisition_toml(protocol, options, seed),
        SUBJECTS_FILE: subjects_csv(profiles),
    }
    # A marker listing no file: an earlier simulate's raw/ (or a new one), judged by its files.
    legacy = not claim.files
    for name, text in top.items():  # checked before any write: a refusal leaves raw/ as it was
        if not _may_write(claim, name, text, legacy=legacy and _legacy_top_file(claim)):
            raise OutputRefusedError(
                "not written by walkit-data simulate; left as is (choose another --out)",
                path=out / name,
            )
    try:
        out.mkdir(parents=True, exist_ok=True)
        for name, text in top.items():
            _write_own(claim, name, text)
    except OSError as exc:
        raise SimulationError(f"cannot write the output folder: {exc.strerror}", path=out) from exc
    work: list[TrialJob] = []
    rest: list[TrialJob] = []  # beyond --trials: not run, but checked for stale leftovers
    failed: list[tuple[str, str]] = []
    for number, profile in enumerate(profiles, start=1):
        subject_dir = out / subject_id(number)
        schedule = schedule_for_subject(protocol, number, seed)
        refusal = _foreign_subject(claim, subject_dir, schedule_text(schedule), legacy=legacy)
        if refusal is not None:  # a recording is never overwritten, nor its subject's schedule
            failed.append((subject_id(number), f"{subject_dir}: {refusal}; left as is"))
            continue
        _write_own(claim, f"{subject_dir.name}/{SCHEDULE_FILE}", schedule_text(schedule))
        for position, spec in enumerate(schedule):
            (work if trials is None or position < trials else rest).append(
                TrialJob(
                    out=out,
                    protocol=protocol,
                    subject=profile,
                    subject_number=number,
                    spec=spec,
                    position=position,
                    setup=setup,
                    seed=seed,
                    options=options,
                )
            )
    outcomes = run_all(
        simulate_trial,
        work,
        jobs=jobs,
        description="simulate",
        label=lambda job: job.label,
        show_progress=show_progress,
    )
    written: list[TrialResult] = []
    skipped: list[TrialResult] = []
    for outcome in outcomes:
        if outcome.ok and outcome.value is not None:
            (skipped if outcome.value.skipped else written).append(outcome.value)
        else:
            failed.append((outcome.item.label, outcome.error or "unknown error"))
    return SimulationSummary(
        out=out,
        subjects=subjects,
        trials=len(work),
        written=written,
        skipped=skipped,
        failed=failed,
        seconds=time.perf_counter() - started,
        stale=_stale_trials(out, rest, subjects, options),
    )


def _may_write(claim: OutputClaim, name: str, text: str, *, legacy: bool) -> bool:
    """Whether simulate may write `text` to `name` (relative to raw/): the file is absent,
    already holds exactly that, or is simulate's own (its marker lists it; `legacy`: a raw/ of
    an earlier simulate, whose marker lists no file, shows by other means that it is)."""
    path = claim.out / name
    if not path.exists() or name in claim.files:
        return True
    try:
        if path.is_file() and path.read_bytes() == text.encode("utf-8"):
            return True
    except OSError:
        return False
    return legacy and path.is_file()


def _write_own(claim: OutputClaim, name: str, text: str) -> None:
    """Write one of simulate's own files, noted in the marker first (a kill leaves it owned)."""
    path = claim.out / name
    if path.is_file() and path.read_bytes() == text.encode("utf-8") and name in claim.files:
        return  # as written: nothing to replace
    claim.note_written([name])
    write_text(path, text)


def _legacy_top_file(claim: OutputClaim) -> bool:
    """raw/ of an earlier simulate (marker without a file list): its acquisition.toml names
    the simulator, so it and subjects.csv beside it are simulate's."""
    return _earlier_simulation(claim.out)


def _foreign_subject(
    claim: OutputClaim, subject_dir: Path, schedule: str, *, legacy: bool
) -> str | None:
    """Why simulate may not write into a subject folder (None: it may).

    It may when every entry is simulate's: simulated trial folders (or empty ones), its
    temporaries, and a schedule.csv it wrote (listed in the marker, identical, or, in an
    earlier simulate's raw/, beside simulated trials only). A participant's zip, a recorded
    trial or a schedule of their own make the folder a recording's: left alone, whole.
    """
    if not subject_dir.is_dir():
        return None
    entries = [e for e in sorted(subject_dir.iterdir()) if not e.name.startswith(".")]
    trials = [e for e in entries if e.is_dir() and _is_foreign(e)]
    if trials:
        return f"holds trial folders simulate did not write ({', '.join(e.name for e in trials)})"
    simulated = any(e.is_dir() and _is_simulated(e) for e in entries)
    others = [
        e.name
        for e in entries
        if not e.is_dir()
        and not (
            e.name == SCHEDULE_FILE
            and _may_write(
                claim, f"{subject_dir.name}/{SCHEDULE_FILE}", schedule, legacy=legacy and simulated
            )
        )
    ]
    if others:
        return f"holds files simulate did not write ({', '.join(others)})"
    return None


def _is_foreign(trial: Path) -> bool:
    """A folder with files that is not a simulated trial: simulate may not replace it."""
    return trial.exists() and any(trial.iterdir()) and not _is_simulated(trial)


def _is_simulated(trial: Path) -> bool:
    try:
        truth = json.loads((trial / TRUTH_FILE).read_text(encoding="utf-8"))
    except (OSError, ValueError):
        return False
    return isinstance(truth, dict) and "options_hash" in truth


def _stale_trials(
    out: Path, rest: list[TrialJob], subjects: int, options: SimulateOptions
) -> list[str]:
    """Trial folders in `out` that this acquisition's settings did not make (an older run's)."""
    stale = [
        job.label
        for job in rest
        if job.folder.exists() and not trial_is_complete(job.folder, options_hash(job), options)
    ]
    for folder in sorted(out.glob("S*")):
        if folder.is_dir() and _number(folder.name) > subjects:
            stale.extend(f"{folder.name}/{trial.name}" for trial in sorted(folder.glob("T*")))
    return stale


def subjects_csv(profiles: list[SubjectProfile]) -> str:
    """subjects.csv: subject,gender,age,height_cm,mass_kg."""
    buffer = io.StringIO()
    writer = csv.writer(buffer, lineterminator="\n")
    writer.writerow(["subject", "gender", "age", "height_cm", "mass_kg"])
    for p in profiles:
        writer.writerow([p.subject, p.gender, p.age, f"{p.height_cm:.1f}", f"{p.mass_kg:.1f}"])
    return buffer.getvalue()


def acquisition_toml(protocol: Protocol, options: SimulateOptions, seed: int) -> str:
    """raw/acquisition.toml (docs/internals.md): protocol, walker, camera, topics, storage, seed."""
    bag = options.bag_options()
    protocol_table = asdict(protocol)
    protocol_table.pop("source", None)
    document: dict[str, Any] = {
        "schema_version": SCHEMA_VERSION,
        "seed": seed,
        "simulator": SIMULATOR_VERSION,
        "protocol": protocol_table,
        "walker": {"wheel_separation_m": protocol.walker.wheel_separation_m},
        "camera": {
            "rate_hz": protocol.camera.rate_hz,
            "width": protocol.camera.width,
            "height": protocol.camera.height,
            "rgb_encoding": "jpeg" if bag.rgb == "jpeg" else "rgb8",
            "depth_encoding": bag.depth,
        },
        "xsens": {"rate_hz": protocol.xsens.rate_hz, "configuration": protocol.xsens.configuration},
        "topics": bag.topics(),
        "storage": {"format": bag.format, "faults": options.faults},
    }
    if options.profile != "default":
        document["storage"]["profile"] = options.profile
    return dumps_toml(document)


def dumps_toml(document: dict[str, Any]) -> str:
    """A small TOML writer for nested tables of scalars, lists and lists of tables."""
    lines: list[str] = []
    _emit_table(document, [], lines)
    return "\n".join(lines).strip() + "\n"


def _toml_value(value: Any) -> str:
    if isinstance(value, bool):
        return "true" if value else "false"
    if isinstance(value, int | float):
        return repr(value)
    if isinstance(value, str):
        return json.dumps(value)
    if isinstance(value, list | tuple):
        return "[" + ", ".join(_toml_value(item) for item in value) + "]"
    raise TypeError(f"cannot write {type(value).__name__} to TOML")


def _is_table_list(value: Any) -> bool:
    return (
        isinstance(value, list | tuple) and bool(value) and all(isinstance(v, dict) for v in value)
    )


def _emit_table(table: dict[str, Any], path: list[str], lines: list[str]) -> None:
    for key, value in table.items():
        if value is None or isinstance(value, dict) or _is_table_list(value):
            continue
        lines.append(f"{_key(key)} = {_toml_value(value)}")
    for key, value in table.items():
        if isinstance(value, dict):
            lines.append("")
            lines.append("[" + ".".join(_key(part) for part in [*path, key]) + "]")
            _emit_table(value, [*path, key], lines)
        elif _is_table_list(value):
            for item in value:
                lines.append("")
                lines.append("[[" + ".".join(_key(part) for part in [*path, key]) + "]]")
                _emit_table(item, [*path, key], lines)


def _key(key: str) -> str:
    return key if key.replace("_", "").replace("-", "").isalnum() else json.dumps(key)


def with_rates(options: SimulateOptions, **rates: float) -> SimulateOptions:
    """Options with some fault rates changed (tests, studies)."""
    return replace(options, fault_rates=replace(options.fault_rates, **rates))
