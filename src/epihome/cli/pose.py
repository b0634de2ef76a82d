"""``epihome pose``: the relative pose of two real images through the essential matrix."""

from __future__ import annotations

import json
import math
from typing import Any

import click
import numpy as np
from scipy.spatial.transform import Rotation

from epihome.cli.app import FiniteFloat, app, fail, mount_of, mount_options
from epihome.errors import EpihomeError
from epihome.estimation import (
    check_parallax,
    check_plane,
    decompose_essential,
    make_estimator,
    relative_pose_error,
    rotation_angle_deg,
)
from epihome.io import to_jsonable
from epihome.perception.camera import PinholeCamera
from epihome.perception.features import (
    AUTO_MIN_MATCHES,
    DEFAULT_MAX_FEATURES,
    MATCHINGS,
    METHODS,
    Matches,
    detect_and_match,
)
from epihome.perception.features import load_gray as _load_gray

#: Fewest matches worth handing to the estimator (the five-point solver's local optimization
#: refits with the 8-point least squares).
MIN_MATCHES = 8
#: Most keypoints per image: brute-force matching compares every pair, and 100,000 keypoints
#: per image are already 10^10 descriptor distances (minutes); a 24 MP photograph gives fewer.
MAX_FEATURES = 100_000
#: Warn below this fraction of the matches as inliers (mostly wrong matches: a shaky pose).
MIN_INLIER_RATIO = 0.30
#: Warn below this fraction of the inliers triangulated in front of both cameras.
MIN_IN_FRONT_RATIO = 0.90
#: Warn when the median derotated parallax is below this many thresholds (with a baseline):
#: the translation direction's error grows as noise / parallax.
LOW_PARALLAX = 3.0
#: Prefix of the warning for the same view or a pure rotation (then t is undefined).
NO_BASELINE = "no baseline: the same view, or a pure rotation"


def _one_line(exc: Exception) -> str:
    return " ".join(str(exc).split())


def axis_angle(R: np.ndarray) -> tuple[float, np.ndarray | None]:
    """``(angle_deg, unit_axis)`` of a rotation matrix; the axis is None for a zero angle."""
    rotvec = Rotation.from_matrix(R).as_rotvec()
    angle = float(np.linalg.norm(rotvec))
    if angle < 1e-12:
        return 0.0, None
    return math.degrees(angle), rotvec / angle


def principal_point_warning(camera: PinholeCamera) -> str | None:
    """A warning when ``(cx, cy)`` lies outside the image (OpenCV pixels: the image spans
    ``[-0.5, W - 0.5] x [-0.5, H - 0.5]``), else None. Real lenses put it near the centre; far
    outside usually means centred coordinates or another image size's calibration."""
    W, H = camera.width, camera.height
    if -0.5 <= camera.cx <= W - 0.5 and -0.5 <= camera.cy <= H - 0.5:
        return None
    return (
        f"principal point (cx, cy) = ({camera.cx:g}, {camera.cy:g}) px is outside the "
        f"{W:g} x {H:g} image: the pose is computed with it, but check --cx/--cy (pixels "
        f"from the top-left corner; the image centre is ({(W - 1) / 2:g}, {(H - 1) / 2:g}))"
    )


