"""The image-based loop on rendered frames: convergence, replenishment, bad input, CLI."""

from __future__ import annotations

import json
import math
import subprocess
import sys

import cv2
import numpy as np
import pytest

from epihome.control.law import Gains
from epihome.errors import InvalidParameterError
from epihome.pipeline.homing import BAD_INPUT, NOT_INITIALIZED, HomingConfig
from epihome.pipeline.image_homing import ImageConfig, ImageHomingController
from epihome.sim.image_loop import simulate_images
from epihome.sim.truth import SimConfig
from epihome.world import RoomWorld

# 8x the reference gains (same ratios, so the same local certificate; the P3-DX limits bound
# the first commands of the far starts): a published start arrives in about 40 s of simulated
# time instead of 300 s (4x: 80 s), so the two runs below take 36 s of wall time instead of 54.
FAST = Gains(k_rho=0.24, k_phi=0.8, k_alpha=1.6)


def pose(x: float, z: float, phi_deg: float) -> np.ndarray:
    return np.array([x, z, math.radians(phi_deg)])


class SweptWorld(RoomWorld):
    """The room with a dark band (an occluder passing in front of the camera) that sweeps the
    image from left to right between ``t0`` and ``t0 + sweep_s``: every track it covers is
    lost, so the tracks of the first image are all gone once it has passed."""

    def __init__(self, t0: float = 1.0, sweep_s: float = 10.0, width_px: int = 160) -> None:
        super().__init__()
        self.k, self.t0, self.sweep_s, self.width = 0, t0, sweep_s, width_px

    def render(self, p):  # noqa: ANN001
        img = super().render(p).copy()
        t, self.k = self.k / 12.0, self.k + 1
        if self.t0 <= t <= self.t0 + self.sweep_s:
            c = -self.width + (img.shape[1] + self.width) * (t - self.t0) / self.sweep_s
            img[:, max(0, int(c)) : max(0, int(c + self.width))] = 20
        return img


@pytest.mark.parametrize("start", [(-4.0, -6.0, -50.0), (3.0, -8.0, 40.0)])
def test_image_loop_converges_from_published_starts(world, start):
    run = simulate_images(
        pose(*start), world, HomingConfig(gains=FAST), sim=SimConfig(duration=150)
    )
    tr = run.trajectory
    assert tr.stop_reason in ("arrived", "converged"), tr.stop_reason
    assert math.hypot(*tr.pose[-1, :2]) < 0.05
    assert abs(math.degrees(tr.pose[-1, 2])) < 2.0
    s = run.summary()
    assert s["frame_ms_median"] > 0 and s["render_ms_median"] > 0
    # the published starts lose most of their first tracks: replenishment refills them
    assert run.n_added + run.n_reacquired > 0 and s["tracked_points_min"] >= 12


def test_replenishment_keeps_an_occluded_run_alive():
    start = pose(-1.0, -3.0, -20.0)
    homing = HomingConfig(gains=FAST)
    with SweptWorld() as w:
        published = simulate_images(
            start, w, homing, ImageConfig.published(), SimConfig(duration=60)
        )
    # without replenishment the run cannot go on: too few tracks, or (the target view reads
    # the few left) a state the target view no longer vouches for
    assert published.trajectory.stop_reason.startswith(
        ("too few correspondences", "estimate unconfirmed")
    ), published.trajectory.stop_reason
    assert published.n_added == published.n_reacquired == 0
    with SweptWorld() as w:
        ours = simulate_images(start, w, homing, ImageConfig(), SimConfig(duration=120))
    tr = ours.trajectory
    assert tr.stop_reason in ("arrived", "converged"), tr.stop_reason
    assert tr.t[-1] > published.trajectory.t[-1] + 20
    assert ours.n_added > 0 and ours.n_reacquired > 0 and ours.n_replenishments > 0
    assert math.hypot(*tr.pose[-1, :2]) < 0.05 and abs(math.degrees(tr.pose[-1, 2])) < 2.0


