"""Rendered worlds (MuJoCo, offscreen): the room, its textures and the OpenGL backend.

Importing this package does not import MuJoCo; :class:`~epihome.world.room.RoomWorld` does,
after :func:`~epihome.world.gl.ensure_gl_backend` has chosen ``MUJOCO_GL``.
"""

from epihome.world.gl import ensure_gl_backend, select_backend
from epihome.world.room import (
    DEFAULT_FOCAL_MM,
    DEFAULT_RESOLUTION,
    FURNITURE,
    PitchOscillation,
    RoomConfig,
    RoomWorld,
    parse_resolution,
    world_camera,
)

__all__ = [
    "DEFAULT_FOCAL_MM",
    "DEFAULT_RESOLUTION",
    "FURNITURE",
    "PitchOscillation",
    "RoomConfig",
    "RoomWorld",
    "ensure_gl_backend",
    "parse_resolution",
    "select_backend",
    "world_camera",
]
