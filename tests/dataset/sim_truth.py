"""The simulator's truth for a simulated trial: its camera model, to render true masks.

Rebuilds a trial's scenario and camera exactly as `walkit-data simulate` made them (same seed
streams), so any frame's true foreground can be rendered at its capture time. Evaluation only:
the dataset stage itself never reads the simulator.
"""

from __future__ import annotations

from pathlib import Path

from walkit_data.acquisition import simulate as sim
from walkit_data.acquisition.camera import CameraModel
from walkit_data.acquisition.gait import draw_subjects
from walkit_data.acquisition.scenario_builder import build_scenario, draw_setup
from walkit_data.protocols import load_protocol, schedule_for_subject


def true_camera(
    subjects: int, subject: int, trial: str, *, seed: int = 0, protocol_path: Path | None = None
) -> CameraModel:
    """The CameraModel of trial `trial` ("T05") of subject number `subject` of a simulation
    (of the protocol at `protocol_path`, the shipped WALKit protocol when None)."""
    protocol = load_protocol(protocol_path)
    profile = draw_subjects(subjects, seed)[subject - 1]
    schedule = schedule_for_subject(protocol, subject, seed)
    position = next(i for i, spec in enumerate(schedule) if spec.trial == trial)
    job = sim.TrialJob(
        out=Path("."),
        protocol=protocol,
        subject=profile,
        subject_number=subject,
        spec=schedule[position],
        position=position,
        setup=draw_setup(seed),
        seed=seed,
        options=sim.SimulateOptions(),
    )
    scenario = build_scenario(
        protocol, profile, job.spec, setup=job.setup, seed=seed, start_ns=job.start_ns
    )
    camera_rng = sim._streams(seed, subject, int(trial.lstrip("T")))[0]
    return CameraModel(
        scenario,
        width=protocol.camera.width,
        height=protocol.camera.height,
        seed=int(camera_rng.integers(2**31)),
    )