def test_image_controller_never_raises_on_bad_images(world):
    ctl = ImageHomingController(world.camera)
    img = world.render(pose(-1, -3, -20))
    cmd = ctl.step(img, 0.0)
    assert (cmd.v, cmd.omega, cmd.status) == (0.0, 0.0, NOT_INITIALIZED)
    ctl.initialize(world.render(pose(0, 0, 0)), img)
    assert ctl.step(img, 0.0).ok
    bad = [
        (cv2.resize(img, (800, 600)), "800x600|640x480"),
        (img.astype(np.float32) / 255, "uint8"),
        (np.zeros((480, 640, 2), np.uint8), "channels"),
    ]
    for k, (frame, words) in enumerate(bad):
        cmd = ctl.step(frame, 0.1 * (k + 1))  # timestamps increase (they are checked too)
        assert (cmd.v, cmd.omega, cmd.status) == (0.0, 0.0, BAD_INPUT)
        assert any(w in cmd.message for w in words.split("|")), cmd.message
    assert ctl.step(img, 0.4).ok  # a good frame afterwards resumes


def test_initialize_without_the_target_in_view_is_a_clear_error(world):
    from epihome.errors import EstimationError

    ctl = ImageHomingController(world.camera)
    with pytest.raises(EstimationError, match="target in view"):
        ctl.initialize(world.render(pose(0, 0, 0)), world.render(pose(0, 0, 180)))


@pytest.mark.parametrize("video", [False, True])
def test_cli_image_run_writes_camera_view_and_summary(tmp_path, video):
    out = tmp_path / "run"
    cmd = [sys.executable, "-m", "epihome.cli", "simulate", "--vision", "images",
           "--start=-1,-3,-20", "--duration", "2", "--out", str(out)]  # fmt: skip
    res = subprocess.run(cmd + (["--video"] if video else []), capture_output=True, text=True,
                         timeout=300)  # fmt: skip
    assert res.returncode == 0, res.stderr
    s = json.loads((out / "summary.json").read_text())
    for key in ("tracked_points_min", "tracked_points_median", "replenishments",
                "frame_ms_median", "frame_ms_p95", "render_ms_median"):  # fmt: skip
        assert s[key] is not None, key
    assert s["resolution"] == "640x480" and (out / "trajectory.csv").exists()
    if video:
        cap = cv2.VideoCapture(str(out / "camera.mp4"))
        assert cap.get(cv2.CAP_PROP_FRAME_COUNT) >= 24
        ok, frame = cap.read()
        assert ok and frame.shape == (480, 640, 3)
    else:
        frames = sorted((out / "frames").glob("frame_*.jpg"))
        assert len(frames) >= 1
        assert cv2.imread(str(frames[0])).shape[1] == 320


def test_cli_images_bad_resolution_is_one_line(tmp_path):
    res = subprocess.run(
        [sys.executable, "-m", "epihome.cli", "simulate", "--vision", "images", "--start=-1,-3,-20",
         "--resolution", "640by480", "--out", str(tmp_path / "r")],
        capture_output=True, text=True, timeout=120,
    )  # fmt: skip
    assert res.returncode == 2
    assert res.stderr.strip().count("\n") == 0 and "WIDTHxHEIGHT" in res.stderr


@pytest.mark.slow
@pytest.mark.parametrize("start", [(-4.0, -6.0, -50.0), (-2.0, -10.0, 0.0), (3.0, -8.0, 40.0)])
def test_image_loop_with_reference_gains(world, start):
    """The published gains (about 300 s to settle, 3,600+ frames): ``pytest -m slow``."""
    run = simulate_images(pose(*start), world, HomingConfig(), sim=SimConfig(duration=450))
    tr = run.trajectory
    assert tr.stop_reason in ("arrived", "converged"), tr.stop_reason
    assert math.hypot(*tr.pose[-1, :2]) < 0.05
    assert abs(math.degrees(tr.pose[-1, 2])) < 2.0


