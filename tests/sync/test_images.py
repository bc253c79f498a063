"""Image decoding on real sensor_msgs written to a bag and read back."""

from __future__ import annotations

from pathlib import Path

import bag_factory as f
import cv2
import numpy as np
import pytest

from walkit_data.sync.bags import BagReader
from walkit_data.sync.images import ImageDecodeError, as_rgb, decode_compressed, decode_message

RNG = np.random.default_rng(3)
RGB = RNG.integers(0, 256, (5, 7, 3), dtype=np.uint8)
DEPTH = RNG.integers(0, 65535, (5, 7), dtype=np.uint16)


def _through_bag(tmp_path: Path, msgtype: str, msg: object) -> np.ndarray:
    tmp_path.mkdir(parents=True, exist_ok=True)
    path = f.write_ros1(tmp_path / "img.bag", [f.Msg("/img", msgtype, 1, msg)])
    with BagReader(path) as bag:
        (raw,) = list(bag.messages())
        return decode_message(raw.msgtype, bag.deserialize(raw))


@pytest.mark.parametrize("pad", [0, 3])
def test_rgb8_bgr8_mono8_with_row_padding(tmp_path: Path, pad: int) -> None:
    img = "sensor_msgs/msg/Image"
    rgb = _through_bag(tmp_path / "a", img, f.image_msg(1, RGB, "rgb8", pad=pad))
    np.testing.assert_array_equal(rgb, RGB)
    bgr = _through_bag(tmp_path / "b", img, f.image_msg(1, RGB[..., ::-1], "bgr8", pad=pad))
    np.testing.assert_array_equal(bgr, RGB)
    mono = _through_bag(tmp_path / "c", img, f.image_msg(1, RGB[..., 0], "mono8", pad=pad))
    np.testing.assert_array_equal(mono, RGB[..., 0])
    np.testing.assert_array_equal(as_rgb(mono)[..., 2], RGB[..., 0])


@pytest.mark.parametrize("bigendian", [False, True])
def test_16uc1_endianness_and_padding(tmp_path: Path, bigendian: bool) -> None:
    msg = f.image_msg(1, DEPTH, "16UC1", pad=2, bigendian=bigendian)
    depth = _through_bag(tmp_path, "sensor_msgs/msg/Image", msg)
    assert depth.dtype == np.uint16
    np.testing.assert_array_equal(depth, DEPTH)


def test_png_depth_stays_16_bit_and_jpeg_is_rgb(tmp_path: Path) -> None:
    cimg = "sensor_msgs/msg/CompressedImage"
    png = _through_bag(tmp_path / "a", cimg, f.compressed_msg(1, f.png_bytes(DEPTH), "png"))
    assert png.dtype == np.uint16
    np.testing.assert_array_equal(png, DEPTH)
    flat = np.zeros((16, 16, 3), np.uint8)
    flat[..., 0] = 200  # pure red survives JPEG closely
    jpg = _through_bag(tmp_path / "b", cimg, f.compressed_msg(1, f.jpeg_bytes(flat), "jpeg"))
    assert jpg.shape == (16, 16, 3)
    assert abs(int(jpg[..., 0].mean()) - 200) < 4 and int(jpg[..., 2].mean()) < 10


def test_compressed_depth_skips_the_12_byte_header(tmp_path: Path) -> None:
    payload = f.compressed_depth_bytes(DEPTH)
    msg = f.compressed_msg(1, payload, "16UC1; compressedDepth png")
    depth = _through_bag(tmp_path, "sensor_msgs/msg/CompressedImage", msg)
    np.testing.assert_array_equal(depth, DEPTH)
    # Without skipping the header the PNG signature is not at offset 0.
    assert cv2.imdecode(np.frombuffer(payload, np.uint8), cv2.IMREAD_UNCHANGED) is None


def test_bad_images_fail_clearly() -> None:
    with pytest.raises(ImageDecodeError, match="cannot decode"):
        decode_compressed("jpeg", b"not a jpeg")
    msg = f.image_msg(1, RGB, "rgb8")
    msg.encoding = "yuv422"
    with pytest.raises(ImageDecodeError, match="unsupported image encoding"):
        decode_message("sensor_msgs/msg/Image", msg)
    msg = f.image_msg(1, RGB, "rgb8")
    msg.height = 50
    with pytest.raises(ImageDecodeError, match="bytes for 50 rows"):
        decode_message("sensor_msgs/msg/Image", msg)
