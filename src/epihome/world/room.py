r"""A rendered office room with a Pioneer P3-DX-sized robot and its forward camera (MuJoCo).

Frames. The method's world frame is the target camera's (``x`` right, ``y`` down, ``z`` along
the target's optical axis; the robot moves in ``y = 0``). MuJoCo's world is ``X`` east, ``Y``
north, ``Z`` up with the floor at ``Z = 0``; the two are related by

    X = x,    Y = z,    Z = h_cam - y        (a proper rotation, det = +1),

with ``h_cam`` the camera height above the floor. A robot pose ``(x, z, phi)`` is a mocap body
at ``(x, z, 0)`` yawed by ``phi`` about ``Z`` (its forward axis ``(-sin phi, cos phi, 0)`` is the
method's ``(-sin phi, 0, cos phi)``); the camera sits on the robot's vertical rotation axis at
``h_cam``, looking forward. The pose is set kinematically every frame; there is no physics.

Camera. MuJoCo's camera is given the intrinsics of a :class:`PinholeCamera` (``focal`` and
``sensorsize`` in metres with ``resolution``): ``fx = f / s_w W``, ``fy = f / s_h H``, principal
point at the image centre, which in OpenCV pixel coordinates (origin at the centre of the
top-left pixel) is ``((W - 1) / 2, (H - 1) / 2)``. :func:`world_camera` builds that model; the
tests check that rendered points land where it projects them.

Mount. The camera may be pitched and rolled on the robot (the ``mount`` of the
:class:`PinholeCamera`, :class:`~epihome.perception.camera.Mount`: pitch > 0 down, roll > 0
right side down), a rotation about its optical centre, which stays on the robot's axis at
``h_cam``. A :class:`PitchOscillation` adds ``A sin(2 pi f t)`` to the pitch (suspension
motion) at the time set by :meth:`RoomWorld.set_time`; the controller is never told of it.

Default lens: 3 mm on the reference 6 x 6 mm sensor (``fx = 320, fy = 240`` px at 640 x 480, a
90 x 90 deg field of view). The reference 6 mm lens (53 deg) sees too little of the target's
view from the published starts behind the target: from ``(-4, -6, -50 deg)`` its view shares
about 3 deg of bearing with the target's, the 3 mm lens about 40 deg.

Room. 14 m x 22 m x 3 m (``x`` in [-7, 7], ``z`` in [-13, 9] m), walls, floor and ceiling
covered with distinct photo mosaics (:mod:`epihome.world.textures`), pillars, cabinets and
desks (:data:`FURNITURE`) in front of the target and along the walls, diffuse light without
shadows. The robot's own geoms are in a group the
robot's camera does not render.
"""

from __future__ import annotations

import math
from dataclasses import dataclass

import numpy as np
from numpy.typing import ArrayLike, NDArray

from epihome.checks import check_fields, checked, number
from epihome.closing import Closing
from epihome.errors import InvalidParameterError, RenderingUnavailableError
from epihome.perception.camera import Mount, PinholeCamera, mount_rotation
from epihome.world.gl import ensure_gl_backend
from epihome.world.textures import FLOOR_PHOTOS, WALL_PHOTOS, mosaic, png_bytes

