"""LK tracking with the forward-backward check, feature matching and track spreading."""

from __future__ import annotations

import cv2
import numpy as np
import pytest

from epihome.errors import InvalidParameterError
from epihome.perception.features import detect_features, match_features
from epihome.perception.tracking import LKTracker, TrackerConfig
from epihome.pipeline.image_homing import spread_subset


def textured(seed: int = 0, shape=(240, 320)) -> np.ndarray:
    rng = np.random.default_rng(seed)
    img = rng.integers(0, 256, (shape[0] // 4, shape[1] // 4), dtype=np.uint8)
    return cv2.GaussianBlur(cv2.resize(img, shape[::-1], interpolation=cv2.INTER_CUBIC), (3, 3), 0)


def shifted(img: np.ndarray, du: float, dv: float) -> np.ndarray:
    M = np.float32([[1, 0, du], [0, 1, dv]])
    return cv2.warpAffine(img, M, img.shape[::-1], flags=cv2.INTER_CUBIC,
                          borderMode=cv2.BORDER_REFLECT)  # fmt: skip


def test_subpixel_shift_is_tracked():
    a = textured()
    b = shifted(a, 3.3, -2.1)
    uv = cv2.goodFeaturesToTrack(a, 200, 0.01, 8).reshape(-1, 2).astype(float)
    uv = uv[(uv[:, 0] > 20) & (uv[:, 0] < 300) & (uv[:, 1] > 20) & (uv[:, 1] < 220)]
    tr = LKTracker()
    tr.reset(a)
    res = tr.track(b, uv)
    assert res.ok.mean() > 0.95
    err = np.linalg.norm(res.uv[res.ok] - (uv[res.ok] + [3.3, -2.1]), axis=1)
    assert np.median(err) < 0.1  # LK stops at epsilon 0.01 px per level: ~0.05 px bias


def test_forward_backward_check_drops_changed_and_leaving_points():
    a = textured()
    b = shifted(a, 2.0, 0.0)
    b[:, :100] = textured(seed=7)[:, :100]  # the left third changed: tracks there are wrong
    rng = np.random.default_rng(0)
    changed = np.column_stack([rng.uniform(15, 85, 200), rng.uniform(15, 225, 200)])
    same = np.column_stack([rng.uniform(130, 300, 200), rng.uniform(15, 225, 200)])
    leaving = np.array([[317.0, 100.0]])  # lands 1 px from the right edge
    tr = LKTracker(TrackerConfig(fb_max_px=0.5, border_px=3))
    tr.reset(a)
    res = tr.track(b, np.vstack([changed, same, leaving]))
    # measured: 11.5% of the changed points pass (random texture can match itself both
    # ways; RANSAC removes those), every unchanged one, none leaving
    assert res.ok[:200].mean() < 0.25
    assert res.ok[200:400].all() and np.all(res.fb_error_px[200:400] < 0.5)
    assert not res.ok[400]


def test_tracker_input_errors():
    tr = LKTracker()
    with pytest.raises(InvalidParameterError, match="reset"):
        tr.track(textured(), np.zeros((1, 2)))
    tr.reset(textured())
    with pytest.raises(InvalidParameterError, match="size changed"):
        tr.track(textured(shape=(120, 160)), np.zeros((1, 2)))
    with pytest.raises(InvalidParameterError, match="uint8 grey"):
        tr.track(np.zeros((240, 320, 3), np.uint8), np.zeros((1, 2)))
    with pytest.raises(InvalidParameterError, match="odd"):
        TrackerConfig(win_px=20)
    assert tr.track(textured(), np.empty((0, 2))).ok.shape == (0,)


def test_match_features_finds_the_shift():
    a = textured(shape=(480, 640))
    b = shifted(a, 5.0, 3.0)
    fa, fb = detect_features(a), detect_features(b)
    ia, ib = match_features(fa, fb, ratio=0.8)
    assert len(ia) > 100
    d = fb.uv[ib] - fa.uv[ia]
    assert np.median(np.abs(d - [5.0, 3.0])) < 0.1
    with pytest.raises(InvalidParameterError, match="cannot match"):
        match_features(fa, detect_features(a, "orb"))


def _bf_reference(f1, f2, ratio: float, matching: str = "two-way") -> set[tuple[int, int]]:
    """Ratio test (+ cross check, + backward ratio test) with OpenCV's brute-force matcher
    (the reference)."""
    norm = cv2.NORM_L2 if f1.method == "sift" else cv2.NORM_HAMMING
    bf = cv2.BFMatcher(norm)

    def nearest(a, b):
        rows = np.array(
            [(m[0].trainIdx, m[0].distance, m[1].distance) for m in bf.knnMatch(a, b, k=2)]
        )
        return rows[:, 0].astype(int), rows[:, 1] < ratio * rows[:, 2]

    fwd, ok = nearest(f1.descriptors, f2.descriptors)
    bwd, bok = nearest(f2.descriptors, f1.descriptors)
    keep = ok.copy()
    if matching != "one-way":
        keep &= bwd[fwd] == np.arange(len(f1))
    if matching == "two-way":
        keep &= bok[fwd]
    return {(int(i), int(fwd[i])) for i in np.flatnonzero(keep)}


@pytest.mark.parametrize(("method", "block"), [("sift", None), ("sift", 50_000), ("orb", None)])
def test_matches_equal_opencv_brute_force(world, method, block, monkeypatch):
    """SIFT's matrix-product matcher (cv2.gemm; and its row-block path, forced with a small
    block) and the ORB path give exactly OpenCV's brute-force ratio + mutual matches on a
    rendered pose pair."""
    import epihome.perception.features as features

    if block is not None:
        monkeypatch.setattr(features, "_BLOCK_ENTRIES", block)  # about 30 rows per block
    a = world.render_gray(np.array([0.0, 0.0, 0.0]))
    b = world.render_gray(np.array([-1.0, -3.0, -0.3]))
    fa, fb = detect_features(b, method, 1500), detect_features(a, method, 1500)
    ia, ib = match_features(fa, fb, ratio=0.8)
    ref = _bf_reference(fa, fb, 0.8)
    assert len(ref) > 50
    assert set(zip(ia.tolist(), ib.tolist(), strict=True)) == ref
    one_way, _ = match_features(fa, fb, ratio=0.8, mutual=False)
    assert len(one_way) > len(ia)  # the mutual check removes some
    sizes = {}
    for matching in ("two-way", "mutual", "one-way"):
        i1, i2 = match_features(fa, fb, ratio=0.8, matching=matching)
        assert set(zip(i1.tolist(), i2.tolist(), strict=True)) == _bf_reference(
            fa, fb, 0.8, matching
        ), matching
        sizes[matching] = len(i1)
    assert sizes["two-way"] < sizes["mutual"] < sizes["one-way"]


def test_auto_matching_falls_back_and_says_so(world):
    from epihome.perception.features import match_features_with

    a = world.render_gray(np.array([0.0, 0.0, 0.0]))
    b = world.render_gray(np.array([-1.0, -3.0, -0.3]))
    fa, fb = detect_features(b, "sift", 1500), detect_features(a, "sift", 1500)
    n = {m: len(match_features(fa, fb, 0.8, matching=m)[0]) for m in ("two-way", "mutual",
                                                                      "one-way")}  # fmt: skip
    # enough two-way matches: two-way; asking for more than two-way keeps: the next looser
    assert match_features_with(fa, fb, 0.8, matching="auto", min_matches=n["two-way"])[2] == (
        "two-way"
    )
    i1, _, used = match_features_with(fa, fb, 0.8, matching="auto", min_matches=n["two-way"] + 1)
    assert used == "mutual" and len(i1) == n["mutual"]
    i1, _, used = match_features_with(fa, fb, 0.8, matching="auto", min_matches=10**6)
    assert used == "one-way" and len(i1) == n["one-way"]  # the loosest, even if still short
    with pytest.raises(InvalidParameterError, match="unknown matching 'loose'"):
        match_features(fa, fb, matching="loose")


def test_spread_subset_covers_every_cell():
    rng = np.random.default_rng(1)
    # 900 points crowded in one corner, 100 spread everywhere
    uv = np.vstack([rng.uniform(0, 80, (900, 2)), rng.uniform(0, [640, 480], (100, 2))])
    pick = spread_subset(uv, 60, (640, 480), (8, 6))
    assert len(pick) == 60 and len(np.unique(pick)) == 60
    cells = (uv[pick, 0] * 8 // 640) + 8 * (uv[pick, 1] * 6 // 480)
    assert len(np.unique(cells)) >= 35  # not 60 points of the crowded corner
    assert np.array_equal(spread_subset(uv[:10], 60, (640, 480), (8, 6)), np.arange(10))
