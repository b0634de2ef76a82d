"""Photographic textures for the rendered room, from the images scikit-image ships.

The files are read from the installed ``skimage/data`` folder (nothing is downloaded). Every
surface gets its own *mosaic*: a grid of tiles, each a random crop of a random photograph,
flipped, contrast-jittered and framed, so that no two places in the room look alike (repeated
texture would make descriptor matching ambiguous) and every tile has corners for the tracker.
Deterministic for a given seed.
"""

from __future__ import annotations

from functools import cache
from pathlib import Path

import cv2
import numpy as np
from numpy.typing import NDArray

from epihome.errors import InvalidParameterError

#: Photographs (files of ``skimage/data``) used for walls and objects.
WALL_PHOTOS: tuple[str, ...] = (
    "astronaut.png", "camera.png", "chelsea.png", "coffee.png", "coins.png", "rocket.jpg",
    "hubble_deep_field.jpg", "immunohistochemistry.png", "retina.jpg", "page.png", "text.png",
    "clock_motion.png", "moon.png", "cell.png", "motorcycle_left.png", "color.png",
)  # fmt: skip
#: Ground-like textures used for the floor and ceiling.
FLOOR_PHOTOS: tuple[str, ...] = (
    "brick.png", "gravel.png", "grass.png", "moon.png", "coins.png", "hubble_deep_field.jpg",
)  # fmt: skip


def photo_dir() -> Path:
    """The folder of images installed with scikit-image."""
    try:
        import skimage.data
    except ImportError as exc:  # pragma: no cover - a declared dependency
        raise InvalidParameterError(
            "the rendered world needs scikit-image's sample images: pip install scikit-image"
        ) from exc
    return Path(skimage.data.__file__).parent


@cache
def load_photo(name: str) -> NDArray[np.uint8]:
    """One photograph as an ``(H, W, 3)`` RGB uint8 array (grey images are replicated)."""
    from PIL import Image  # (libpng via OpenCV warns on some of these files' colour profiles)

    path = photo_dir() / name
    try:
        with Image.open(path) as im:
            img = np.array(im.convert("RGB"))
    except OSError as exc:
        raise InvalidParameterError(
            f"cannot read texture {path} ({exc}); reinstall scikit-image or choose another photo"
        ) from None
    img.setflags(write=False)
    return img


def available_photos(names: tuple[str, ...]) -> list[str]:
    """The names of ``names`` present in this scikit-image install."""
    folder = photo_dir()
    return [n for n in names if (folder / n).is_file()]


def mosaic(
    width_px: int,
    height_px: int,
    tile_px: int,
    seed: int,
    photos: tuple[str, ...] = WALL_PHOTOS,
    frame_px: int = 0,
) -> NDArray[np.uint8]:
    """A ``(height_px, width_px, 3)`` RGB texture tiled with distinct photo crops.

    Tiles are ``tile_px`` square (the last row/column is cut); each is a crop of 35-100 % of a
    random photograph's shorter side, resized, randomly flipped, with contrast in
    ``[0.7, 1.3]`` and brightness in ``[-25, 25]`` (8-bit levels), and a dark ``frame_px`` border.
    """
    if min(width_px, height_px, tile_px) < 8:
        raise InvalidParameterError(
            f"texture and tile sizes must be >= 8 px, got {width_px}x{height_px}, tile {tile_px}"
        )
    names = available_photos(photos)
    if not names:
        raise InvalidParameterError(
            f"none of the photos {photos} is in {photo_dir()}: reinstall scikit-image"
        )
    rng = np.random.default_rng(seed)
    out = np.empty((height_px, width_px, 3), dtype=np.uint8)
    for r0 in range(0, height_px, tile_px):
        for c0 in range(0, width_px, tile_px):
            img = load_photo(names[int(rng.integers(len(names)))])
            h, w = img.shape[:2]
            side = int(rng.uniform(0.35, 1.0) * min(h, w))
            y = int(rng.integers(0, h - side + 1))
            x = int(rng.integers(0, w - side + 1))
            tile = cv2.resize(img[y : y + side, x : x + side], (tile_px, tile_px),
                              interpolation=cv2.INTER_AREA)  # fmt: skip
            if rng.random() < 0.5:
                tile = tile[:, ::-1]
            if rng.random() < 0.5:
                tile = tile[::-1]
            gain, bias = rng.uniform(0.7, 1.3), rng.uniform(-25, 25)
            tile = np.clip(tile.astype(np.float32) * gain + bias, 0, 255).astype(np.uint8)
            if frame_px > 0:
                tile[:frame_px] = tile[-frame_px:] = 30
                tile[:, :frame_px] = tile[:, -frame_px:] = 30
            hh, ww = min(tile_px, height_px - r0), min(tile_px, width_px - c0)
            out[r0 : r0 + hh, c0 : c0 + ww] = tile[:hh, :ww]
    return out


def png_bytes(rgb: NDArray[np.uint8]) -> bytes:
    """PNG encoding of an RGB image (for MuJoCo's in-memory assets)."""
    ok, buf = cv2.imencode(".png", cv2.cvtColor(rgb, cv2.COLOR_RGB2BGR))
    if not ok:  # pragma: no cover - OpenCV always encodes uint8 RGB
        raise InvalidParameterError("PNG encoding of a texture failed")
    return buf.tobytes()


__all__ = ["FLOOR_PHOTOS", "WALL_PHOTOS", "available_photos", "load_photo", "mosaic", "png_bytes"]
