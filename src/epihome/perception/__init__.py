"""Perception stage: pinhole camera (projection, visibility, noise, outliers) and scenes."""

from epihome.perception.camera import (
    MIN_DEPTH_M,
    PinholeCamera,
    as_generator,
    camera_rotation,
)
from epihome.perception.scene import (
    REFERENCE_STARTS_DEG,
    Scene,
    depths_in_cameras,
    random_point_cloud,
    reference_scene,
)

__all__ = [
    "MIN_DEPTH_M",
    "REFERENCE_STARTS_DEG",
    "PinholeCamera",
    "Scene",
    "as_generator",
    "camera_rotation",
    "depths_in_cameras",
    "random_point_cloud",
    "reference_scene",
]