@pytest.mark.parametrize("latency", [0, 2])
def test_replenished_tracks_sit_on_their_target_features(world, latency):
    """Every track added by replenishment (in the step, or detected in the background two
    frames earlier and tracked since) is the scene point of the target feature it is named
    after: back-projected with the rendered depth and seen from the target pose, it lands on
    that feature. Background features used where they were detected, not tracked through
    the two frames since, miss: median 2.6 px, 56% within 3 px (measured)."""
    from epihome.perception.camera import camera_rotation

    cam = world.camera
    ctl = ImageHomingController(
        cam, HomingConfig(gains=FAST), ImageConfig(replenish_latency_frames=latency)
    )
    added = []

    def sink(k, t, rgb, info, target):  # noqa: ANN001
        n = info.n_added + info.n_reacquired
        if n:
            added.append((k, info.uv[-n:].copy(), info.ids[-n:].copy()))

    with ctl:
        run = simulate_images(
            pose(3.0, -8.0, 40.0), world, sim=SimConfig(duration=25), controller=ctl,
            frame_sink=sink,
        )  # fmt: skip
    assert added, "no replenishment in 25 s"
    errs = []
    target_uv = ctl.target_features.uv
    for k, uv, ids in added:
        p = run.trajectory.pose[k]
        depth = world.render_depth(p)
        d = depth[np.round(uv[:, 1]).astype(int), np.round(uv[:, 0]).astype(int)]
        P = (cam.normalize(uv) * d[:, None]) @ camera_rotation(p[2]).T + np.array([p[0], 0, p[1]])
        uv_t, _ = cam.project_pose(P, np.zeros(3))
        errs.append(np.linalg.norm(uv_t - target_uv[ids], axis=1))
    err = np.concatenate(errs)
    assert len(err) >= 20
    # measured: median 0.4-0.5 px, 89-92% within 3 px; the rest are depth read at the rounded
    # pixel on a depth edge, or wrong matches that lie on their epipolar line (RANSAC rejects
    # those within outlier_frames)
    # (rendered images and OpenCV's tracker differ between machines and builds: the bound on
    # the fraction leaves 0.14 below the lowest measured one)
    assert np.median(err) < 1.0 and np.mean(err < 3.0) > 0.75


def test_background_replenishment_is_repeatable(world):
    """The background thread's timing does not enter the run: features are used on a fixed
    frame, so two runs are the same to the bit (and the thread is closed afterwards)."""
    runs = []
    for _ in range(2):
        ctl = ImageHomingController(world.camera, HomingConfig(gains=FAST))
        runs.append(
            simulate_images(pose(3.0, -8.0, 40.0), world, sim=SimConfig(duration=12),
                            controller=ctl)
        )  # fmt: skip
        ctl.close()
        assert ctl.replenisher.executor is None
    a, b = runs
    assert a.n_added + a.n_reacquired > 0  # replenishment happened
    assert (a.n_added, a.n_reacquired) == (b.n_added, b.n_reacquired)
    np.testing.assert_array_equal(a.trajectory.pose, b.trajectory.pose)


def test_transfer_gate_relaxes_only_when_starved():
    c = ImageConfig()  # 40 inliers, or 20 and 90% while fewer than 40 correspondences remain
    assert c.may_transfer(300, 40) and not c.may_transfer(300, 39)
    assert c.may_transfer(30, 27) and not c.may_transfer(30, 26)  # 90% of 30 = 27
    assert not c.may_transfer(19, 19)  # fewer than starved_min_inliers
    assert c.may_transfer(22, 20) and not c.may_transfer(39, 35)
    with pytest.raises(ValueError, match="starved_min_inliers"):
        ImageConfig(starved_min_inliers=0)


