"""``epihome pose``: the relative pose of two real images through the essential matrix."""

from __future__ import annotations

import json
import math
from typing import Any

import click
import numpy as np
from scipy.spatial.transform import Rotation

from epihome.cli.app import app, fail
from epihome.errors import EpihomeError
from epihome.estimation import decompose_essential, make_estimator
from epihome.io import to_jsonable
from epihome.perception.camera import PinholeCamera
from epihome.perception.features import DEFAULT_MAX_FEATURES, METHODS, Matches, detect_and_match
from epihome.perception.features import load_gray as _load_gray

#: Fewest matches worth handing to the estimator (the minimal sample of the 8-point solver).
MIN_MATCHES = 8


def _one_line(exc: Exception) -> str:
    return " ".join(str(exc).split())


def axis_angle(R: np.ndarray) -> tuple[float, np.ndarray | None]:
    """``(angle_deg, unit_axis)`` of a rotation matrix; the axis is None for a zero angle."""
    rotvec = Rotation.from_matrix(R).as_rotvec()
    angle = float(np.linalg.norm(rotvec))
    if angle < 1e-12:
        return 0.0, None
    return math.degrees(angle), rotvec / angle


def relative_pose(matches: Matches, camera: PinholeCamera, threshold_px: float) -> dict[str, Any]:
    """Relative pose of the two views of ``matches`` (pixels, origin at the top-left corner).

    Normalizes with ``camera.K^-1``, fits ``E`` with the robust general 8-point solver (Sampson
    threshold ``threshold_px / fx``, seed 0) and decomposes it by cheirality on the inliers.
    Returns ``R``, ``t`` (unit, ``X2 = R X1 + t``), the axis-angle of ``R``, the unit direction
    ``-R^T t`` of camera 2's centre in camera 1's frame and the counts.

    Raises:
        EpihomeError: too few points, degenerate input or no consensus (from the estimator or
            the decomposition).
    """
    x1 = camera.normalize(matches.uv1)
    x2 = camera.normalize(matches.uv2)
    estimator = make_estimator("8point", threshold=threshold_px / camera.fx, seed=0)
    estimate = estimator(x1, x2)
    inl = np.asarray(estimate.inliers, dtype=bool)
    R, t, in_front = decompose_essential(estimate.E, x1[inl], x2[inl])
    t = t / np.linalg.norm(t)
    center = -R.T @ t
    center = center / np.linalg.norm(center)
    angle, axis = axis_angle(R)
    n_inl = int(inl.sum())
    return {
        "rotation_deg": angle,
        "rotation_axis": axis,
        "translation_direction": t,
        "camera2_center_direction": center,
        "camera2_rotation_axis": None if axis is None else -axis,
        "R": R,
        "matches": len(matches),
        "inliers": n_inl,
        "in_front": int(np.count_nonzero(in_front)),
        "keypoints1": matches.n_keypoints1,
        "keypoints2": matches.n_keypoints2,
        "features": matches.method,
        "threshold_px": float(threshold_px),
        "estimator": estimate.method,
        "warnings": list(estimate.warnings),
    }


def _vec(v: np.ndarray | None) -> str:
    if v is None:
        return "undefined (no rotation)"
    return "[" + ", ".join(f"{c:+.4f}" for c in v) + "]"


