"""The lower camera model: shapes, true mask vs depth, floor motion, lighting, corrupted depth."""

from __future__ import annotations

import numpy as np
import pytest
from scenario_fixture import synthetic_scenario

from walkit_data.acquisition.camera import (
    DEPTH_SATURATED_MM,
    CameraError,
    CameraModel,
    encode_jpeg,
    encode_png16,
)
from walkit_data.contracts import NS_PER_MS, Action


@pytest.fixture(scope="module")
def scenario():  # type: ignore[no-untyped-def]
    return synthetic_scenario()


def _interval(scenario, label):  # type: ignore[no-untyped-def]
    return next(i for i in scenario.intervals if i.label == label)


def _dice(a: np.ndarray, b: np.ndarray) -> float:
    return 2.0 * float(np.logical_and(a, b).sum()) / float(a.sum() + b.sum())


def test_frame_types_follow_the_requested_resolution(scenario) -> None:  # type: ignore[no-untyped-def]
    camera = CameraModel(scenario, width=128, height=96, seed=1)
    frame = camera.render(scenario.start_ns + 500 * NS_PER_MS)
    assert frame.rgb.shape == (96, 128, 3) and frame.rgb.dtype == np.uint8
    assert frame.depth.shape == (96, 128) and frame.depth.dtype == np.uint16
    assert frame.mask.shape == (96, 128) and frame.mask.dtype == np.bool_
    # Legs and feet are in view, but do not fill the image.
    assert 0.03 < frame.mask.mean() < 0.6


def test_true_mask_is_what_depth_shows_nearer_than_the_floor(scenario) -> None:  # type: ignore[no-untyped-def]
    camera = CameraModel(scenario, width=160, height=160, seed=2)
    floor = camera._floor_depth_mm  # the empty scene's depth, as a lab's background image
    times = np.linspace(scenario.start_ns, scenario.end_ns, 12).astype(np.int64)
    for frame in camera.frames(times):
        nearer = frame.depth.astype(np.float64) < floor - 40.0  # 4 cm floor tolerance
        assert _dice(nearer, frame.mask) >= 0.9


def test_render_is_a_pure_function_of_time(scenario) -> None:  # type: ignore[no-untyped-def]
    camera = CameraModel(scenario, width=160, height=160, seed=3)
    t1 = scenario.start_ns + 4000 * NS_PER_MS
    t2 = scenario.start_ns + 6000 * NS_PER_MS
    first = camera.render(t1)
    camera.render(t2)
    again = camera.render(t1)
    assert np.array_equal(first.rgb, again.rgb)
    assert np.array_equal(first.depth, again.depth)
    assert np.array_equal(first.mask, again.mask)