def test_initialization_matching_is_a_choice_and_is_reported(world):
    target = world.render((0.0, 0.0, 0.0))
    first = world.render(pose(-4.0, -6.0, -50.0))
    n = {}
    for matching in ("two-way", "mutual", "one-way", "auto"):
        with ImageHomingController(world.camera, HomingConfig(),
                                   ImageConfig(matching=matching)) as ctl:  # fmt: skip
            init = ctl.initialize(target, first, 0.0)
            n[matching] = init.n_matches
            # auto: 80 two-way matches here, more than its fall-back point of 30
            assert ctl.matching_used == ("two-way" if matching == "auto" else matching)
    # measured 80, 104 and 106 (one-way without the target features claimed twice)
    # two-way keeps only matches that mutual keeps too (a subset); one-way drops the target
    # features claimed twice, so its count against mutual's is not ordered by construction
    assert n["two-way"] < n["mutual"] and n["auto"] == n["two-way"]
    assert n["one-way"] >= 0.9 * n["mutual"]
    with pytest.raises(InvalidParameterError, match="matching must be one of"):
        ImageConfig(matching="greedy")


def test_without_replenish_wait_a_frame_never_waits_for_the_background_detection(world):
    """The node's setting: a background detection (here a re-anchoring, held back by an event)
    that is not done when due is collected on the first frame where it is, and one that
    lags MAX_PENDING_FRAMES behind is dropped; the frames in between are estimated and
    commanded without it. The offline default waits for it on the due frame instead."""
    import threading

    from epihome.pipeline.replenish import MAX_PENDING_FRAMES

    release = threading.Event()
    config = ImageConfig(replenish_wait=False, redetect_every_s=None)
    ctl = ImageHomingController(world.camera, HomingConfig(gains=FAST), config)
    rep = ctl.replenisher
    detect = rep.detect_and_match
    rep.detect_and_match = lambda *a: release.wait(30.0) and detect(*a)
    used = []  # the detections the controller used, with the number of features found
    add = ctl._add_found
    ctl._add_found = lambda found, cmd: used.append(len(found[1])) or add(found, cmd)
    frame = world.render(pose(-1, -3, -20))

    def step(t: float):  # noqa: ANN202 (a robot held still: the odometry says so)
        return ctl.step(frame, t, motion=(0.0, 0.0))

    with ctl:
        ctl.initialize(world.render(pose(0, 0, 0)), frame)
        t = 2.1  # reanchor_every_s = 2 s: this frame starts a detection
        assert step(t).ok and rep.pending is not None
        for _ in range(config.replenish_latency_frames + 3):  # due, and not done
            t += 0.1
            assert step(t).ok and rep.pending is not None
        assert not release.is_set()  # no frame has waited for it
        release.set()
        rep.pending.future.result(30.0)
        t += 0.1
        assert step(t).ok and rep.pending is None  # collected when done
        assert rep.n_dropped == 0 and len(used) == 1 and used[0] > 50
        release.clear()  # the next one never finishes in time: dropped, never waited for
        for _ in range(25):  # frames at 10 Hz until the next one starts, 2 s later
            t += 0.1
            assert step(t).ok
            if rep.pending is not None:
                break
        pending = rep.pending
        assert pending is not None
        for _ in range(MAX_PENDING_FRAMES):
            t += 0.1
            assert step(t).ok
        assert rep.n_dropped == 1 and rep.pending is not pending and len(used) == 1
        release.set()


