"""Decode sensor_msgs images by hand: step padding, endianness, encodings, compressedDepth.

rosbags-image gets several of these wrong, so decoding is done here with numpy and OpenCV.
Colour comes out as uint8 H x W x 3 in RGB order; depth as uint16 H x W in millimetres.
"""

from __future__ import annotations

import struct
from typing import Any

import cv2
import numpy as np
import numpy.typing as npt

from walkit_data.sync.errors import SyncError

Image = npt.NDArray[Any]

# encoding -> (numpy dtype, channels)
_RAW_ENCODINGS: dict[str, tuple[str, int]] = {
    "rgb8": ("u1", 3),
    "bgr8": ("u1", 3),
    "rgba8": ("u1", 4),
    "bgra8": ("u1", 4),
    "mono8": ("u1", 1),
    "8uc1": ("u1", 1),
    "8uc3": ("u1", 3),
    "mono16": ("u2", 1),
    "16uc1": ("u2", 1),
    "32fc1": ("f4", 1),
}
_COMPRESSED_DEPTH_HEADER = struct.Struct("<iff")  # format enum, depthQuantA, depthQuantB


class ImageDecodeError(SyncError):
    """An image message cannot be decoded (bad size, unknown encoding, corrupt payload)."""


def decode_raw(
    *,
    height: int,
    width: int,
    encoding: str,
    is_bigendian: bool,
    step: int,
    data: bytes | npt.NDArray[np.uint8],
) -> Image:
    """Decode the pixels of a sensor_msgs/Image.

    Args:
        height: rows.
        width: columns.
        encoding: rgb8, bgr8, rgba8, bgra8, mono8, mono16, 16UC1, 32FC1 (metres) or 8UC1/8UC3.
        is_bigendian: multi-byte pixels are big-endian.
        step: bytes per row, possibly more than width x pixel size (row padding).
        data: the raw bytes.

    Returns:
        RGB uint8 H x W x 3 for colour encodings, uint16 H x W (mm) for depth encodings,
        uint8 H x W for mono8.

    Raises:
        ImageDecodeError: unknown encoding or too few bytes for height x step.
    """
    key = encoding.lower()
    if key not in _RAW_ENCODINGS:
        raise ImageDecodeError(f"unsupported image encoding {encoding!r}")
    kind, channels = _RAW_ENCODINGS[key]
    dtype = np.dtype(kind).newbyteorder(">" if is_bigendian else "<")
    row_bytes = width * channels * dtype.itemsize
    if step < row_bytes:
        raise ImageDecodeError(f"step {step} < {row_bytes} bytes needed for a {encoding} row")
    buffer = np.frombuffer(data, dtype=np.uint8)
    if buffer.size < height * step:
        raise ImageDecodeError(f"{buffer.size} bytes for {height} rows of step {step}")
    rows = buffer[: height * step].reshape(height, step)[:, :row_bytes]
    pixels = np.ascontiguousarray(rows).view(dtype).reshape(height, width, channels)
    pixels = pixels.astype(dtype.newbyteorder("="), copy=False)
    if key in ("bgr8", "bgra8"):
        return np.ascontiguousarray(pixels[..., 2::-1])
    if key in ("rgb8", "rgba8", "8uc3"):
        return np.ascontiguousarray(pixels[..., :3])
    plane = pixels[..., 0]
    if key == "32fc1":
        return _metres_to_mm(plane)
    return np.ascontiguousarray(plane)


def decode_compressed(fmt: str, data: bytes | npt.NDArray[np.uint8]) -> Image:
    """Decode a sensor_msgs/CompressedImage (JPEG or PNG) or a compressedDepth image.

    Args:
        fmt: the message's `format` field ("jpeg", "png", "rgb8; jpeg compressed bgr8",
            "16UC1; compressedDepth png", ...).
        data: the compressed bytes.

    Returns:
        RGB uint8 H x W x 3 for colour, uint16 H x W for 16-bit PNG / compressedDepth,
        uint8 H x W for 8-bit grey.

    Raises:
        ImageDecodeError: the payload is not a decodable image.
    """
    payload = np.frombuffer(data, dtype=np.uint8)
    lowered = fmt.lower()
    if "compresseddepth" in lowered:
        return _decode_compressed_depth(lowered, payload)
    image = cv2.imdecode(payload, cv2.IMREAD_UNCHANGED)
    if image is None:
        raise ImageDecodeError(f"cannot decode {fmt or 'compressed'} image ({payload.size} bytes)")
    if image.ndim == 3:
        code = cv2.COLOR_BGRA2RGB if image.shape[2] == 4 else cv2.COLOR_BGR2RGB
        return np.asarray(cv2.cvtColor(image, code))
    return np.asarray(image)


def _decode_compressed_depth(fmt: str, payload: npt.NDArray[np.uint8]) -> Image:
    # compressed_depth_image_transport prepends a 12-byte ConfigHeader to the PNG.
    header_size = _COMPRESSED_DEPTH_HEADER.size
    if payload.size <= header_size:
        raise ImageDecodeError(f"compressedDepth payload of {payload.size} bytes has no image")
    _, quant_a, quant_b = _COMPRESSED_DEPTH_HEADER.unpack_from(payload.tobytes()[:header_size])
    image = cv2.imdecode(payload[header_size:], cv2.IMREAD_UNCHANGED)
    if image is None:
        # Some old recorders wrote the PNG without the header.
        image = cv2.imdecode(payload, cv2.IMREAD_UNCHANGED)
    if image is None:
        raise ImageDecodeError("cannot decode compressedDepth PNG after its 12-byte header")
    if fmt.startswith("32fc1"):
        # Inverse-depth quantisation: depth = a / (value - b) metres; 0 means no depth.
        values = image.astype(np.float64)
        with np.errstate(divide="ignore", invalid="ignore"):
            metres = np.where(values > 0, quant_a / (values - quant_b), 0.0)
        return _metres_to_mm(metres.astype(np.float32))
    return np.asarray(image.astype(np.uint16, copy=False))


def _metres_to_mm(metres: npt.NDArray[Any]) -> npt.NDArray[np.uint16]:
    finite = np.where(np.isfinite(metres) & (metres > 0), metres, 0.0)
    return np.asarray(np.clip(np.rint(finite * 1000.0), 0, 65535).astype(np.uint16))


def as_rgb(image: Image) -> npt.NDArray[np.uint8]:
    """A colour frame as RGB uint8 H x W x 3 (grey frames are repeated over 3 channels)."""
    if image.ndim == 2:
        image = np.repeat(image[..., None], 3, axis=2)
    if image.dtype != np.uint8:
        image = (
            (image >> 8).astype(np.uint8) if image.dtype == np.uint16 else image.astype(np.uint8)
        )
    return np.ascontiguousarray(image)


def decode_message(msgtype: str, message: Any) -> Image:
    """Decode a deserialised Image or CompressedImage message.

    Args:
        msgtype: "sensor_msgs/msg/Image" or "sensor_msgs/msg/CompressedImage".
        message: the deserialised message.

    Returns:
        The decoded image (see decode_raw and decode_compressed).

    Raises:
        ImageDecodeError: unsupported type or undecodable content.
    """
    if msgtype.endswith("CompressedImage"):
        return decode_compressed(str(message.format), message.data)
    if msgtype.endswith("/Image"):
        return decode_raw(
            height=int(message.height),
            width=int(message.width),
            encoding=str(message.encoding),
            is_bigendian=bool(message.is_bigendian),
            step=int(message.step),
            data=message.data,
        )
    raise ImageDecodeError(f"not an image message type: {msgtype}")