def test_floor_moves_in_the_image_only_when_the_walker_moves(scenario) -> None:  # type: ignore[no-untyped-def]
    camera = CameraModel(scenario, width=160, height=160, seed=4)

    def background_change(t_ns: int) -> float:
        a, b = camera.frames([t_ns, t_ns + 100 * NS_PER_MS])
        background = ~(a.mask | b.mask)
        diff = np.abs(a.rgb.astype(np.int16) - b.rgb.astype(np.int16)).mean(axis=-1)
        return float(diff[background].mean())

    standing = _interval(scenario, Action.STOP)
    walking = _interval(scenario, Action.WALK)
    still = background_change((standing.start_ns + standing.end_ns) // 2 - 400 * NS_PER_MS)
    moving = background_change((walking.start_ns + walking.end_ns) // 2)
    assert moving > 3 * still


def test_feet_move_while_walking_and_rest_while_standing(scenario) -> None:  # type: ignore[no-untyped-def]
    camera = CameraModel(scenario, width=160, height=160, seed=5)

    def mask_change(t_ns: int) -> float:
        a, b = camera.frames([t_ns, t_ns + 200 * NS_PER_MS])
        return float(np.logical_xor(a.mask, b.mask).mean())

    standing = _interval(scenario, Action.STOP)
    walking = _interval(scenario, Action.WALK)
    assert mask_change((walking.start_ns + walking.end_ns) // 2) > 0.01
    assert mask_change(standing.start_ns + 200 * NS_PER_MS) == 0.0


def test_lighting_sets_brightness() -> None:
    bright = synthetic_scenario(lighting="daylight")
    dim = synthetic_scenario(lighting="dim")
    t = bright.start_ns + 1000 * NS_PER_MS
    rgb_bright = CameraModel(bright, width=160, height=160, seed=6).render(t).rgb
    rgb_dim = CameraModel(dim, width=160, height=160, seed=6).render(t).rgb
    assert rgb_dim.mean() < 0.75 * rgb_bright.mean()


def test_sun_corrupted_depth_has_large_invalid_regions() -> None:
    clean = synthetic_scenario(depth_corrupted=False)
    sunny = synthetic_scenario(depth_corrupted=True)
    times = np.linspace(clean.start_ns, clean.end_ns, 6).astype(np.int64)

    def invalid(scenario) -> float:  # type: ignore[no-untyped-def]
        camera = CameraModel(scenario, width=160, height=160, seed=7)
        shares = [
            float(((f.depth == 0) | (f.depth == DEPTH_SATURATED_MM)).mean())
            for f in camera.frames(times)
        ]
        return float(np.mean(shares))

    assert invalid(clean) < 0.02
    assert invalid(sunny) > 0.2


def test_encoders_round_trip() -> None:
    import cv2

    scenario = synthetic_scenario()
    frame = CameraModel(scenario, width=160, height=160, seed=8).render(scenario.start_ns)
    depth = cv2.imdecode(np.frombuffer(encode_png16(frame.depth), np.uint8), cv2.IMREAD_UNCHANGED)
    assert np.array_equal(depth, frame.depth)
    bgr = cv2.imdecode(np.frombuffer(encode_jpeg(frame.rgb), np.uint8), cv2.IMREAD_COLOR)
    assert np.abs(bgr[:, :, ::-1].astype(int) - frame.rgb.astype(int)).mean() < 4.0


def test_unknown_lighting_names_the_trial() -> None:
    scenario = synthetic_scenario(lighting="candlelight")
    with pytest.raises(CameraError, match=r"T01.*unknown lighting 'candlelight'"):
        CameraModel(scenario, width=160, height=160, seed=0)


def test_counterfactual_switches(scenario) -> None:  # type: ignore[no-untyped-def]
    walk = _interval(scenario, Action.WALK)
    times = np.array([walk.start_ns + 500 * NS_PER_MS, walk.end_ns - 500 * NS_PER_MS])
    kwargs = {"width": 96, "height": 96, "seed": 8}
    world = list(CameraModel(scenario, **kwargs).frames(times))
    named = list(CameraModel(scenario, floor="world", person=True, **kwargs).frames(times))
    assert all(np.array_equal(a.rgb, b.rgb) for a, b in zip(world, named, strict=True))
    alone = list(CameraModel(scenario, person=False, **kwargs).frames(times))
    assert not any(frame.mask.any() for frame in alone)
    legs = world[0].mask
    assert np.array_equal(alone[0].rgb[~legs], world[0].rgb[~legs])  # the same floor, no legs
    still = list(CameraModel(scenario, floor="still", person=False, **kwargs).frames(times))
    moved = np.abs(alone[0].rgb.astype(int) - alone[1].rgb.astype(int)).mean()
    held = np.abs(still[0].rgb.astype(int) - still[1].rgb.astype(int)).mean()
    assert held < 0.5 * moved  # only sensor noise and flicker change a still floor
    replaced = CameraModel(scenario, floor="replaced", **kwargs).render(int(times[0]))
    assert np.array_equal(replaced.mask, world[0].mask)
    assert np.abs(replaced.rgb.astype(int) - world[0].rgb.astype(int))[~legs].mean() > 10
    with pytest.raises(CameraError, match="floor mode"):
        CameraModel(scenario, floor="carpet", **kwargs)