def test_large_image_motion_redetects_on_that_frame(world):
    """A frame whose tracks moved more than redetect_flow_px (a 3 deg turn between frames:
    about 15 px here) is matched to the target on that frame, whatever redetect_every_s; a
    small motion (0.3 deg, 1.5 px) is not."""
    ctl = ImageHomingController(world.camera, HomingConfig(gains=FAST))
    with ctl:
        ctl.initialize(world.render(pose(0, 0, 0)), world.render(pose(-1, -3, -20)))
        assert ctl.step(world.render(pose(-1, -3, -20)), 0.1, motion=(0.0, 0.0)).ok
        assert ctl.n_redetections == 0
        assert ctl.step(world.render(pose(-1, -3, -19.7)), 0.2, motion=(0.0, 0.05)).ok
        assert ctl.n_redetections == 0 and ctl._flow_px < ctl.image_config.redetect_flow_px
        ctl.step(world.render(pose(-1, -3, -16.7)), 0.3, motion=(0.0, 0.5))
        assert ctl._flow_px > ctl.image_config.redetect_flow_px
        assert ctl.n_redetections == 1  # 0.1 s after the last frame: not the period's
    off = ImageConfig(redetect_flow_px=1e6)
    with ImageHomingController(world.camera, HomingConfig(gains=FAST), off) as ctl:
        ctl.initialize(world.render(pose(0, 0, 0)), world.render(pose(-1, -3, -20)))
        ctl.step(world.render(pose(-1, -3, -20)), 0.1, motion=(0.0, 0.0))
        ctl.step(world.render(pose(-1, -3, -17)), 0.2, motion=(0.0, 0.5))
        assert ctl.n_redetections == 0


def test_a_redetection_at_half_scale_returns_full_resolution_pixels(world):
    """``redetect_scale`` 0.5: the features of a redetection are found on the image halved and
    returned in the image's own pixels: each sits within a pixel of a feature detected at full
    resolution (the same corners), and a fraction of their number."""
    img = world.render(pose(-1, -3, -20))
    gray = cv2.cvtColor(img, cv2.COLOR_RGB2GRAY)
    with ImageHomingController(world.camera, image=ImageConfig(redetect_scale=0.5)) as ctl:
        full = ctl._detect(gray)
        half = ctl._detect(gray, None, 0.5)
    assert 0.1 * len(full) < len(half) < 0.6 * len(full)
    d = np.linalg.norm(half.uv[:, None, :] - full.uv[None, :, :], axis=2).min(axis=1)
    assert np.median(d) < 0.5 and np.mean(d < 1.5) > 0.7, np.percentile(d, [50, 70, 90])
    with pytest.raises(ValueError, match="redetect_scale"):
        ImageConfig(redetect_scale=1.5)
    with pytest.raises(ValueError, match="redetect_scale"):
        ImageConfig(redetect_scale=0.0)


def test_a_redetection_replenishes_and_the_target_is_detected_once(world, monkeypatch):
    """Tracking by detection on a frame with few tracks: the frame's matches become tracks,
    those its estimates keep get virtual points by transfer (no separate replenishment
    detection is started for the period), and a retried initialization does not detect the
    same target image again."""
    import epihome.pipeline.image_homing as ih

    calls = []
    detect = ih.detect_features
    monkeypatch.setattr(ih, "detect_features", lambda *a, **k: calls.append(1) or detect(*a, **k))
    ctl = ImageHomingController(world.camera, HomingConfig(gains=Gains(0.12, 0.4, 0.8)))
    target, first = world.render(pose(0, 0, 0)), world.render(pose(-1, -3, -20))
    ctl.initialize(target, first)
    ctl.initialize(target, first)  # a retry: only the current image is detected again
    assert len(calls) == 3
    geo = ctl.core.geometry  # keep 50 virtual points and 20 of their tracks
    geo.virtual_ids, geo.virtual_points = geo.virtual_ids[:50], geo.virtual_points[:50]
    ctl.tracks.keep(np.isin(ctl.tracks.ids, geo.virtual_ids))
    ctl.tracks.keep(np.arange(len(ctl.tracks)) < 20)  # fewer than redetect_below
    n_virtual = len(ctl.core.virtual_ids)
    cmd = ctl.step(world.render(pose(-1, -3, -20)), 0.4)
    assert cmd.ok, cmd.message
    assert ctl.n_redetections == 1 and len(calls) == 4
    assert len(ctl.tracks) > 20 and ctl.n_redetect_transferred_total > 0
    assert len(ctl.core.virtual_ids) > n_virtual
    assert ctl.replenisher.pending is None and ctl._last_replenish_t == 0.4
    with ImageHomingController(world.camera) as other:  # another controller: its own target
        other.initialize(target, first)
        assert len(calls) == 6