def relative_pose(matches: Matches, camera: PinholeCamera, threshold_px: float) -> dict[str, Any]:
    """Relative pose of the two views of ``matches`` (pixels, origin at the top-left corner).

    Normalizes with ``camera.K^-1`` and fits ``E`` with the robust general five-point solver
    (LO-MSAC, then Levenberg-Marquardt on the essential manifold; Sampson threshold ``tau =
    threshold_px / fx``, seed 0), next to a robust pure rotation
    :func:`~epihome.estimation.parallax.check_parallax` (seed 0), which decides by GRIC
    whether the matches show a baseline at all.

    - With a baseline: ``E`` is decomposed by cheirality on its inliers. Returns ``R``, ``t``
      (unit, ``X2 = R X1 + t``), the axis-angle of ``R``, the unit direction ``-R^T t`` of
      camera 2's centre in camera 1's frame and the counts.
    - Without (the same view, or a camera turning about its centre; ``no_baseline`` True,
      also when ``E`` cannot be fitted because every match is identical): ``R`` is the
      rotation model's, ``inliers`` its inliers, ``translation_direction``,
      ``camera2_center_direction`` and ``in_front`` are None, and ``warnings`` starts with
      :data:`NO_BASELINE`.

    ``warnings`` also flags little parallax (median below :data:`LOW_PARALLAX` thresholds),
    a principal point outside the image, fewer than :data:`MIN_INLIER_RATIO` of the matches
    as inliers, fewer than :data:`MIN_IN_FRONT_RATIO` of the inliers in front of both cameras,
    and keeps the estimator's own warnings.

    Raises:
        EpihomeError: too few points, degenerate input or no consensus, with a baseline (from
            the estimator or the decomposition).
    """
    x1 = camera.normalize(matches.uv1)
    x2 = camera.normalize(matches.uv2)
    tau = threshold_px / camera.fx
    failure: EpihomeError | None = None
    try:
        estimate = make_estimator("5point", threshold=tau, seed=0)(x1, x2)
    except EpihomeError as exc:
        estimate, failure = None, exc
    check = check_parallax(x1, x2, tau, seed=0, essential=estimate or failure)
    if failure is not None and not check.no_baseline:
        raise failure

    n = len(matches)
    px = check.parallax * camera.fx
    warnings: list[str] = []
    if check.no_baseline:
        warnings.append(f"{NO_BASELINE}: t is undefined; {check.reason}")
    elif check.parallax < LOW_PARALLAX * tau:
        warnings.append(
            f"little parallax: median derotated bearing change {check.parallax:.3g} rad "
            f"({px:.2f} px), {check.parallax / tau:.2f} x the threshold (< {LOW_PARALLAX:g}): "
            "the translation direction is poorly determined; move the camera further between "
            "the views"
        )
    pp = principal_point_warning(camera)
    if pp is not None:
        warnings.append(pp)

    plane = None
    if check.no_baseline:
        R = np.array(check.R)
        t = center = None
        n_inl = check.n_rotation_inliers
        in_front = None
        method = "rotation"
    else:
        assert estimate is not None
        inl = np.asarray(estimate.inliers, dtype=bool)
        R, t, front = decompose_essential(estimate.E, x1[inl], x2[inl])
        t = t / np.linalg.norm(t)
        center = -R.T @ t
        center = center / np.linalg.norm(center)
        n_inl = int(inl.sum())
        in_front = int(np.count_nonzero(front))
        method = estimate.method
        plane = check_plane(x1, x2, tau, essential=estimate, seed=0)
        if plane.dominant_plane:
            # a dominant plane conditions E poorly: say so, and give the homography's motions
            alts = []
            for Rc, tc in plane.candidates:
                rot_c, tra_c = relative_pose_error(Rc, tc, R, t)
                alts.append(f"{rotation_angle_deg(Rc):.2f} deg, t {_vec(tc)} ({rot_c:.2f} / "
                            f"{tra_c:.2f} deg from E's)")  # fmt: skip
            warnings.append(
                f"dominant plane: {plane.reason}"
                + (f"; the homography's motions: {'; '.join(alts)}" if alts else "")
            )
        if in_front < MIN_IN_FRONT_RATIO * n_inl:
            warnings.append(
                f"only {in_front} of the {n_inl} inliers ({100.0 * in_front / n_inl:.0f} %, "
                f"< {100 * MIN_IN_FRONT_RATIO:.0f} %) triangulate in front of both cameras: "
                "the pose may be wrong (wrong matches, wrong intrinsics or too little parallax)"
            )
    if n_inl < MIN_INLIER_RATIO * n:
        warnings.append(
            f"only {n_inl} of the {n} matches ({100.0 * n_inl / n:.0f} %, "
            f"< {100 * MIN_INLIER_RATIO:.0f} %) are inliers: mostly wrong matches or a moving "
            "scene; try --features sift, a smaller --ratio, or images with more overlap"
        )
    if estimate is not None:
        warnings.extend(estimate.warnings)
    angle, axis = axis_angle(R)
    return {
        "rotation_deg": angle,
        "rotation_axis": axis,
        "translation_direction": t,
        "camera2_center_direction": center,
        "camera2_rotation_axis": None if axis is None else -axis,
        "R": R,
        "no_baseline": bool(check.no_baseline),
        "parallax_rad": check.parallax,
        "matches": n,
        "inliers": n_inl,
        "in_front": in_front,
        "keypoints1": matches.n_keypoints1,
        "keypoints2": matches.n_keypoints2,
        "features": matches.method,
        "matching": matches.matching,
        "threshold_px": float(threshold_px),
        "estimator": method,
        "dominant_plane": None if plane is None else bool(plane.dominant_plane),
        "plane_fraction": None if plane is None else float(plane.plane_fraction),
        "homography_motions": None if plane is None or not plane.dominant_plane else [
            {"R": Rc, "translation_direction": tc} for Rc, tc in plane.candidates
        ],
        "warnings": warnings,
    }  # fmt: skip


