"""Self-calibration of the mount from planar motion: synthetic frame pairs with a known mount."""

from __future__ import annotations

import math

import numpy as np
import pytest

from epihome.errors import InvalidParameterError
from epihome.perception.camera import Mount, camera_rotation
from epihome.perception.mount_calibration import estimate_mount, rotation_axis_angle


def small_rotations(sigma_rad: float, n: int, rng: np.random.Generator) -> np.ndarray:
    """Rotations by Gaussian rotation vectors (Rodrigues)."""
    w = sigma_rad * rng.standard_normal((n, 3))
    th = np.linalg.norm(w, axis=1)
    k = w / np.where(th > 0, th, 1.0)[:, None]
    K = np.zeros((n, 3, 3))
    K[:, 0, 1], K[:, 0, 2], K[:, 1, 2] = -k[:, 2], k[:, 1], -k[:, 0]
    K = K - np.swapaxes(K, 1, 2)
    s, c = np.sin(th)[:, None, None], np.cos(th)[:, None, None]
    return np.eye(3) + s * K + (1 - c) * K @ K


def pairs(mount: Mount, n: int, noise_deg: float, seed: int) -> tuple[np.ndarray, np.ndarray]:
    """Frame-to-frame poses (camera frame) along a unicycle path (v 0.3 m/s, omega a slow
    sine up to 0.4 rad/s, frames 0.5 s apart), with rotation noise and a translation
    direction noise of ``noise_deg`` (deg, per axis)."""
    rng = np.random.default_rng(seed)
    t = 0.5 * np.arange(n + 1)
    phi = 0.8 * np.sin(0.5 * t)
    dphi = np.gradient(phi, t)
    v = 0.3
    x = np.cumsum(-np.sin(phi) * v * 0.5)
    z = np.cumsum(np.cos(phi) * v * 0.5)
    C = np.column_stack([x, 0 * x, z])
    Rw = camera_rotation(phi)
    R_L = np.swapaxes(Rw[1:], 1, 2) @ Rw[:-1]  # X_L2 = R_L X_L1 + t_L
    t_L = np.einsum("kji,kj->ki", Rw[1:], C[:-1] - C[1:])
    M = mount.R
    R = M.T @ R_L @ M
    tc = t_L @ M  # rows (M^T t_L)^T
    e = math.radians(noise_deg)
    R = small_rotations(e, n, rng) @ R
    tc = tc / np.linalg.norm(tc, axis=1)[:, None] + e * rng.standard_normal((n, 3))
    assert np.abs(dphi).max() > 0.3
    return R, tc


def test_rotation_axis_angle_of_known_rotations():
    axis, angle = rotation_axis_angle(camera_rotation(np.array([0.3, -1.0, 0.0])))
    np.testing.assert_allclose(angle, [0.3, 1.0, 0.0], atol=1e-12)
    np.testing.assert_allclose(np.abs(axis[:2, 1]), 1.0, atol=1e-12)


@pytest.mark.parametrize(
    ("mount", "noise_deg", "seed"),
    [(Mount(6.0), 0.05, 0), (Mount(10.0, 2.0), 0.1, 1), (Mount(-3.0, -4.0), 0.2, 2)],
)
def test_the_mount_is_recovered_within_its_reported_3_sigma(mount, noise_deg, seed):
    R, t = pairs(mount, 60, noise_deg, seed)
    est = estimate_mount(R, t, rng=seed)
    assert est.n_pairs == 60 and est.mount == Mount(est.pitch_deg, est.roll_deg)
    for got, true, sigma in ((est.pitch_deg, mount.pitch_deg, est.sigma_pitch_deg),
                             (est.roll_deg, mount.roll_deg, est.sigma_roll_deg)):  # fmt: skip
        assert 0 < sigma < 0.5
        assert abs(got - true) < 3 * sigma + 1e-3, (got, true, sigma)
    np.testing.assert_allclose(est.normal, mount.R[1], atol=0.01)  # R^T e_y


def test_noise_free_motion_gives_the_mount_exactly():
    R, t = pairs(Mount(7.5, -1.25), 20, 0.0, 3)
    est = estimate_mount(R, t)
    assert est.pitch_deg == pytest.approx(7.5, abs=1e-9)
    assert est.roll_deg == pytest.approx(-1.25, abs=1e-9)
    assert est.sigma_pitch_deg < 1e-6


def test_a_wrong_mount_is_told_apart():
    """The estimate of a 6 deg mount is not that of a level camera (the test can fail)."""
    R, t = pairs(Mount(6.0), 40, 0.1, 4)
    est = estimate_mount(R, t)
    assert abs(est.pitch_deg) > 5.0


def test_too_little_or_bad_motion_is_refused():
    R, t = pairs(Mount(6.0), 10, 0.0, 5)
    with pytest.raises(InvalidParameterError, match="at least 3"):
        estimate_mount(R[:2], t[:2])
    with pytest.raises(InvalidParameterError, match="same N"):
        estimate_mount(R, t[:5])
    bad = t.copy()
    bad[0, 0] = np.nan
    with pytest.raises(InvalidParameterError, match="finite"):
        estimate_mount(R, bad)
    straight = np.broadcast_to(np.eye(3), (5, 3, 3))
    with pytest.raises(InvalidParameterError, match="does not fix the floor's normal"):
        estimate_mount(straight, np.tile([0.0, 0.1, 1.0], (5, 1)))
