"""``sensor_msgs/Image`` and ``CompressedImage`` to and from NumPy arrays.

The controller takes ``(H, W)`` grey or ``(H, W, 3)`` RGB uint8 arrays. Encodings read
(``sensor_msgs/image_encodings``): ``mono8``, ``rgb8``, ``bgr8``, ``rgba8``, ``bgra8`` and
``mono16`` (scaled to 8 bits by its high byte, a fixed mapping so that a feature looks the
same from frame to frame); rows may be padded (``step`` > ``width x bytes per pixel``). Any
other encoding is refused with an error naming it. Compressed images: ``jpeg`` and ``png``
(image_transport's ``format`` field, e.g. ``"rgb8; jpeg compressed bgr8"``), decoded by OpenCV
once their header says they have the camera's size.
"""

from __future__ import annotations

from typing import Any

import cv2
import numpy as np
from numpy.typing import NDArray

from epihome.errors import InvalidParameterError

#: encoding -> (channels, bytes per channel)
ENCODINGS: dict[str, tuple[int, int]] = {
    "mono8": (1, 1),
    "rgb8": (3, 1),
    "bgr8": (3, 1),
    "rgba8": (4, 1),
    "bgra8": (4, 1),
    "mono16": (1, 2),
}
COMPRESSED_FORMATS = ("jpeg", "png")
#: Largest compressed image decoded when the camera model's size is not known (px): 4096^2.
MAX_PIXELS = 4096 * 4096
#: How far into a JPEG the frame header is looked for (bytes; EXIF thumbnails come first).
MAX_HEADER_BYTES = 1 << 20
_PNG_SIGNATURE = b"\x89PNG\r\n\x1a\n"


def image_to_array(msg: Any) -> NDArray[np.uint8]:
    """A ``sensor_msgs/Image`` as ``(H, W)`` grey or ``(H, W, 3)`` RGB uint8 (a view of the
    message's buffer where no conversion is needed)."""
    enc = str(msg.encoding)
    if enc not in ENCODINGS:
        raise InvalidParameterError(
            f"image encoding {enc!r} is not supported: publish one of {', '.join(ENCODINGS)} "
            "(or use --compressed for jpeg/png)"
        )
    channels, depth = ENCODINGS[enc]
    h, w, step = int(msg.height), int(msg.width), int(msg.step)
    row = w * channels * depth
    buf = _octets(msg.data)
    if h <= 0 or w <= 0 or step < row or buf.size < step * (h - 1) + row:
        raise InvalidParameterError(
            f"image {w}x{h} {enc} with step {step} needs at least {step * max(h - 1, 0) + row} "
            f"bytes of data, got {buf.size}: the message is malformed"
        )
    rows = np.lib.stride_tricks.as_strided(buf, shape=(h, row), strides=(step, 1))
    if depth == 2:
        px = rows.reshape(h, w, 2)
        high = px[..., 0] if msg.is_bigendian else px[..., 1]
        return np.ascontiguousarray(high)
    img = rows.reshape(h, w, channels) if channels > 1 else rows.reshape(h, w)
    if enc == "bgr8":
        return cv2.cvtColor(img, cv2.COLOR_BGR2RGB)
    if enc == "rgba8":
        return cv2.cvtColor(img, cv2.COLOR_RGBA2RGB)
    if enc == "bgra8":
        return cv2.cvtColor(img, cv2.COLOR_BGRA2RGB)
    return img


def compressed_to_array(
    msg: Any, size: tuple[int, int] | None = None, max_pixels: int = MAX_PIXELS
) -> NDArray[np.uint8]:
    """A ``sensor_msgs/CompressedImage`` (jpeg or png) as ``(H, W)`` or ``(H, W, 3)`` RGB.

    The image size is read from the file's header (PNG ``IHDR``, JPEG ``SOFn``) before it is
    decoded, and the image is refused unless it is ``size = (width, height)`` px (the camera
    model's) or, without ``size``, at most ``max_pixels``: a few hundred kB of PNG can decode to
    gigabytes (a decompression bomb) and would hold the decoder for seconds."""
    fmt = str(msg.format).lower()
    if not any(f in fmt for f in COMPRESSED_FORMATS):
        raise InvalidParameterError(
            f"compressed image format {msg.format!r} is not supported: use jpeg or png"
        )
    buf = _octets(msg.data)
    w, h = header_size(buf)
    if size is not None and (w, h) != (int(size[0]), int(size[1])):
        raise InvalidParameterError(
            f"compressed image is {w}x{h} px by its header, the camera model {int(size[0])}x"
            f"{int(size[1])} px: refused before decoding (publish the calibrated size, or the "
            "camera_info of this stream)"
        )
    if w * h > max_pixels:
        raise InvalidParameterError(
            f"compressed image is {w}x{h} px by its header, more than {max_pixels:,} pixels: "
            "refused before decoding"
        )
    img = cv2.imdecode(buf, cv2.IMREAD_UNCHANGED) if buf.size else None
    if img is None:
        raise InvalidParameterError(
            f"compressed image ({msg.format!r}, {buf.size} bytes) could not be decoded"
        )
    if img.dtype == np.uint16:
        img = (img >> 8).astype(np.uint8)
    if img.ndim == 3:
        code = cv2.COLOR_BGR2RGB if img.shape[2] == 3 else cv2.COLOR_BGRA2RGB
        img = cv2.cvtColor(img, code)
    return img