#: The reference sensor (docs/method.md section 5: ``mx = 640 / 6``, ``my = 480 / 6`` px/mm).
SENSOR_MM = (6.0, 6.0)
DEFAULT_FOCAL_MM = 3.0
DEFAULT_RESOLUTION = (640, 480)
#: Pioneer P3-DX body (m): length, width, height; wheel radius.
P3DX_SIZE_M = (0.455, 0.381, 0.237)
P3DX_WHEEL_RADIUS_M = 0.0975
_ROBOT_GROUP = 2  # geom group of the robot's body, hidden from its own camera
#: Cabinets, shelves and pillars: centre ``(x, z)`` (m, method frame) and size ``(along x,
#: along z, height)`` (m). Those ahead of the target (``z > 0``) put texture at 2-8 m depth in
#: the target view: with only the far wall in view (one plane at 9 m) the essential matrix
#: between the target and a start 10 m behind it is ambiguous (rotation against translation;
#: 10-15 deg errors in the bearing were measured). Those behind the target line the walls,
#: clear of the paths from the published starts.
FURNITURE: tuple[tuple[tuple[float, float], tuple[float, float, float]], ...] = (
    ((-3.2, 2.6), (0.5, 0.5, 3.0)), ((2.6, 4.2), (0.5, 0.5, 3.0)),  # pillars
    ((1.2, 2.2), (1.2, 0.5, 1.1)), ((-1.6, 4.8), (1.6, 0.5, 1.5)),  # cabinets, desks
    ((4.6, 2.8), (1.0, 0.6, 1.8)), ((-5.2, 5.6), (1.4, 0.6, 2.0)),
    ((0.4, 6.6), (1.8, 0.5, 1.0)), ((5.0, 6.8), (1.2, 0.5, 1.3)), ((-4.4, 1.2), (0.8, 0.8, 0.9)),
    ((-6.5, -3.0), (0.6, 2.0, 1.8)), ((6.5, -3.0), (0.6, 1.6, 1.2)),  # along the walls
    ((-6.5, -8.0), (0.6, 1.4, 1.5)), ((6.5, -9.5), (0.6, 1.2, 2.0)),
)  # fmt: skip


#: The method's level frame (x right, y down, z forward) in the robot body's MuJoCo axes
#: (X right, Y forward, Z up): ``(x, y, z) -> (x, z, -y)``.
_LEVEL_TO_BODY = np.array([[1.0, 0.0, 0.0], [0.0, 0.0, 1.0], [0.0, -1.0, 0.0]])


def world_camera(
    resolution: tuple[int, int] = DEFAULT_RESOLUTION,
    focal_mm: float = DEFAULT_FOCAL_MM,
    mount: Mount | None = None,
) -> PinholeCamera:
    """The rendered camera as a :class:`PinholeCamera` in OpenCV pixel coordinates.

    ``fx = focal_mm W / 6``, ``fy = focal_mm H / 6`` (the reference 6 x 6 mm sensor), principal
    point ``((W - 1) / 2, (H - 1) / 2)``, ``origin_px = (0, 0)``; ``mount``: its pitch and roll
    on the robot (None: level).
    """
    W, H = parse_resolution(resolution)
    return PinholeCamera.from_focal_mm(
        focal_mm, W / SENSOR_MM[0], H / SENSOR_MM[1], 0.0, (W - 1) / 2.0, (H - 1) / 2.0,
        width=W, height=H, origin_px=(0.0, 0.0), mount=mount,
    )  # fmt: skip


@dataclass(frozen=True)
class PitchOscillation:
    """Suspension motion of the camera: ``A sin(2 pi f t)`` added to the mount's pitch (deg),
    ``A = amplitude_deg``, ``f = frequency_hz``, ``t`` the world's time (s)."""

    amplitude_deg: float = checked(1.5, number("deg", lo=0.0, hi=30.0, example="1.5"))
    frequency_hz: float = checked(1.0, number("Hz", lo=0.0, hi=50.0, example="1"))

    def __post_init__(self) -> None:
        check_fields(self)

    def pitch_offset_deg(self, t_s: float | None) -> float:
        """The added pitch (deg) at ``t_s`` (s); None: at rest (0)."""
        if t_s is None:
            return 0.0
        return self.amplitude_deg * math.sin(2.0 * math.pi * self.frequency_hz * float(t_s))


def _mujoco_cam_axes(pitch_deg: float, roll_deg: float) -> NDArray:
    """MuJoCo camera axes (x right, y up, z backwards; columns) in the robot body's frame."""
    R = _LEVEL_TO_BODY @ mount_rotation(pitch_deg, roll_deg)  # optical axes in the body
    return R * np.array([1.0, -1.0, -1.0])


