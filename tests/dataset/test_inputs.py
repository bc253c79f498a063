"""DIF/ADD inputs, the running ADD and preprocessing (walkit_data.dataset.inputs)."""

from __future__ import annotations

import numpy as np
import pytest

from walkit_data.dataset.inputs import (
    REFERENCE_ROI_480,
    RunningAdd,
    add_input,
    dif_input,
    preprocess,
    scale_roi,
)


def _window(seed: int, t: int = 4, h: int = 12, w: int = 10, c: int = 3) -> np.ndarray:
    return np.random.default_rng(seed).integers(0, 256, size=(t, h, w, c), dtype=np.uint8)


def test_dif_is_last_minus_first_without_uint8_wraparound():
    window = np.zeros((4, 2, 2, 3), dtype=np.uint8)
    window[0] = 200
    window[-1] = 10
    window[1:3] = 77  # middle frames do not count
    dif = dif_input(window)
    assert dif.dtype == np.float32
    assert dif.shape == (2, 2, 3)
    assert np.all(dif == -190.0)


def test_add_is_the_exact_sum_of_the_window():
    window = _window(1)
    add = add_input(window)
    assert add.dtype == np.float32
    np.testing.assert_array_equal(add, window.astype(np.int64).sum(axis=0).astype(np.float32))
    assert add.max() > 255  # no uint8 overflow


def test_inputs_reject_single_frames_and_bad_shapes():
    with pytest.raises(ValueError, match="at least 2"):
        dif_input(_window(2, t=1))
    with pytest.raises(ValueError, match="T×H×W"):
        add_input(np.zeros((4, 5), dtype=np.uint8))


def test_running_add_matches_add_input_over_a_stream():
    frames = _window(3, t=30)
    running = RunningAdd(4)
    outputs = [running.push(frame) for frame in frames]
    assert all(out is None for out in outputs[:3])
    for end in range(3, 30):
        expected = add_input(frames[end - 3 : end + 1])
        out = outputs[end]
        assert out is not None
        np.testing.assert_array_equal(out, expected)


def test_running_add_returns_copies_and_checks_shapes():
    running = RunningAdd(2)
    frames = _window(4, t=3)
    running.push(frames[0])
    first = running.push(frames[1])
    assert first is not None
    kept = first.copy()
    running.push(frames[2])
    np.testing.assert_array_equal(first, kept)
    with pytest.raises(ValueError, match="shape"):
        running.push(np.zeros((3, 3, 3), dtype=np.uint8))


def test_scale_roi_for_the_reference_and_a_smaller_frame():
    assert scale_roi(REFERENCE_ROI_480, (480, 480, 3)) == REFERENCE_ROI_480
    assert scale_roi(REFERENCE_ROI_480, (160, 160)) == (20, 150, 28, 122)
    assert scale_roi(REFERENCE_ROI_480, (240, 320)) == (30, 225, 57, 243)
    with pytest.raises(ValueError):
        scale_roi((10, 5, 0, 100), (160, 160))


def test_preprocess_add_scales_to_unit_range_and_pads_with_zeros():
    window = np.full((4, 40, 20, 3), 255, dtype=np.uint8)
    out = preprocess(add_input(window), kind="add", size=224)
    assert out.shape == (224, 224, 3)
    assert out.dtype == np.float32
    # 40×20 → 224×112, centred: columns 56..167 are the image (value 1), the rest padding (0).
    np.testing.assert_allclose(out[:, 56:168], 1.0, atol=1e-6)
    assert np.all(out[:, :56] == 0.0)
    assert np.all(out[:, 168:] == 0.0)


def test_preprocess_dif_maps_minus255_to_0_and_padding_to_half():
    window = np.zeros((4, 20, 40, 3), dtype=np.uint8)
    window[0] = 255  # last − first = −255 everywhere
    out = preprocess(dif_input(window), kind="dif", size=100)
    assert out.shape == (100, 100, 3)
    np.testing.assert_allclose(out[25:75], 0.0, atol=1e-6)
    np.testing.assert_allclose(out[:25], 0.5)
    np.testing.assert_allclose(out[75:], 0.5)


def test_preprocess_crops_to_the_roi_before_resizing():
    image = np.zeros((160, 160, 3), dtype=np.float32)
    roi = scale_roi(REFERENCE_ROI_480, image.shape)
    row0, row1, col0, col1 = roi
    image[row0:row1, col0:col1] = 4 * 255.0  # bright inside the crop only
    out = preprocess(image, kind="add", roi=roi, size=224)
    height, width = row1 - row0, col1 - col0
    new_w = round(width * 224 / height)
    left = (224 - new_w) // 2
    # Nothing outside the crop survives: the image part is uniformly 1, the padding 0.
    np.testing.assert_allclose(out[:, left + 1 : left + new_w - 1], 1.0, atol=1e-6)
    assert np.all(out[:, : left - 1] == 0.0)


def test_preprocess_keeps_grayscale_and_validates_arguments():
    image = np.full((30, 30), 510.0, dtype=np.float32)
    out = preprocess(image, kind="add", window_length=2, size=16)
    assert out.shape == (16, 16)
    np.testing.assert_allclose(out, 1.0, atol=1e-6)
    with pytest.raises(ValueError, match="kind"):
        preprocess(image, kind="sum", size=16)  # type: ignore[arg-type]
    with pytest.raises(ValueError, match="region"):
        preprocess(image, kind="add", roi=(0, 40, 0, 10))