def header_size(buf: NDArray[np.uint8] | bytes) -> tuple[int, int]:
    """``(width, height)`` px of a PNG or JPEG file, read from its header (no decoding).

    PNG: the ``IHDR`` chunk that must follow the signature. JPEG: the first start-of-frame
    segment (``SOF0``-``SOF15`` but ``DHT``, ``JPG``, ``DAC``), found by walking the segments
    from ``SOI``. Anything else, or a header cut short, is refused."""
    # a view, not a copy: the walk reads a few bytes of each segment header
    b = memoryview(buf).cast("B")[:MAX_HEADER_BYTES]
    if b[:8] == _PNG_SIGNATURE:
        if len(b) < 24 or b[12:16] != b"IHDR":
            raise InvalidParameterError("PNG image without an IHDR chunk: the data is malformed")
        return int.from_bytes(b[16:20], "big"), int.from_bytes(b[20:24], "big")
    if b[:2] == b"\xff\xd8":
        i = 2
        while i + 4 <= len(b):
            if b[i] != 0xFF:
                break
            marker = b[i + 1]
            if marker == 0xFF:  # fill byte
                i += 1
                continue
            if marker in (0x01, *range(0xD0, 0xD8)):  # segments without a length
                i += 2
                continue
            length = int.from_bytes(b[i + 2 : i + 4], "big")
            if 0xC0 <= marker <= 0xCF and marker not in (0xC4, 0xC8, 0xCC):
                if i + 9 > len(b) or length < 7:
                    break
                h = int.from_bytes(b[i + 5 : i + 7], "big")
                return int.from_bytes(b[i + 7 : i + 9], "big"), h
            if length < 2:
                break
            i += 2 + length
        raise InvalidParameterError(
            f"JPEG image without a readable frame header in its first {len(b)} bytes: the data "
            "is malformed"
        )
    raise InvalidParameterError(
        f"compressed image data is neither PNG nor JPEG (starts with {b[:8].hex() or 'nothing'})"
    )


def _octets(data: Any) -> NDArray[np.uint8]:
    """A message's ``data`` as a flat uint8 array, without a copy where it is bytes-like."""
    if isinstance(data, bytes | bytearray | memoryview):
        return np.frombuffer(data, np.uint8)
    return np.frombuffer(bytes(data), np.uint8)  # a list of ints (a hand-made message)


def array_to_image(img: NDArray[np.uint8], stamp: Any, frame_id: str = "camera") -> Any:
    """An ``(H, W, 3)`` RGB (``rgb8``) or ``(H, W)`` (``mono8``) uint8 array as a
    ``sensor_msgs/Image`` with ``stamp`` (a ``builtin_interfaces/Time``)."""
    from epihome.ros.msgs import Header, Image

    img = np.ascontiguousarray(img)
    if img.dtype != np.uint8 or img.ndim not in (2, 3) or (img.ndim == 3 and img.shape[2] != 3):
        raise InvalidParameterError(
            f"array_to_image takes (H, W) or (H, W, 3) uint8, got {img.shape} {img.dtype}"
        )
    h, w = img.shape[:2]
    channels = 1 if img.ndim == 2 else 3
    return Image(
        header=Header(stamp=stamp, frame_id=frame_id), height=h, width=w,
        encoding="mono8" if channels == 1 else "rgb8", is_bigendian=0, step=w * channels,
        data=img.tobytes(),
    )  # fmt: skip


__all__ = [
    "COMPRESSED_FORMATS",
    "ENCODINGS",
    "MAX_PIXELS",
    "array_to_image",
    "compressed_to_array",
    "header_size",
    "image_to_array",
]
