"""Counterfactual renders: the simulator's own trials, with one thing changed."""

from __future__ import annotations

import numpy as np
import pytest

from walkit_data.decoder.counterfactual import (
    _camera_seed,
    render_trial_windows,
    simulated_jobs,
)
from walkit_data.decoder.data import InputSpec
from walkit_data.protocols import shipped_protocol_path

SPEC = InputSpec(size=24)


@pytest.fixture(scope="module")
def job(tmp_path_factory):
    raw = tmp_path_factory.mktemp("raw")  # the renders need no files: the seeds rebuild all
    jobs = simulated_jobs(
        raw, [2], n_subjects=2, seed=5, protocol_path=shipped_protocol_path("demo")
    )
    assert {j.subject_number for j in jobs} == {2} and len(jobs) >= 1
    return jobs[0]


def test_the_control_renders_the_recorded_camera(job):
    from walkit_data.acquisition.camera import CameraModel
    from walkit_data.acquisition.simulate import trial_camera

    scenario, recorded = trial_camera(job)
    again = CameraModel(
        scenario, width=recorded.width, height=recorded.height, seed=_camera_seed(job)
    )
    t = int(scenario.t_ns[len(scenario.t_ns) // 2])
    assert np.array_equal(again.render(t).rgb, recorded.render(t).rgb)


def test_windows_carry_the_true_interval_labels_and_the_variants_change_only_one_thing(job):
    from walkit_data.acquisition.simulate import trial_camera

    scenario, _ = trial_camera(job)
    inputs, labels = render_trial_windows(job, SPEC)
    assert inputs.shape[1:] == (3, 24, 24) and len(inputs) == len(labels) > 50
    assert set(labels.tolist()) <= {int(i.label) for i in scenario.intervals}
    assert len(set(labels.tolist())) >= 3  # STOP, WALK and a turn at least
    alone, alone_labels = render_trial_windows(job, SPEC, person=False)
    np.testing.assert_array_equal(alone_labels, labels)  # same timeline, same truth
    assert np.abs(alone.astype(int) - inputs.astype(int)).mean() > 1.0
    floor, _ = render_trial_windows(job, SPEC, floor="replaced")
    assert floor.shape == inputs.shape and not np.array_equal(floor, inputs)
    _, slower_labels = render_trial_windows(job, SPEC, speed_factor=0.7)
    assert len(slower_labels) > len(labels)  # the same circuit walked slower takes longer