@app.command()
@click.argument("image1")
@click.argument("image2")
@click.option("--fx", type=float, required=True, help="Focal length along u (px).")
@click.option("--fy", type=float, required=True, help="Focal length along v (px).")
@click.option("--cx", type=float, required=True, help="Principal point u (px, from the left).")
@click.option("--cy", type=float, required=True, help="Principal point v (px, from the top).")
@click.option(
    "--features",
    type=click.Choice(METHODS),
    default="sift",
    show_default=True,
    help="Keypoint detector and descriptor.",
)
@click.option("--ratio", type=float, default=0.75, show_default=True, help="Lowe's ratio.")
@click.option(
    "--threshold-px",
    type=float,
    default=1.0,
    show_default=True,
    help="Inlier threshold on the Sampson distance (px; divided by fx).",
)
@click.option(
    "--max-features",
    type=int,
    default=DEFAULT_MAX_FEATURES,
    show_default=True,
    help="Most keypoints per image.",
)
@click.option("--json", "as_json", is_flag=True, help="Print JSON instead of text.")
def pose(
    image1: str,
    image2: str,
    fx: float,
    fy: float,
    cx: float,
    cy: float,
    features: str,
    ratio: float,
    threshold_px: float,
    max_features: int,
    as_json: bool,
) -> None:
    """Relative pose (rotation, translation direction) between two images of one camera.

    Pixel coordinates are OpenCV's: origin at the centre of the top-left pixel, u right, v
    down, so (cx, cy) is the principal point measured from the top-left corner (as in an
    OpenCV calibration). Camera axes: x right, y down, z along the optical axis.

    The pose is (R, t) with X2 = R X1 + t, X1 and X2 the coordinates of a scene point in
    camera 1 and camera 2. t is a unit vector (the scale is unobservable): the direction of
    camera 1's centre seen from camera 2, in camera 2's axes. "Where did the camera move" is
    the other direction printed, -R^T t: camera 2's centre seen from camera 1, in camera 1's
    axes. The rotation printed is that of R (camera-1 to camera-2 coordinates); camera 2's
    axes are turned by the same angle about the opposite axis.

    Features are matched with Lowe's ratio test both ways and a mutual check; E is fitted by
    the robust general 8-point solver and decomposed by cheirality on its inliers. A pure
    rotation (no translation) has no well-defined E.

    JSON keys: rotation_deg, rotation_axis (null for no rotation), translation_direction (t),
    camera2_center_direction (-R^T t), camera2_rotation_axis, R, matches, inliers, in_front,
    keypoints1, keypoints2, features, threshold_px, estimator, warnings.
    """
    if not 0.0 < ratio <= 1.0:
        fail(f"--ratio {ratio:g}: must be in (0, 1]")
    if not (math.isfinite(threshold_px) and threshold_px > 0.0):
        fail(f"--threshold-px {threshold_px:g}: must be a finite positive number of pixels")
    if max_features < 1:
        fail(f"--max-features {max_features}: must be >= 1")
    try:
        img1 = _load_gray(image1)
        img2 = _load_gray(image2)
    except EpihomeError as exc:
        fail(_one_line(exc))
    if img1.shape != img2.shape:
        fail(
            f"images have different sizes ({img1.shape[1]}x{img1.shape[0]} and "
            f"{img2.shape[1]}x{img2.shape[0]} px): one K cannot describe both"
        )
    try:
        camera = PinholeCamera.from_intrinsics(
            fx, fy, cx, cy, img1.shape[1], img1.shape[0], origin_px=(0.0, 0.0)
        )
    except EpihomeError as exc:
        fail(f"invalid intrinsics: {_one_line(exc)}")

    matches = detect_and_match(img1, img2, method=features, ratio=ratio, max_features=max_features)
    if len(matches) < MIN_MATCHES:
        hint = "--features sift or a larger --ratio" if features == "orb" else "a larger --ratio"
        fail(
            f"too few matches: {len(matches)} ({features}, keypoints {matches.n_keypoints1} and "
            f"{matches.n_keypoints2}), need at least {MIN_MATCHES}; are the images of the "
            f"same textured scene? try {hint}"
        )
    try:
        result = relative_pose(matches, camera, threshold_px)
    except EpihomeError as exc:
        fail(f"pose estimation failed from {len(matches)} matches: {_one_line(exc)}")

    if as_json:
        click.echo(json.dumps(to_jsonable(result), indent=2))
        return
    n, k = result["matches"], result["inliers"]
    click.echo(
        f"matches: {n} ({features}; keypoints {result['keypoints1']} and "
        f"{result['keypoints2']}), inliers: {k} ({100.0 * k / n:.1f}%), "
        f"in front of both cameras: {result['in_front']}"
    )
    click.echo(
        f"rotation R (X2 = R X1 + t): {result['rotation_deg']:.3f} deg about "
        f"{_vec(result['rotation_axis'])}"
    )
    click.echo(f"translation direction t (camera 2 axes): {_vec(result['translation_direction'])}")
    click.echo(
        "camera 2 centre seen from camera 1, -R^T t (camera 1 axes): "
        f"{_vec(result['camera2_center_direction'])}"
    )
    for note in result["warnings"]:
        click.echo(f"note: {note}")
