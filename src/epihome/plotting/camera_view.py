"""The camera view of an image run: tracked points drawn on the frame, the target inset.

Green: tracks RANSAC kept this frame; red: rejected by RANSAC, or dropped this frame (left
the image, failed the forward-backward check). The target image is inset, a quarter size, in
the top-right corner. :class:`FrameWriter` is a frame sink for
:func:`~epihome.sim.image_loop.simulate_images`: thumbnails every ``every_s`` seconds into
``frames/``, or every frame into ``camera.mp4`` (OpenCV's MPEG-4 writer).
"""

from __future__ import annotations

from pathlib import Path

import cv2
import numpy as np
from numpy.typing import NDArray

from epihome.errors import InvalidParameterError
from epihome.pipeline.image_homing import FrameInfo

GREEN = (0, 200, 0)  # BGR
RED = (0, 0, 230)


def draw_camera_view(
    rgb: NDArray[np.uint8], info: FrameInfo, target_rgb: NDArray[np.uint8] | None = None,
    t: float | None = None,
) -> NDArray[np.uint8]:  # fmt: skip
    """A BGR image (for OpenCV writers) of the frame with the tracks and the target inset."""
    out = cv2.cvtColor(rgb, cv2.COLOR_RGB2BGR)
    h, w = out.shape[:2]
    r = max(2, w // 213)
    uv = np.round(info.uv).astype(int)
    for (u, v), good in zip(uv, info.inlier, strict=True):  # drawing, not a computation
        cv2.circle(out, (int(u), int(v)), r, GREEN if good else RED, 1, cv2.LINE_AA)
    for u, v in np.round(info.lost_uv).astype(int):
        cv2.drawMarker(out, (int(u), int(v)), RED, cv2.MARKER_TILTED_CROSS, 2 * r + 2, 1)
    if target_rgb is not None:
        th, tw = h // 4, w // 4
        inset = cv2.resize(cv2.cvtColor(target_rgb, cv2.COLOR_RGB2BGR), (tw, th))
        out[4 : 4 + th, w - tw - 4 : w - 4] = inset
        cv2.rectangle(out, (w - tw - 5, 3), (w - 3, 5 + th), (255, 255, 255), 1)
        cv2.putText(out, "target", (w - tw, th - 2), cv2.FONT_HERSHEY_SIMPLEX, 0.4,
                    (255, 255, 255), 1, cv2.LINE_AA)  # fmt: skip
    label = f"{info.n_tracked} tracks, {int(np.count_nonzero(info.inlier))} inliers"
    if t is not None:
        label = f"t = {t:6.2f} s   " + label
    if info.n_added or info.n_reacquired:
        label += f"   +{info.n_added} new, +{info.n_reacquired} re-acquired"
    cv2.putText(out, label, (6, h - 8), cv2.FONT_HERSHEY_SIMPLEX, 0.45, (255, 255, 255), 1,
                cv2.LINE_AA)  # fmt: skip
    return out


class FrameWriter:
    """Frame sink: ``frames/frame_XXXXX.jpg`` thumbnails (``width`` px wide) every
    ``every_s`` s, or with ``video=True`` every frame to ``camera.mp4`` at ``fps``."""

    def __init__(
        self, out_dir: Path, video: bool = False, fps: float = 12.0, every_s: float = 2.0,
        width: int = 320,
    ) -> None:  # fmt: skip
        if every_s <= 0 or fps <= 0 or width < 16:
            raise InvalidParameterError(
                f"every_s and fps must be > 0 and width >= 16 px, got {every_s}, {fps}, {width}"
            )
        self.out_dir = Path(out_dir)
        self.video = video
        self.fps = fps
        self.every_s = every_s
        self.width = width
        self._writer: cv2.VideoWriter | None = None
        self._next_t = 0.0
        self.n_written = 0
        self.path = self.out_dir / ("camera.mp4" if video else "frames")

    def __call__(
        self, k: int, t: float, rgb: NDArray, info: FrameInfo, target_rgb: NDArray
    ) -> None:
        if not self.video and t + 1e-9 < self._next_t:
            return
        img = draw_camera_view(rgb, info, target_rgb, t)
        if self.video:
            if self._writer is None:
                self.out_dir.mkdir(parents=True, exist_ok=True)
                h, w = img.shape[:2]
                fourcc = cv2.VideoWriter_fourcc(*"mp4v")
                self._writer = cv2.VideoWriter(str(self.path), fourcc, self.fps, (w, h))
                if not self._writer.isOpened():
                    raise InvalidParameterError(
                        f"OpenCV cannot write MPEG-4 video to {self.path}; run without --video "
                        "for thumbnails"
                    )
            self._writer.write(img)
        else:
            self.path.mkdir(parents=True, exist_ok=True)
            h, w = img.shape[:2]
            small = cv2.resize(img, (self.width, round(h * self.width / w)),
                               interpolation=cv2.INTER_AREA)  # fmt: skip
            cv2.imwrite(str(self.path / f"frame_{k:05d}.jpg"), small)
            self._next_t = t + self.every_s
        self.n_written += 1

    def close(self) -> None:
        if self._writer is not None:
            self._writer.release()
            self._writer = None


__all__ = ["FrameWriter", "draw_camera_view"]
