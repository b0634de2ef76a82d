"""Feature detection and matching between two real images (OpenCV SIFT or ORB).

Pixel coordinates are OpenCV's: origin at the *centre of the top-left pixel*, ``u`` to the
right, ``v`` down. They are therefore not the method's centred coordinates of
:class:`~epihome.perception.camera.PinholeCamera` (whose default image is centred on the
principal point): build the camera with ``origin_px=(0, 0)`` and a principal point in these
corner-origin pixels before normalizing.

Matching is brute force with the two nearest neighbours of every descriptor in both directions.
SIFT (L2): both directions are read off one squared-distance matrix from a matrix product
(``cv2.gemm``), the same matches as ``cv2.BFMatcher.knnMatch(k=2)`` both ways in about a
fifth of the time (18 against 113 ms for 1661 x 1722 features). ORB (Hamming):
``cv2.BFMatcher``, whose popcount is faster than a product of unpacked bits. A match
``i -> j`` (``j`` the nearest neighbour of ``i``) is kept, by the ``matching`` strategy:

- ``"one-way"``: Lowe's ratio test passes forward, ``d1(i) < ratio * d2(i)`` (nearest and
  second-nearest distance of descriptor ``i`` of image 1 among those of image 2);
- ``"mutual"``: and ``i`` is the nearest neighbour of ``j`` (cross check);
- ``"two-way"`` (default, the strictest): and the ratio test also passes backward for ``j``.

``"auto"`` takes two-way and falls back to mutual, then to one-way, while fewer than
``min_matches`` survive (wide baselines: the two-way test kept 2-29 matches of indoor pairs
where the one-way test kept 13-200); :attr:`Matches.matching` says which was used.
"""

from __future__ import annotations

from dataclasses import dataclass
from pathlib import Path
from typing import Literal

import cv2
import numpy as np
from numpy.typing import NDArray

from epihome.errors import InvalidParameterError

FloatArray = NDArray[np.float64]
FeatureMethod = Literal["sift", "orb"]

#: Feature methods understood by :func:`detect_and_match`.
METHODS: tuple[str, ...] = ("sift", "orb")
#: Default cap on the keypoints detected per image.
DEFAULT_MAX_FEATURES = 4000


@dataclass(frozen=True, eq=False)
class Matches:
    """Putative correspondences between two images.

    Attributes:
        uv1, uv2: ``(N, 2)`` float pixel coordinates (OpenCV convention: origin at the centre
            of the top-left pixel, ``v`` down) of the matched keypoints; row ``k`` of ``uv1``
            matches row ``k`` of ``uv2``.
        n_keypoints1, n_keypoints2: keypoints detected in each image.
        method: ``"sift"`` or ``"orb"``.
        matching: the matching strategy used (``"two-way"``, ``"mutual"`` or ``"one-way"``).
    """

    uv1: FloatArray
    uv2: FloatArray
    n_keypoints1: int
    n_keypoints2: int
    method: str
    matching: str = "two-way"  # the strategy whose matches these are (module docstring)

    def __len__(self) -> int:
        return int(self.uv1.shape[0])


def load_gray(path: str | Path) -> NDArray[np.uint8]:
    """Read an image file as an 8-bit grayscale ``(H, W)`` array.

    Raises:
        InvalidParameterError: the file is missing, cannot be read, or is not an image OpenCV
            can decode; the one-line message names the file.
    """
    p = Path(path)
    if not p.exists():
        raise InvalidParameterError(f"image file not found: {str(p)!r}")
    try:
        data = p.read_bytes()
    except OSError as exc:
        reason = exc.strerror or type(exc).__name__
        raise InvalidParameterError(f"cannot read image file {str(p)!r}: {reason}") from None
    if not data:
        raise InvalidParameterError(f"cannot read image file {str(p)!r}: the file is empty")
    try:
        img = cv2.imdecode(np.frombuffer(data, dtype=np.uint8), cv2.IMREAD_GRAYSCALE)
    except cv2.error:
        img = None
    if img is None or img.size == 0:
        raise InvalidParameterError(
            f"cannot read image file {str(p)!r}: not an image format OpenCV can decode"
        )
    return img