def _vec(v: np.ndarray | None, undefined: str = "undefined (no rotation)") -> str:
    if v is None:
        return undefined
    return "[" + ", ".join(f"{c:+.4f}" for c in v) + "]"


@app.command()
@click.argument("image1")
@click.argument("image2")
@click.option("--fx", type=FiniteFloat(min=0, min_open=True, example="525"), required=True,
              help="Focal length along u (px).")  # fmt: skip
@click.option("--fy", type=FiniteFloat(min=0, min_open=True, example="525"), required=True,
              help="Focal length along v (px).")  # fmt: skip
@click.option("--cx", type=FiniteFloat(example="319.5"), required=True,
              help="Principal point u (px, from the left).")  # fmt: skip
@click.option("--cy", type=FiniteFloat(example="239.5"), required=True,
              help="Principal point v (px, from the top).")  # fmt: skip
@mount_options()
@click.option(
    "--features",
    type=click.Choice(METHODS),
    default="sift",
    show_default=True,
    help="Keypoint detector and descriptor.",
)
@click.option("--ratio", type=FiniteFloat(min=0, max=1, min_open=True, example="0.75"),
              default=0.75, show_default=True, help="Lowe's ratio.")  # fmt: skip
@click.option(
    "--matching",
    type=click.Choice([*MATCHINGS, "auto"]),
    default="auto",
    show_default=True,
    help="Ratio test both ways with a cross check (two-way), forward with a cross check "
    f"(mutual) or forward only (one-way); auto: two-way, looser below {AUTO_MIN_MATCHES} "
    "matches.",
)
@click.option(
    "--threshold-px",
    type=FiniteFloat(min=0, min_open=True, example="1"),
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
    camera_pitch_deg: float,
    camera_roll_deg: float,
    features: str,
    ratio: float,
    matching: str,
    threshold_px: float,
    max_features: int,
    as_json: bool,
) -> None:
    """Relative pose (rotation, translation direction) between two images of one camera.

    Pixel coordinates are OpenCV's: origin at the centre of the top-left pixel, u right, v
    down, so (cx, cy) is the principal point measured from the top-left corner (as in an
    OpenCV calibration). Camera axes: x right, y down, z along the optical axis; with
    --camera-pitch-deg / --camera-roll-deg (the camera's mount on a robot) the rays are
    derotated first, and R, t are in the robot's level frame instead (x right, y down along
    the plane's normal, z the robot's forward axis).

    The pose is (R, t) with X2 = R X1 + t, X1 and X2 the coordinates of a scene point in
    camera 1 and camera 2. t is a unit vector (the scale is unobservable): the direction of
    camera 1's centre seen from camera 2, in camera 2's axes. "Where did the camera move" is
    the other direction printed, -R^T t: camera 2's centre seen from camera 1, in camera 1's
    axes. The rotation printed is that of R (camera-1 to camera-2 coordinates); camera 2's
    axes are turned by the same angle about the opposite axis.

    Features are matched with Lowe's ratio test both ways and a mutual check (--matching: or
    looser, by default only when fewer than 30 such matches survive; the output says which);
    E is fitted by the robust general five-point solver (then refined on the essential
    manifold) and decomposed by cheirality on its inliers.

    No baseline. The same image twice, or a camera turning about its centre, has no
    translation to measure (and no unique E). A robust pure rotation x2 ~ R x1 is fitted next
    to E, and when it explains the matches as well (Torr's GRIC, noise taken as half the
    threshold) the answer is that rotation with the translation undefined: "undefined" in
    the text, null in JSON (translation_direction, camera2_center_direction, in_front), a
    warning "no baseline: the same view, or a pure rotation" with the numbers, exit code 0.

    Warnings (JSON list "warnings"; lines "warning: ..." in the text): no baseline, little
    parallax (median below 3 thresholds), fewer than 30 % of the matches as inliers, fewer
    than 90 % of the inliers in front of both cameras, and the estimator's own. Intrinsics no
    camera has (a principal point outside the image, a focal length far from the image's
    size, see ``PinholeCamera.check_plausible``) are refused.

    JSON keys: rotation_deg, rotation_axis (null for no rotation), translation_direction (t),
    camera2_center_direction (-R^T t), camera2_rotation_axis, R, no_baseline, parallax_rad
    (median derotated bearing change), matches, inliers, in_front, keypoints1, keypoints2,
    features, threshold_px, estimator ("rotation" without a baseline), warnings.
    """
    if not 1 <= max_features <= MAX_FEATURES:
        fail(
            f"--max-features {max_features}: must be from 1 to {MAX_FEATURES:,} (brute-force "
            f"matching compares every pair: {MAX_FEATURES:,} keypoints per image are already "
            "10^10 descriptor distances)"
        )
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
            fx,
            fy,
            cx,
            cy,
            img1.shape[1],
            img1.shape[0],
            origin_px=(0.0, 0.0),
            mount=mount_of(camera_pitch_deg, camera_roll_deg),
        ).check_plausible()
    except EpihomeError as exc:
        fail(f"invalid intrinsics: {_one_line(exc)}")

    matches = detect_and_match(
        img1, img2, method=features, ratio=ratio, max_features=max_features, matching=matching
    )
    if len(matches) < MIN_MATCHES:
        hint = "--features sift or a larger --ratio" if features == "orb" else "a larger --ratio"
        fail(
            f"too few matches: {len(matches)} ({features}, {matches.matching} matching, keypoints "
            f"{matches.n_keypoints1} and "
            f"{matches.n_keypoints2}), need at least {MIN_MATCHES}; are the images of the "
            f"same textured scene? try {hint}"
        )
    try:
        result = relative_pose(matches, camera, threshold_px)
    except EpihomeError as exc:
        pp = principal_point_warning(camera)
        fail(
            f"pose estimation failed from {len(matches)} matches: {_one_line(exc)}"
            + ("" if pp is None else f"; note: {pp}")
        )

    if as_json:
        click.echo(json.dumps(to_jsonable(result), indent=2))
        return
    n, k = result["matches"], result["inliers"]
    front = result["in_front"]
    click.echo(
        f"matches: {n} ({features}, {result['matching']} matching; keypoints "
        f"{result['keypoints1']} and {result['keypoints2']}), inliers: {k} ({100.0 * k / n:.1f}%), "
        f"in front of both cameras: {'undefined (no baseline)' if front is None else front}"
    )
    click.echo(
        f"rotation R (X2 = R X1 + t): {result['rotation_deg']:.3f} deg about "
        f"{_vec(result['rotation_axis'])}"
    )
    undefined = "undefined (no baseline)"
    click.echo(
        "translation direction t (camera 2 axes): "
        f"{_vec(result['translation_direction'], undefined)}"
    )
    click.echo(
        "camera 2 centre seen from camera 1, -R^T t (camera 1 axes): "
        f"{_vec(result['camera2_center_direction'], undefined)}"
    )
    for note in result["warnings"]:
        click.echo(f"warning: {note}")