def parse_resolution(resolution: str | tuple[int, int]) -> tuple[int, int]:
    """``"640x480"`` or ``(640, 480)`` -> ``(640, 480)``; positive integers only."""
    try:
        parts = resolution.lower().split("x") if isinstance(resolution, str) else resolution
        w, h = map(int, parts)
    except (TypeError, ValueError):
        raise InvalidParameterError(
            f"resolution must be WIDTHxHEIGHT in px (e.g. 640x480), got {resolution!r}"
        ) from None
    if not (16 <= w <= 4096 and 16 <= h <= 4096):
        raise InvalidParameterError(
            f"resolution must be between 16x16 and 4096x4096 px, got {w}x{h}"
        )
    return w, h


@dataclass(frozen=True)
class RoomConfig:
    """The room (metres, method frame) and its textures.

    ``texels_per_m`` sets the texture resolution, ``tile_m`` the size of a mosaic tile,
    ``seed`` the textures (the same seed gives the same room)."""

    x_range_m: tuple[float, float] = (-7.0, 7.0)
    z_range_m: tuple[float, float] = (-13.0, 9.0)
    height_m: float = 3.0
    camera_height_m: float = 0.5
    texels_per_m: float = 100.0
    tile_m: float = 1.0
    cabinets: bool = True
    seed: int = 0

    def __post_init__(self) -> None:
        (x0, x1), (z0, z1) = self.x_range_m, self.z_range_m
        if not (x0 < 0 < x1 and z0 < 0 < z1):
            raise InvalidParameterError(
                "the room must contain the target at (0, 0): x_range_m and z_range_m must "
                f"straddle 0, got {self.x_range_m}, {self.z_range_m}"
            )
        if not (0 < self.camera_height_m < self.height_m):
            raise InvalidParameterError(
                f"camera_height_m must be in (0, height_m = {self.height_m}), got "
                f"{self.camera_height_m!r}"
            )
        if not (10 <= self.texels_per_m <= 1000 and 0.1 <= self.tile_m <= 5):
            raise InvalidParameterError(
                f"texels_per_m must be in [10, 1000] and tile_m in [0.1, 5] m, got "
                f"{self.texels_per_m!r}, {self.tile_m!r}"
            )

    def contains(self, x: float, z: float, margin_m: float = 0.3) -> bool:
        """Whether ``(x, z)`` is inside the room, ``margin_m`` from the walls."""
        (x0, x1), (z0, z1) = self.x_range_m, self.z_range_m
        return x0 + margin_m <= x <= x1 - margin_m and z0 + margin_m <= z <= z1 - margin_m


def _fmt(v: ArrayLike) -> str:
    return " ".join(f"{float(c):.6g}" for c in np.ravel(v))


class _Builder:
    """Collects MJCF snippets and in-memory texture assets."""

    def __init__(self, room: RoomConfig) -> None:
        self.room = room
        self.assets: dict[str, bytes] = {}
        self.asset_xml: list[str] = []
        self.geoms: list[str] = []
        self._n = 0

    def panel(
        self, centre: ArrayLike, xaxis: ArrayLike, yaxis: ArrayLike, width_m: float,
        height_m: float, photos: tuple[str, ...], tile_m: float | None = None,
    ) -> None:  # fmt: skip
        """A textured rectangle (a plane geom) whose front faces ``xaxis x yaxis``."""
        k = self._n
        self._n += 1
        r = self.room
        tile = tile_m or r.tile_m
        w_px = max(8, round(width_m * r.texels_per_m))
        h_px = max(8, round(height_m * r.texels_per_m))
        tile_px = max(8, round(tile * r.texels_per_m))
        img = mosaic(w_px, h_px, tile_px, seed=r.seed * 1000 + k, photos=photos)
        self.assets[f"tex{k}.png"] = png_bytes(img)
        self.asset_xml.append(
            f'<texture name="tex{k}" type="2d" file="tex{k}.png"/>'
            f'<material name="mat{k}" texture="tex{k}" texrepeat="1 1" specular="0" '
            f'shininess="0" reflectance="0" emission="0.25"/>'
        )
        self.geoms.append(
            f'<geom type="plane" material="mat{k}" pos="{_fmt(centre)}" '
            f'xyaxes="{_fmt(xaxis)} {_fmt(yaxis)}" size="{width_m / 2:.6g} {height_m / 2:.6g} '
            f'2" contype="0" conaffinity="0"/>'
        )

    def box(self, centre_xy: tuple[float, float], size_m: tuple[float, float, float]) -> None:
        """A cabinet: four textured vertical faces (its top is never seen from below)."""
        cx, cy = centre_xy
        sx, sy, sz = size_m
        zc = sz / 2
        faces = (
            ((cx, cy - sy / 2, zc), (1, 0, 0), sx),  # south face, normal -Y
            ((cx, cy + sy / 2, zc), (-1, 0, 0), sx),  # north, +Y
            ((cx - sx / 2, cy, zc), (0, -1, 0), sy),  # west, -X
            ((cx + sx / 2, cy, zc), (0, 1, 0), sy),  # east, +X
        )
        for centre, xaxis, width in faces:
            self.panel(centre, xaxis, (0, 0, 1), width, sz, WALL_PHOTOS, tile_m=0.5)