def _as_gray_u8(img: NDArray, name: str) -> NDArray[np.uint8]:
    a = np.asarray(img)
    if a.dtype != np.uint8:
        raise InvalidParameterError(
            f"{name} must be an 8-bit image (dtype uint8), got dtype {a.dtype}; convert it "
            "first, e.g. np.clip(img * 255, 0, 255).astype(np.uint8)"
        )
    if a.ndim == 3 and a.shape[2] == 1:
        a = a[:, :, 0]
    elif a.ndim == 3 and a.shape[2] in (3, 4):
        code = cv2.COLOR_BGR2GRAY if a.shape[2] == 3 else cv2.COLOR_BGRA2GRAY
        a = cv2.cvtColor(a, code)
    if a.ndim != 2 or min(a.shape) == 0:
        raise InvalidParameterError(
            f"{name} must be a non-empty (H, W) grayscale or (H, W, 3|4) BGR(A) image, got shape "
            f"{np.shape(img)}"
        )
    return np.ascontiguousarray(a)


#: Most distance-matrix entries computed at once (float32): bounds the matcher's memory
#: (64 MB) for any number of features; 4000 x 4000 descriptors fit in one block.
_BLOCK_ENTRIES = 16_000_000


def _knn_ratio(
    matcher: cv2.DescriptorMatcher, query: NDArray, train: NDArray, ratio: float
) -> tuple[NDArray[np.intp], NDArray[np.bool_]]:
    """Nearest neighbour in ``train`` of every ``query`` descriptor and its ratio-test mask
    (OpenCV's matcher; used for binary descriptors, whose popcount beats a float product)."""
    knn = matcher.knnMatch(query, train, k=2)
    # The DMatch objects are the only way out of knnMatch: one pass turns them into arrays.
    rows = np.array(
        [
            (m[0].trainIdx, m[0].distance, m[1].distance) if len(m) == 2 else (-1, np.inf, np.inf)
            for m in knn
        ],
        dtype=float,
    ).reshape(-1, 3)
    nearest = rows[:, 0].astype(np.intp)
    ok = (nearest >= 0) & (rows[:, 1] < ratio * rows[:, 2])
    return nearest, ok


def _products(q: NDArray[np.float32], t: NDArray[np.float32]) -> NDArray[np.float32]:
    """``q t^T`` (float32) by ``cv2.gemm``: on OpenCV's threads, which the SIFT detection
    uses too, rather than BLAS's, whose workers spin after a call and take the cores from
    the next detection (:mod:`epihome.threads`). 3000 x 3000 SIFT descriptors on 2 cores:
    25 ms, against 25 ms for NumPy on two BLAS threads and 38 ms on one."""
    return cv2.gemm(q, t, 1.0, None, 0.0, flags=cv2.GEMM_2_T)


