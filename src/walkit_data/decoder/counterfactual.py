"""Counterfactual test sets rendered by the simulator: the same trials with one thing changed.

A decoder that looks at the person keeps its F1 when the floor changes and falls to chance when
the person is removed. Each variant re-renders the simulated test trials (the same subjects,
scenarios and seeds as `walkit-data simulate`, through `acquisition.simulate.trial_camera`) on a
15 Hz timeline (every second frame of the 30 Hz camera, as online), JPEG-compressed as the
recorder stores them, and takes every window of `window` frames that lies inside one true action
interval, at least `margin_s` from its ends (as the balanced set keeps away from boundaries),
labelled by that interval:

- "rendered": the recording as it was (the control: its F1 is the reference);
- "floor_replaced": another floor pattern (checkerboard tiles, no stripes), fixed in the world;
- "floor_still": the floor as at the trial's start in every frame (no background motion);
- "speed_changed": the same trial walked at another speed (`speed_factor` × the scheduled one);
- "person_removed": the floor alone (no legs): a decoder that reads the person is at chance.
"""

from __future__ import annotations

from collections.abc import Sequence
from dataclasses import dataclass, replace
from pathlib import Path
from typing import Any, Final

import cv2
import numpy as np
import numpy.typing as npt

from walkit_data.contracts import NS_PER_S
from walkit_data.decoder.data import InputSpec, quantise, window_input

VARIANTS: Final[dict[str, dict[str, Any]]] = {
    "rendered": {},
    "floor_replaced": {"floor": "replaced"},
    "floor_still": {"floor": "still"},
    "speed_changed": {"speed": True},
    "person_removed": {"person": False},
}
WINDOW_RATE_HZ: Final = 15.0


@dataclass(frozen=True)
class CounterfactualSet:
    """The inputs and labels of one variant."""

    name: str
    inputs: npt.NDArray[np.uint8]  # N×3×S×S
    labels: npt.NDArray[np.int64]  # N
    trials: int


def simulated_jobs(
    raw: Path, subjects: Sequence[int], *, n_subjects: int, seed: int, protocol_path: Path
) -> list[Any]:
    """The simulator's jobs of some subjects' trials, exactly as `simulate` built them.

    Args:
        raw: the simulated acquisition folder.
        subjects: subject numbers (1-based) whose trials are wanted.
        n_subjects: how many subjects the simulation drew (`simulate --subjects`).
        seed: its seed.
        protocol_path: its protocol file.

    Returns:
        One `acquisition.simulate.TrialJob` per trial of those subjects.
    """
    from walkit_data.acquisition.gait import draw_subjects
    from walkit_data.acquisition.scenario_builder import draw_setup
    from walkit_data.acquisition.simulate import SimulateOptions, TrialJob
    from walkit_data.protocols import load_protocol, schedule_for_subject

    protocol = load_protocol(protocol_path)
    options = SimulateOptions()
    profiles = draw_subjects(n_subjects, seed, options.simulation_profile())
    setup = draw_setup(seed)
    jobs = []
    for number in subjects:
        for position, spec in enumerate(schedule_for_subject(protocol, number, seed)):
            jobs.append(
                TrialJob(
                    out=raw,
                    protocol=protocol,
                    subject=profiles[number - 1],
                    subject_number=number,
                    spec=spec,
                    position=position,
                    setup=setup,
                    seed=seed,
                    options=options,
                )
            )
    return jobs


def render_trial_windows(
    job: Any,
    spec: InputSpec,
    *,
    floor: str = "world",
    person: bool = True,
    speed_factor: float | None = None,
    margin_s: float = 0.3,
) -> tuple[npt.NDArray[np.uint8], npt.NDArray[np.int64]]:
    """Render one simulated trial with a counterfactual change; its labelled windows.

    Args:
        job: the trial's `TrialJob`.
        spec: the decoder's input recipe.
        floor: the camera's floor mode ("world", "still", "replaced").
        person: render the legs (False: the floor alone).
        speed_factor: walk the trial at this times its scheduled speed (None: as scheduled).
        margin_s: windows keep this far from the ends of their action interval.

    Returns:
        (inputs N×3×S×S uint8, labels N).
    """
    from walkit_data.acquisition.camera import CameraModel, encode_jpeg
    from walkit_data.acquisition.simulate import trial_camera

    if speed_factor is not None:
        trial = replace(job.spec, speed_mps=float(job.spec.speed_mps) * speed_factor)
        job = replace(job, spec=trial)
    scenario, recorded = trial_camera(job)
    camera = CameraModel(
        scenario,
        width=recorded.width,
        height=recorded.height,
        seed=_camera_seed(job),
        floor=floor,
        person=person,
    )
    step_ns = round(NS_PER_S / WINDOW_RATE_HZ)
    times = np.arange(int(scenario.t_ns[0]), int(scenario.t_ns[-1]), step_ns, dtype=np.int64)
    margin_ns = round(margin_s * NS_PER_S)
    label_of = np.full(len(times), -1, dtype=np.int64)
    for interval in scenario.intervals:
        inside = (times >= interval.start_ns + margin_ns) & (times < interval.end_ns - margin_ns)
        label_of[inside] = int(interval.label)
    frames = []
    for frame in camera.frames(times):
        decoded = cv2.imdecode(np.frombuffer(encode_jpeg(frame.rgb), np.uint8), cv2.IMREAD_COLOR)
        assert decoded is not None  # bytes cv2 has just encoded
        frames.append(np.ascontiguousarray(decoded[:, :, ::-1]))
    inputs, labels = [], []
    w = spec.window
    for end in range(w - 1, len(times)):
        window_labels = label_of[end - w + 1 : end + 1]
        if window_labels[-1] < 0 or not np.all(window_labels == window_labels[-1]):
            continue
        inputs.append(quantise(window_input(np.stack(frames[end - w + 1 : end + 1]), spec)))
        labels.append(int(window_labels[-1]))
    if not inputs:
        return np.zeros((0, 3, spec.size, spec.size), np.uint8), np.zeros(0, np.int64)
    return np.stack(inputs), np.asarray(labels, dtype=np.int64)


def _camera_seed(job: Any) -> int:
    # The recorded camera's seed (trial_camera's), so clothes, floor placement and noise match.
    from walkit_data.acquisition.simulate import _number, _streams

    camera_rng = _streams(job.seed, job.subject_number, _number(job.spec.trial))[0]
    return int(camera_rng.integers(2**31))


def counterfactual_sets(
    jobs: Sequence[Any],
    spec: InputSpec,
    *,
    variants: Sequence[str] = tuple(VARIANTS),
    speed_factor: float = 0.7,
) -> dict[str, CounterfactualSet]:
    """Every variant's windows over the same trials.

    Args:
        jobs: the trials (`simulated_jobs`).
        spec: the decoder's input recipe.
        variants: names from VARIANTS.
        speed_factor: the speed change of "speed_changed".

    Returns:
        name -> its set.
    """
    out: dict[str, CounterfactualSet] = {}
    for name in variants:
        change = dict(VARIANTS[name])
        factor = speed_factor if change.pop("speed", False) else None
        parts = [render_trial_windows(job, spec, speed_factor=factor, **change) for job in jobs]
        inputs = np.concatenate([p[0] for p in parts])
        labels = np.concatenate([p[1] for p in parts])
        out[name] = CounterfactualSet(name, inputs, labels, len(jobs))
    return out
