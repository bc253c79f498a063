"""Human masks from depth against the simulator camera's true foreground (and unit checks)."""

from __future__ import annotations

import dataclasses

import numpy as np
import pytest

from walkit_data.acquisition.camera import CameraModel
from walkit_data.acquisition.gait import draw_subjects
from walkit_data.acquisition.scenario_builder import build_scenario, draw_setup
from walkit_data.dataset.masks import background_image, correct_mask, dice, fit_floor, human_mask
from walkit_data.dataset.options import MaskOptions
from walkit_data.protocols import load_protocol, schedule_for_subject


def _frames(trial_index: int, *, corrupted: bool, count: int = 60):
    protocol = load_protocol()
    subject = draw_subjects(1, 0)[0]
    spec = schedule_for_subject(protocol, 1, 0)[trial_index]
    scenario = build_scenario(
        protocol, subject, spec, setup=draw_setup(0), seed=0, start_ns=1_700_000_000_000_000_000
    )
    scenario = dataclasses.replace(scenario, depth_corrupted=corrupted)
    camera = CameraModel(
        scenario, width=protocol.camera.width, height=protocol.camera.height, seed=5
    )
    times = np.linspace(scenario.start_ns, scenario.end_ns - 1, count).astype(np.int64)
    return list(camera.frames(times))


@pytest.mark.parametrize("trial_index", [0, 5])
def test_masks_match_the_simulated_foreground(trial_index):
    frames = _frames(trial_index, corrupted=False)
    floor = fit_floor(background_image([f.depth for f in frames]))
    assert floor.inlier_fraction > 0.6
    floor_depth = floor.depth()
    results = [human_mask(f.depth, floor_depth) for f in frames]
    assert all(r.valid for r in results)
    scores = np.array([dice(r.mask, f.mask) for r, f in zip(results, frames, strict=True)])
    assert scores[:, 0].mean() >= 0.9  # mean Dice over background and foreground (docs/design.md)
    assert scores[:, 1].mean() >= 0.8  # foreground alone


def test_every_sun_corrupted_frame_is_flagged():
    clean = _frames(0, corrupted=False, count=30)
    floor_depth = fit_floor(background_image([f.depth for f in clean])).depth()
    corrupted = _frames(0, corrupted=True, count=30)
    results = [human_mask(f.depth, floor_depth) for f in corrupted]
    assert not any(r.valid for r in results)
    assert all("sun-corrupted" in r.reason for r in results)


def test_floor_fit_recovers_a_known_plane_despite_a_near_object():
    rows, cols = np.mgrid[0:120, 0:100].astype(np.float64)
    inverse = 2e-4 + 6e-6 * rows + 1e-6 * cols
    depth = (1.0 / inverse).astype(np.uint16)
    depth[40:90, 30:60] = 300  # an object well above the floor
    depth[0:5, :] = 0  # no return
    floor = fit_floor(depth)
    assert floor.a == pytest.approx(6e-6, rel=0.02)
    assert floor.b == pytest.approx(1e-6, rel=0.05)
    mask = human_mask(depth, floor, MaskOptions(max_foreground=0.5))
    assert mask.mask[45:85, 35:55].all() and not mask.mask[95:, :].any()


def test_tolerance_is_raised_while_the_foreground_is_too_large():
    floor = np.full((50, 50), 1000.0)
    depth = np.full((50, 50), 1000, dtype=np.uint16)
    depth[:, :20] = 920  # 40 % of the image 8 % nearer than the floor: floor noise, not a person
    result = human_mask(depth, floor, MaskOptions())
    assert result.tolerance == pytest.approx(0.1)
    assert not result.mask.any()


def test_correction_fills_holes_and_removes_specks():
    raw = np.zeros((64, 64), dtype=bool)
    raw[10:50, 20:40] = True
    raw[25:30, 28:32] = False  # a hole in the foot
    raw[5, 5] = True  # a speck of noise
    fixed = correct_mask(raw, MaskOptions())
    assert fixed[25:30, 28:32].all()
    assert not fixed[5, 5]


def test_dice_of_known_masks():
    a = np.zeros((4, 4), dtype=bool)
    b = np.zeros((4, 4), dtype=bool)
    a[:2] = True
    b[:1] = True
    mean, foreground = dice(a, b)
    assert foreground == pytest.approx(2 * 4 / (8 + 4))
    assert mean == pytest.approx((foreground + 2 * 8 / (8 + 12)) / 2)