def _nearest_two(
    q: NDArray[np.float32], t: NDArray[np.float32]
) -> tuple[NDArray[np.intp], NDArray, NDArray, NDArray[np.intp], NDArray, NDArray]:
    """Brute-force two nearest neighbours in both directions, from one squared-distance
    matrix ``|q|^2 + |t|^2 - 2 q t^T`` (BLAS; computed in row blocks of bounded size).

    Returns ``(fwd, d1, d2)`` for every row of ``q`` (index in ``t`` of its nearest neighbour,
    nearest and second-nearest squared distance) and ``(bwd, e1, e2)`` for every row of ``t``.
    """
    nq, nt = len(q), len(t)
    qq = np.einsum("ij,ij->i", q, q)
    tt = np.einsum("ij,ij->i", t, t)
    fwd = np.empty(nq, dtype=np.intp)
    d1, d2 = np.empty(nq, dtype=np.float32), np.empty(nq, dtype=np.float32)
    bwd = np.zeros(nt, dtype=np.intp)
    e1 = np.full(nt, np.inf, dtype=np.float32)
    e2 = np.full(nt, np.inf, dtype=np.float32)
    cols = np.arange(nt)
    step = max(1, _BLOCK_ENTRIES // max(nt, 1))
    for r0 in range(0, nq, step):  # one block for the usual sizes; bounds memory otherwise
        D = _products(q[r0 : r0 + step], t)
        D *= -2.0
        D += qq[r0 : r0 + step, None]
        D += tt[None, :]
        np.maximum(D, 0.0, out=D)  # rounding can leave tiny negatives
        rows = np.arange(len(D))
        # rows: nearest, then mask it out for the second
        j = D.argmin(axis=1)
        fwd[r0 : r0 + step], d1[r0 : r0 + step] = j, D[rows, j]
        # columns of this block: nearest and second, merged with the blocks before
        i = D.argmin(axis=0)
        m1 = D[i, cols]
        D[rows, j] = np.inf
        d2[r0 : r0 + step] = D.min(axis=1)
        D[rows, j] = d1[r0 : r0 + step]
        D[i, cols] = np.inf
        m2 = D.min(axis=0) if len(D) > 1 else np.full(nt, np.inf, dtype=np.float32)
        better = m1 < e1
        e2 = np.where(better, np.minimum(e1, m2), np.minimum(e2, m1))
        bwd = np.where(better, i + r0, bwd)
        e1 = np.where(better, m1, e1)
    return fwd, d1, d2, bwd, e1, e2


def _nearest_two_forward(
    q: NDArray[np.float32], t: NDArray[np.float32]
) -> tuple[NDArray[np.intp], NDArray, NDArray]:
    """:func:`_nearest_two`'s forward half only, ``(fwd, d1, d2)``: the row reductions of
    the distance matrix, without its column passes (the slow ones on a C-ordered block)."""
    nq, nt = len(q), len(t)
    qq = np.einsum("ij,ij->i", q, q)
    tt = np.einsum("ij,ij->i", t, t)
    fwd = np.empty(nq, dtype=np.intp)
    d1, d2 = np.empty(nq, dtype=np.float32), np.full(nq, np.inf, dtype=np.float32)
    step = max(1, _BLOCK_ENTRIES // max(nt, 1))
    for r0 in range(0, nq, step):
        D = _products(q[r0 : r0 + step], t)
        D *= -2.0
        D += tt[None, :]  # |q|^2 is constant along a row: added to the two minima only
        rows = np.arange(len(D))
        j = D.argmin(axis=1)
        m1 = D[rows, j]
        if nt > 1:
            D[rows, j] = np.inf
            d2[r0 : r0 + step] = np.maximum(D.min(axis=1) + qq[r0 : r0 + step], 0.0)
        fwd[r0 : r0 + step] = j
        d1[r0 : r0 + step] = np.maximum(m1 + qq[r0 : r0 + step], 0.0)
    return fwd, d1, d2


@dataclass(frozen=True, eq=False)
class Features:
    """Keypoints of one image: ``uv`` ``(N, 2)`` OpenCV pixels and their descriptors ``(N, D)``
    (float32 for SIFT, uint8 for ORB)."""

    uv: FloatArray
    descriptors: NDArray
    method: str

    def __len__(self) -> int:
        return int(self.uv.shape[0])

    def subset(self, idx: NDArray) -> Features:
        """The keypoints at ``idx``."""
        return Features(self.uv[idx], self.descriptors[idx], self.method)


def _check_method(method: str) -> None:
    if method not in METHODS:
        raise InvalidParameterError(
            f"unknown feature method {method!r}; choose one of {', '.join(METHODS)}"
        )


def _check_max_features(max_features: int) -> None:
    if isinstance(max_features, bool) or not isinstance(max_features, (int, np.integer)):
        raise InvalidParameterError(f"max_features must be an integer, got {max_features!r}")
    if max_features < 1:
        raise InvalidParameterError(f"max_features must be >= 1, got {max_features}")


def detect_features(
    img: NDArray,
    method: FeatureMethod = "sift",
    max_features: int = DEFAULT_MAX_FEATURES,
    mask: NDArray | None = None,
) -> Features:
    """Keypoints and descriptors of one image (``mask``: uint8, non-zero where to detect).

    SIFT is ``cv2.SIFT_create`` (L2 distance), ORB ``cv2.ORB_create`` (Hamming). An image
    without keypoints gives zero features, not an error.
    """
    _check_method(method)
    _check_max_features(max_features)
    g = _as_gray_u8(img, "img")
    if mask is not None and np.shape(mask) != g.shape:
        raise InvalidParameterError(
            f"mask must have the image's shape {g.shape}, got {np.shape(mask)}"
        )
    if method == "sift":
        detector = cv2.SIFT_create(nfeatures=int(max_features))
        dim, dtype = 128, np.float32
    else:
        detector = cv2.ORB_create(nfeatures=int(max_features))
        dim, dtype = 32, np.uint8
    kp, desc = detector.detectAndCompute(g, None if mask is None else mask.astype(np.uint8))
    if desc is None or not kp:
        return Features(np.empty((0, 2)), np.empty((0, dim), dtype=dtype), method)
    uv = cv2.KeyPoint_convert(kp).astype(float).reshape(-1, 2)
    return Features(uv, desc, method)


#: Matching strategies, strictest first (module docstring); ``"auto"`` falls back along it.
MATCHINGS: tuple[str, ...] = ("two-way", "mutual", "one-way")
#: ``"auto"`` matching falls back to a looser strategy below this many matches.
AUTO_MIN_MATCHES = 30


def _check_matching(matching: str) -> None:
    if matching not in (*MATCHINGS, "auto"):
        raise InvalidParameterError(
            f"unknown matching {matching!r}; choose one of {', '.join(MATCHINGS)} or auto "
            "(two-way, falling back to mutual and one-way when few matches survive)"
        )


def match_features(
    f1: Features, f2: Features, ratio: float = 0.75, mutual: bool = True,
    matching: str | None = None, min_matches: int = AUTO_MIN_MATCHES,
) -> tuple[NDArray[np.intp], NDArray[np.intp]]:  # fmt: skip
    """Indices ``(i1, i2)`` of matched keypoints (see the module docstring).

    ``matching``: ``"two-way"``, ``"mutual"``, ``"one-way"`` or ``"auto"``; None keeps the
    older switch: ``mutual=True`` is two-way, ``False`` one-way. :func:`match_features_with`
    also says which strategy ``"auto"`` used."""
    i1, i2, _ = match_features_with(f1, f2, ratio, mutual, matching, min_matches)
    return i1, i2


def match_features_with(
    f1: Features, f2: Features, ratio: float = 0.75, mutual: bool = True,
    matching: str | None = None, min_matches: int = AUTO_MIN_MATCHES,
) -> tuple[NDArray[np.intp], NDArray[np.intp], str]:  # fmt: skip
    """:func:`match_features` and the strategy used: ``(i1, i2, matching)``."""
    if matching is None:
        matching = "two-way" if mutual else "one-way"
    _check_matching(matching)
    r = float(ratio)
    if not 0.0 < r <= 1.0:
        raise InvalidParameterError(f"ratio must be in (0, 1], got {ratio!r}")
    if f1.method != f2.method:
        raise InvalidParameterError(
            f"cannot match {f1.method} descriptors with {f2.method} ones; "
            "detect both with one method"
        )
    empty = np.empty(0, dtype=np.intp)
    # A ratio test needs two neighbours on each side.
    if len(f1) < 2 or len(f2) < 2:
        return empty, empty.copy(), "two-way" if matching == "auto" else matching
    # the neighbours both ways once; each strategy is a mask over them
    if f1.method == "orb":
        matcher = cv2.BFMatcher(cv2.NORM_HAMMING, crossCheck=False)
        fwd, ratio_fwd = _knn_ratio(matcher, f1.descriptors, f2.descriptors, r)
        bwd, ratio_bwd = _knn_ratio(matcher, f2.descriptors, f1.descriptors, r)
        fwd = np.where(fwd >= 0, fwd, 0)
    elif matching == "one-way":  # no backward neighbours: a quarter of the time
        q = np.ascontiguousarray(f1.descriptors, dtype=np.float32)
        t = np.ascontiguousarray(f2.descriptors, dtype=np.float32)
        fwd, d1, d2 = _nearest_two_forward(q, t)
        i1 = np.flatnonzero(d1 < r * r * d2)
        return i1, fwd[i1], "one-way"
    else:
        q = np.ascontiguousarray(f1.descriptors, dtype=np.float32)
        t = np.ascontiguousarray(f2.descriptors, dtype=np.float32)
        fwd, d1, d2, bwd, e1, e2 = _nearest_two(q, t)
        ratio_fwd, ratio_bwd = d1 < r * r * d2, e1 < r * r * e2  # squared: ratio squared
    cross = bwd[fwd] == np.arange(len(f1))
    masks = {
        "one-way": ratio_fwd,
        "mutual": ratio_fwd & cross,
        "two-way": ratio_fwd & cross & ratio_bwd[fwd],
    }
    order = MATCHINGS if matching == "auto" else (matching,)
    for used in order:
        i1 = np.flatnonzero(masks[used])
        if len(i1) >= min_matches:
            break
    return i1, fwd[i1], used


def unique_matches(i1: NDArray[np.intp], i2: NDArray[np.intp]) -> tuple[NDArray, NDArray]:
    """One-way matches without their ambiguous ones: a feature of image 2 claimed by several
    of image 1 drops all its claims."""
    ids, counts = np.unique(i2, return_counts=True)
    once = np.isin(i2, ids[counts == 1])
    return i1[once], i2[once]


def detect_and_match(
    img1: NDArray,
    img2: NDArray,
    method: FeatureMethod = "sift",
    ratio: float = 0.75,
    mutual: bool = True,
    max_features: int = DEFAULT_MAX_FEATURES,
    matching: str | None = None,
    min_matches: int = AUTO_MIN_MATCHES,
) -> Matches:
    """Detect keypoints in both images and match their descriptors.

    Args:
        img1, img2: 8-bit images, ``(H, W)`` grayscale or ``(H, W, 3|4)`` BGR(A) (e.g. from
            :func:`load_gray`).
        method: ``"sift"`` (``cv2.SIFT_create``, L2 distance) or ``"orb"``
            (``cv2.ORB_create``, Hamming distance).
        ratio: Lowe's ratio in ``(0, 1]``: a match is kept when its nearest descriptor
            distance is below ``ratio`` times the second-nearest one.
        mutual: also require the ratio test backward (image 2 to image 1) and that the two
            descriptors are each other's nearest neighbour. With ``False`` only the forward
            ratio test is applied (several matches may then share a keypoint of image 2).
        max_features: most keypoints kept per image (the strongest ones), ``>= 1``.
        matching: ``"two-way"``, ``"mutual"``, ``"one-way"`` or ``"auto"`` (module
            docstring; None: ``mutual`` decides, two-way or one-way); ``min_matches`` is
            where ``"auto"`` falls back.

    Returns:
        :class:`Matches` in OpenCV pixel coordinates (origin at the top-left pixel centre).
        Images without keypoints (e.g. uniform) give zero matches, not an error.

    Raises:
        InvalidParameterError: unknown method, ratio outside ``(0, 1]``, ``max_features < 1``
            or an image that is not 8-bit 2-D/BGR.
    """
    _check_method(method)
    if not 0.0 < float(ratio) <= 1.0:
        raise InvalidParameterError(f"ratio must be in (0, 1], got {ratio!r}")
    _check_max_features(max_features)
    g1 = _as_gray_u8(img1, "img1")
    g2 = _as_gray_u8(img2, "img2")
    f1 = detect_features(g1, method, max_features)
    f2 = detect_features(g2, method, max_features)
    i1, i2, used = match_features_with(f1, f2, ratio, mutual, matching, min_matches)
    return Matches(f1.uv[i1], f2.uv[i2], len(f1), len(f2), method, used)


__all__ = [
    "AUTO_MIN_MATCHES",
    "DEFAULT_MAX_FEATURES",
    "MATCHINGS",
    "METHODS",
    "FeatureMethod",
    "Features",
    "Matches",
    "detect_and_match",
    "detect_features",
    "load_gray",
    "match_features",
    "match_features_with",
]
