"""Perception stage: pinhole camera (projection, visibility, noise, outliers), lens
distortion and calibration files, and scenes."""

from epihome.perception.camera import (
    MIN_DEPTH_M,
    PinholeCamera,
    as_generator,
    camera_rotation,
    load_camera_info_yaml,
    load_opencv_calibration,
)
from epihome.perception.lens import Distortion
from epihome.perception.scene import (
    REFERENCE_STARTS_DEG,
    Scene,
    depths_in_cameras,
    random_point_cloud,
    reference_scene,
)

__all__ = [
    "MIN_DEPTH_M",
    "Distortion",
    "REFERENCE_STARTS_DEG",
    "PinholeCamera",
    "Scene",
    "as_generator",
    "camera_rotation",
    "depths_in_cameras",
    "load_camera_info_yaml",
    "load_opencv_calibration",
    "random_point_cloud",
    "reference_scene",
]