def room_mjcf(room: RoomConfig, camera: PinholeCamera) -> tuple[str, dict[str, bytes]]:
    """MJCF text and texture assets of the room with the robot and its camera."""
    W, H = int(camera.width), int(camera.height)
    b = _Builder(room)
    (x0, x1), (z0, z1) = room.x_range_m, room.z_range_m
    Hr = room.height_m
    lx, lz = x1 - x0, z1 - z0
    cx, cz = (x0 + x1) / 2, (z0 + z1) / 2
    # walls face the room: xaxis x yaxis = inward normal
    b.panel((cx, z1, Hr / 2), (1, 0, 0), (0, 0, 1), lx, Hr, WALL_PHOTOS)  # north, normal -Y
    b.panel((cx, z0, Hr / 2), (-1, 0, 0), (0, 0, 1), lx, Hr, WALL_PHOTOS)  # south, +Y
    b.panel((x0, cz, Hr / 2), (0, 1, 0), (0, 0, 1), lz, Hr, WALL_PHOTOS)  # west, +X
    b.panel((x1, cz, Hr / 2), (0, -1, 0), (0, 0, 1), lz, Hr, WALL_PHOTOS)  # east, -X
    b.panel((cx, cz, 0.0), (1, 0, 0), (0, 1, 0), lx, lz, FLOOR_PHOTOS, tile_m=0.8)  # floor
    b.panel((cx, cz, Hr), (1, 0, 0), (0, -1, 0), lx, lz, FLOOR_PHOTOS, tile_m=1.5)  # ceiling
    if room.cabinets:
        for (px, pz), size in FURNITURE:
            b.box((px, pz), size)
    fx, fy = camera.fx, camera.fy
    # sensor in metres: focal 1 m keeps fx = W / s_w exactly
    sw, sh = W / fx, H / fy
    lo, wi, he = P3DX_SIZE_M
    r_w = P3DX_WHEEL_RADIUS_M
    m = camera.mount or Mount()
    axes = _mujoco_cam_axes(m.pitch_deg, m.roll_deg)
    xyaxes = "1 0 0 0 0 1" if m.is_level else _fmt(axes[:, :2].T)
    g = _ROBOT_GROUP
    robot = (
        f'<body name="robot" mocap="true" pos="0 0 0">'
        f'<geom type="box" group="{g}" size="{wi / 2} {lo / 2} {(he - r_w) / 2}" '
        f'pos="0 0 {r_w + (he - r_w) / 2}" rgba="0.7 0.1 0.1 1" contype="0" conaffinity="0"/>'
        f'<geom type="cylinder" group="{g}" size="{r_w} 0.02" pos="{-wi / 2} 0 {r_w}" '
        f'zaxis="1 0 0" rgba="0.1 0.1 0.1 1" contype="0" conaffinity="0"/>'
        f'<geom type="cylinder" group="{g}" size="{r_w} 0.02" pos="{wi / 2} 0 {r_w}" '
        f'zaxis="1 0 0" rgba="0.1 0.1 0.1 1" contype="0" conaffinity="0"/>'
        f'<geom type="cylinder" group="{g}" size="0.02 {(room.camera_height_m - he) / 2}" '
        f'pos="0 0 {(room.camera_height_m + he) / 2}" rgba="0.2 0.2 0.2 1" contype="0" '
        f'conaffinity="0"/>'
        f'<camera name="robot_camera" pos="0 0 {room.camera_height_m}" xyaxes="{xyaxes}" '
        f'resolution="{W} {H}" sensorsize="{sw:.9g} {sh:.9g}" focal="1 1"/>'
        f"</body>"
    )
    xml = (
        '<mujoco model="epihome_room">'
        f'<visual><global offwidth="{W}" offheight="{H}"/>'
        '<quality shadowsize="0"/>'
        '<headlight ambient="0.35 0.35 0.35" diffuse="0.3 0.3 0.3" specular="0 0 0"/>'
        '<map znear="0.01" zfar="60"/></visual>'
        f"<asset>{''.join(b.asset_xml)}</asset>"
        "<worldbody>"
        '<light directional="true" castshadow="false" dir="0.3 0.5 -1" diffuse="0.35 0.35 0.35"/>'
        '<light directional="true" castshadow="false" dir="-0.4 -0.3 -1" diffuse="0.25 0.25 0.25"/>'
        f"{''.join(b.geoms)}{robot}"
        "</worldbody></mujoco>"
    )
    return xml, b.assets


class RoomWorld(Closing):
    """The rendered room: ``render(pose)`` -> the robot camera's RGB image.

    ``camera``: the true camera (:func:`world_camera`; centred principal point, no skew; its
    ``mount`` pitches and rolls the rendered camera). ``oscillation``: a pitch oscillation
    (:class:`PitchOscillation`) at the time of :meth:`set_time`, unknown to ``camera``.
    Use as a context manager, or call :meth:`close`, to free the OpenGL context.
    """

    def __init__(
        self,
        camera: PinholeCamera | None = None,
        room: RoomConfig | None = None,
        oscillation: PitchOscillation | None = None,
    ):
        self.camera = camera or world_camera()
        self.room = room or RoomConfig()
        if oscillation is not None and not isinstance(oscillation, PitchOscillation):
            raise InvalidParameterError(
                f"oscillation must be a PitchOscillation or None, got {oscillation!r}; e.g. "
                "PitchOscillation(amplitude_deg=1.5, frequency_hz=1.0)"
            )
        self.oscillation = oscillation
        self.time_s: float | None = None
        cam = self.camera
        W, H = int(cam.width), int(cam.height)
        if (W, H) != (cam.width, cam.height) or abs(cam.skew) > 0:
            raise InvalidParameterError(
                f"the rendered camera needs an integer image size and no skew, got {cam!r}"
            )
        if abs(cam.cx - (W - 1) / 2) > 1e-9 or abs(cam.cy - (H - 1) / 2) > 1e-9:
            raise InvalidParameterError(
                "the rendered camera's principal point must be the image centre "
                f"(({W} - 1) / 2, ({H} - 1) / 2) in OpenCV pixels, got ({cam.cx}, {cam.cy}); "
                "give calibration errors to the controller's camera instead"
            )
        ensure_gl_backend()
        import mujoco

        xml, assets = room_mjcf(self.room, cam)
        self._mj = mujoco
        self.model = mujoco.MjModel.from_xml_string(xml, assets)
        self.data = mujoco.MjData(self.model)
        try:
            self._renderer = mujoco.Renderer(self.model, H, W)
        except Exception as exc:  # noqa: BLE001 (GL failures come as many types)
            raise RenderingUnavailableError(
                f"MuJoCo could not create an offscreen renderer ({type(exc).__name__}: {exc}); "
                "install EGL (Debian: libegl1 libgl1-mesa-dri) or OSMesa (libosmesa6), or set "
                "MUJOCO_GL to a backend that works here"
            ) from exc
        self._option = mujoco.MjvOption()
        self._option.geomgroup[_ROBOT_GROUP] = 0
        self._cam_id = mujoco.mj_name2id(self.model, mujoco.mjtObj.mjOBJ_CAMERA, "robot_camera")
        self._cam_quat0 = np.array(self.model.cam_quat[self._cam_id])

    def set_time(self, t_s: float | None) -> None:
        """The time (s) of the next renderings, for the pitch oscillation; None: at rest (the
        mount's own pitch, e.g. for the target image)."""
        self.time_s = None if t_s is None else float(t_s)

    def camera_pitch_deg(self) -> float:
        """The rendered camera's pitch now (deg): the mount's plus the oscillation's."""
        m = self.camera.mount or Mount()
        osc = self.oscillation
        return m.pitch_deg + (osc.pitch_offset_deg(self.time_s) if osc is not None else 0.0)

    # ------------------------------------------------------------------ rendering
    def set_pose(self, pose: ArrayLike) -> None:
        """Place the robot at ``(x m, z m, phi rad)`` (method frame)."""
        p = np.asarray(pose, dtype=float)
        if p.shape != (3,) or not np.all(np.isfinite(p)):
            raise InvalidParameterError(f"pose must be finite (x m, z m, phi rad), got {pose!r}")
        x, z, phi = p
        if not self.room.contains(x, z, margin_m=0.0):
            raise InvalidParameterError(
                f"pose ({x:.3g}, {z:.3g}) m is outside the room x in {self.room.x_range_m}, "
                f"z in {self.room.z_range_m}"
            )
        self.data.mocap_pos[0] = (x, z, 0.0)
        self.data.mocap_quat[0] = (math.cos(phi / 2), 0.0, 0.0, math.sin(phi / 2))
        if self.oscillation is not None:
            m = self.camera.mount or Mount()
            quat = np.empty(4)
            axes = _mujoco_cam_axes(self.camera_pitch_deg(), m.roll_deg)
            self._mj.mju_mat2Quat(quat, axes.reshape(-1))
            self.model.cam_quat[self._cam_id] = quat
        self._mj.mj_kinematics(self.model, self.data)
        self._mj.mj_camlight(self.model, self.data)

    def render(self, pose: ArrayLike) -> NDArray[np.uint8]:
        """RGB image ``(H, W, 3)`` uint8 of the robot camera at ``pose``."""
        self.set_pose(pose)
        self._renderer.update_scene(self.data, camera=self._cam_id, scene_option=self._option)
        return self._renderer.render()

    def render_depth(self, pose: ArrayLike) -> NDArray[np.float32]:
        """Depth image ``(H, W)`` in metres along the optical axis (ground truth for tests)."""
        self.set_pose(pose)
        r = self._renderer
        r.enable_depth_rendering()
        try:
            r.update_scene(self.data, camera=self._cam_id, scene_option=self._option)
            return r.render().astype(np.float32)
        finally:
            r.disable_depth_rendering()

    def render_gray(self, pose: ArrayLike) -> NDArray[np.uint8]:
        """Grey-level image ``(H, W)`` uint8 (what the tracker uses)."""
        import cv2

        return cv2.cvtColor(self.render(pose), cv2.COLOR_RGB2GRAY)

    def close(self) -> None:
        r = getattr(self, "_renderer", None)
        if r is not None:
            r.close()
            self._renderer = None


__all__ = [
    "DEFAULT_FOCAL_MM",
    "DEFAULT_RESOLUTION",
    "FURNITURE",
    "P3DX_SIZE_M",
    "PitchOscillation",
    "RoomConfig",
    "RoomWorld",
    "parse_resolution",
    "room_mjcf",
    "world_camera",
]
