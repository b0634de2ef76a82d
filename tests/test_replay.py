"""``epihome replay``: a simulated image run recorded as a ROS 2 bag and replayed open loop
gives the closed loop's per-frame estimates; truth formats; sources; bad input (issue #12)."""

from __future__ import annotations

import json
import math
from pathlib import Path

import cv2
import numpy as np
import pytest
from rosbags.rosbag2 import StoragePlugin, Writer
from rosbags.typesys import Stores, get_typestore

from epihome.cli import main
from epihome.io.truth import planar_to_camera, write_csv, write_kitti, write_tum
from epihome.ros import msgs
from epihome.ros.images import array_to_image
from epihome.ros.sim_robot import camera_info_msg
from epihome.sim.image_loop import simulate_images
from epihome.sim.truth import SimConfig

TYPESTORE = get_typestore(Stores.ROS2_HUMBLE)
T0 = 1000.0  # bag stamps start here (a zero stamp means "no stamp" to a reader)
ODOM_PER_FRAME = 10
START = (-0.3, -1.4, math.radians(-12))


class _Run:
    def __init__(self, world) -> None:
        self.frames: list[np.ndarray] = []

        def sink(k, t, rgb, info, target) -> None:  # noqa: ANN001
            self.frames.append(np.array(rgb, copy=True))
            self.target = target

        self.run = simulate_images(
            np.array(START), world, sim=SimConfig(duration=6.0), frame_sink=sink
        )
        self.traj = self.run.trajectory
        self.camera = world.camera


@pytest.fixture(scope="module")
def sim(world) -> _Run:
    return _Run(world)


def _write_bag(
    path: Path, sim: _Run, encoding: str = "rgb8", storage=StoragePlugin.SQLITE3,
    odometry: bool = True, blank: range = range(0),
) -> Path:  # fmt: skip
    """The run's images (rgb8 or mono8), camera_info and odometry (the executed command of
    each period, sampled 10 times a period) as a ROS 2 bag."""
    traj = sim.traj
    with Writer(path, version=8, storage_plugin=storage) as w:
        c_img = w.add_connection("/camera/image_raw", "sensor_msgs/msg/Image", typestore=TYPESTORE)
        c_info = w.add_connection(
            "/camera/camera_info", "sensor_msgs/msg/CameraInfo", typestore=TYPESTORE
        )
        c_odom = w.add_connection("/odom", "nav_msgs/msg/Odometry", typestore=TYPESTORE)
        for k, rgb in enumerate(sim.frames):
            t = T0 + traj.t[k]
            stamp = msgs.time_from_s(t)
            ns = msgs.stamp_to_ns(stamp)
            img = cv2.cvtColor(rgb, cv2.COLOR_RGB2GRAY) if encoding == "mono8" else rgb
            if k in blank:
                img = np.zeros_like(img)
            w.write(c_info, ns, camera_info_msg(sim.camera, stamp, "camera").serialize())
            w.write(c_img, ns, array_to_image(img, stamp).serialize())
            if odometry and k + 1 < len(traj.t):
                for j in range(ODOM_PER_FRAME):  # the command held over [t_k, t_k+1)
                    ts = t + (j + 0.5) / ODOM_PER_FRAME * traj.dt
                    odo = msgs.Odometry(header=msgs.Header(stamp=msgs.time_from_s(ts)))
                    odo.twist.twist.linear.x = float(traj.v[k])
                    odo.twist.twist.angular.z = float(traj.omega[k])
                    w.write(c_odom, int(round(ts * 1e9)), odo.serialize())
    return path


def _target_png(tmp_path: Path, sim: _Run) -> Path:
    path = tmp_path / "target.png"
    cv2.imwrite(str(path), cv2.cvtColor(sim.target, cv2.COLOR_RGB2BGR))
    return path


def _truth_csv(tmp_path: Path, sim: _Run) -> Path:
    return write_csv(tmp_path / "truth.csv", T0 + sim.traj.t, sim.traj.pose)


def _replay(tmp_path: Path, *args: str, name: str = "out") -> tuple[dict, list[dict]]:
    out = tmp_path / name
    assert main(["replay", *args, "--out", str(out)]) == 0
    summary = json.loads((out / "summary.json").read_text())
    import csv

    with (out / "frames.csv").open() as fh:
        rows = list(csv.DictReader(fh))
    assert (out / "replay.png").stat().st_size > 10_000
    return summary, rows


def _col(rows: list[dict], key: str) -> np.ndarray:
    return np.array([float(r[key]) for r in rows])


def test_replay_with_truth_velocities_is_the_closed_loop(tmp_path, sim):
    bag = _write_bag(tmp_path / "bag", sim, odometry=False)
    summary, rows = _replay(
        tmp_path, str(bag), "--target", str(_target_png(tmp_path, sim)),
        "--truth", str(_truth_csv(tmp_path, sim)), "--velocities-from", "truth",
    )  # fmt: skip
    traj = sim.traj
    n = len(traj.t)
    assert summary["frames"] == n == len(rows)
    assert summary["motion_source"] == "truth"
    # exact unicycle velocities from the truth = the executed commands: the same run
    for key, ref in (("rho_hat_m", traj.extra["rho_hat_m"]), ("rho_bar", traj.extra["rho_bar"])):
        np.testing.assert_allclose(_col(rows, key), ref, rtol=1e-6, atol=1e-9, err_msg=key)
    np.testing.assert_allclose(
        np.radians(_col(rows, "phi_deg")), traj.extra["phi_meas_rad"], atol=1e-7
    )
    np.testing.assert_allclose(_col(rows, "v_m_s")[:-1], traj.v[:-1], atol=1e-7)
    # the truth seen from the target: psi, phi, rho of the sim's poses
    np.testing.assert_allclose(_col(rows, "rho_true_m"), traj.state[:, 0], atol=1e-9)
    assert summary["psi_err_deg_median"] < 0.5 and summary["phi_err_deg_median"] < 0.2
    assert summary["frames_ok"] == n and summary["rho_rel_err_median"] < 0.05
    assert summary["out_of_plane_ignored"]["max_abs_dy_m"] == 0.0


def test_replay_with_bag_odometry_matches_the_closed_loop(tmp_path, sim):
    bag = _write_bag(tmp_path / "bag", sim, storage=StoragePlugin.MCAP)
    summary, rows = _replay(
        tmp_path, str(bag), "--target", str(_target_png(tmp_path, sim)), "--odom-topic", "/odom",
        "--truth", str(_truth_csv(tmp_path, sim)),
    )  # fmt: skip
    assert summary["motion_source"].startswith("odometry")
    traj = sim.traj
    # odometry sampled 10x a frame: its interval means differ from the commands by the ramp
    # between samples across a frame time; measured 1.3e-3 relative on rho_hat at most,
    # 2.7e-6 rad on phi
    np.testing.assert_allclose(_col(rows, "rho_hat_m"), traj.extra["rho_hat_m"], rtol=5e-3)
    np.testing.assert_allclose(
        np.radians(_col(rows, "phi_deg")), traj.extra["phi_meas_rad"], atol=2e-3
    )
    assert summary["scale_settled_from_s"] is not None


def test_without_motion_rho_is_up_to_scale_and_the_summary_says_so(tmp_path, sim):
    bag = _write_bag(tmp_path / "bag", sim, odometry=False)
    summary, rows = _replay(
        tmp_path, str(bag), "--target", str(_target_png(tmp_path, sim)),
        "--truth", str(_truth_csv(tmp_path, sim)),
    )  # fmt: skip
    assert summary["motion_source"] == "none" and "rho / Y" in summary["scale"]
    assert summary["rho_rel_err_median"] is None and "not metric" in summary["rho_note"]
    # the angles do not need the scale
    assert summary["psi_err_deg_median"] < 1.0 and summary["phi_err_deg_median"] < 0.5


def test_mono8_and_rgb8_bags_replay_alike(tmp_path, sim):
    target = str(_target_png(tmp_path, sim))
    truth = str(_truth_csv(tmp_path, sim))
    res = {}
    for enc in ("rgb8", "mono8"):
        bag = _write_bag(tmp_path / f"bag_{enc}", sim, encoding=enc, odometry=False)
        res[enc] = _replay(tmp_path, str(bag), "--target", target, "--truth", truth,
                           "--velocities-from", "truth", name=enc)  # fmt: skip
    a, b = res["rgb8"][1], res["mono8"][1]
    np.testing.assert_allclose(_col(a, "rho_hat_m"), _col(b, "rho_hat_m"), rtol=1e-9)


@pytest.mark.parametrize("fmt", ["kitti", "tum"])
def test_kitti_and_tum_truth_give_the_csv_errors(tmp_path, sim, fmt):
    # the sim's planar poses as 6-DoF camera poses in an arbitrary world frame
    R, p = planar_to_camera(sim.traj.pose)
    a = 0.7
    Rw = np.array([[math.cos(a), -math.sin(a), 0.0], [math.sin(a), math.cos(a), 0.0], [0, 0, 1]])
    Rw = Rw @ np.array([[1, 0, 0], [0, 0, -1], [0, 1, 0]])  # z up in the world
    R_world, p_world = Rw @ R, p @ Rw.T + np.array([12.0, -3.0, 0.4])
    t = T0 + sim.traj.t
    if fmt == "kitti":
        truth = write_kitti(tmp_path / "poses.txt", R_world, p_world)
        extra = ["--truth-times", str(_times(tmp_path, t))]
    else:
        truth = write_tum(tmp_path / "poses.tum", t, R_world, p_world)
        extra = []
    bag = _write_bag(tmp_path / "bag", sim, odometry=False)
    target = str(_target_png(tmp_path, sim))
    # the run does not reach the target, so the truth's own target pose is unknown to a
    # 6-DoF file: both sides use frame 0 as the target (--target-frame 0)
    ref, _ = _replay(tmp_path, str(bag), "--target", target, "--truth",
                     str(_truth_csv(tmp_path, sim)), "--target-frame", "0", name="csv")  # fmt: skip
    got, _ = _replay(tmp_path, str(bag), "--target", target, "--truth", str(truth),
                     "--truth-format", fmt, "--target-frame", "0", *extra, name=fmt)  # fmt: skip
    for key in ("psi_err_deg_median", "phi_err_deg_median", "alpha_err_deg_median"):
        assert got[key] == pytest.approx(ref[key], abs=1e-6), key
    assert got["out_of_plane_ignored"]["max_abs_dy_m"] < 1e-9


def _times(tmp_path: Path, t: np.ndarray) -> Path:
    path = tmp_path / "times.txt"
    path.write_text("".join(f"{x:.17g}\n" for x in t))
    return path


def test_a_folder_of_images_and_a_video(tmp_path, sim):
    folder = tmp_path / "frames"
    folder.mkdir()
    for k, rgb in enumerate(sim.frames):
        cv2.imwrite(str(folder / f"frame_{k:04d}.png"), cv2.cvtColor(rgb, cv2.COLOR_RGB2BGR))
    target = str(_target_png(tmp_path, sim))
    fx, fy, cx, cy = (str(v) for v in (sim.camera.fx, sim.camera.fy, sim.camera.cx,
                                       sim.camera.cy))  # fmt: skip
    flags = ["--fx", fx, "--fy", fy, "--cx", cx, "--cy", cy]
    summary, rows = _replay(tmp_path, str(folder), "--target", target, "--rate", "12", *flags,
                            name="folder")  # fmt: skip
    assert summary["frames"] == len(sim.frames)
    assert float(rows[1]["t_s"]) == pytest.approx(1 / 12)
    assert summary["frames_ok"] >= len(sim.frames) - 1
    video = tmp_path / "run.mp4"
    h, w = sim.frames[0].shape[:2]
    vw = cv2.VideoWriter(str(video), cv2.VideoWriter_fourcc(*"mp4v"), 12.0, (w, h))
    for rgb in sim.frames:
        vw.write(cv2.cvtColor(rgb, cv2.COLOR_RGB2BGR))
    vw.release()
    summary, rows = _replay(tmp_path, str(video), "--target", target, *flags, name="video")
    assert summary["frames"] == len(sim.frames)
    # lossy frames: the controller still reads the state every frame, near the lossless run
    assert summary["frames_ok"] >= len(sim.frames) - 2


def test_losing_the_view_is_recorded_and_the_replay_goes_on(tmp_path, sim):
    bag = _write_bag(tmp_path / "bag", sim, odometry=False, blank=range(30, 34))
    summary, rows = _replay(tmp_path, str(bag), "--target", str(_target_png(tmp_path, sim)))
    status = [r["status"] for r in rows]
    assert len(rows) == len(sim.frames)
    assert all(s not in ("ok", "arrived") for s in status[30:34]), status[28:36]
    assert summary["frames_ok"] < summary["frames"]
    assert float(rows[33]["v_m_s"]) == 0.0


def test_record_writes_an_mcap_foxglove_opens(tmp_path, sim):
    from mcap.reader import make_reader

    bag = _write_bag(tmp_path / "bag", sim, odometry=False)
    rec = tmp_path / "run.mcap"
    _replay(tmp_path, str(bag), "--target", str(_target_png(tmp_path, sim)), "--truth",
            str(_truth_csv(tmp_path, sim)), "--record", str(rec))  # fmt: skip
    with rec.open("rb") as fh:
        reader = make_reader(fh)
        counts: dict[str, int] = {}
        for _, channel, _ in reader.iter_messages():
            counts[channel.topic] = counts.get(channel.topic, 0) + 1
    n = len(sim.frames)
    assert counts["/camera/image/compressed"] == n and counts["/epihome/state"] == n
    assert counts["/camera/tracks"] == n and counts["/pose/true"] == n
    assert {"/tf", "/epihome/cmd", "/epihome/status", "/epihome/timing"} <= set(counts)


@pytest.mark.parametrize(
    "case, expect",
    [
        ("missing topic", "/nope"),
        ("not a file", "does not exist"),
        ("corrupt", "corrupt"),
        ("short truth", "10 poses"),
        ("no camera", "no camera intrinsics"),
        ("no images", "has no images"),
    ],
)
def test_bad_sources_end_in_one_line_and_exit_2(tmp_path, sim, capsys, case, expect):
    target = str(_target_png(tmp_path, sim))
    bag = _write_bag(tmp_path / "bag", sim, odometry=False) if case != "not a file" else None
    args = ["replay", str(bag), "--target", target, "--out", str(tmp_path / "o")]
    if case == "missing topic":
        args += ["--image-topic", "/nope"]
    elif case == "not a file":
        args[1] = str(tmp_path / "missing.bag")
    elif case == "corrupt":
        bad = tmp_path / "bad.mcap"
        bad.write_bytes(b"\x89MCAP0\r\n" + b"garbage" * 10)
        args[1] = str(bad)
    elif case == "short truth":
        R, p = planar_to_camera(sim.traj.pose[:10])  # one pose per frame, 10 of them
        short = write_kitti(tmp_path / "short.txt", R, p)
        args += ["--truth", str(short), "--truth-format", "kitti", "--velocities-from", "truth"]
    elif case == "no camera":
        folder = tmp_path / "f"
        folder.mkdir()
        cv2.imwrite(str(folder / "a.png"), sim.frames[0])
        cv2.imwrite(str(folder / "b.png"), sim.frames[1])
        args[1:2] = [str(folder), "--rate", "12"]
    elif case == "no images":
        (tmp_path / "empty").mkdir()
        args[1:2] = [str(tmp_path / "empty"), "--rate", "12"]
    capsys.readouterr()
    assert main(args) == 2
    err = capsys.readouterr().err.strip().splitlines()
    errors = [line for line in err if line.startswith("epihome: error:")]
    assert len(errors) == 1 and errors[0] == err[-1] and expect in errors[0], err


def test_a_camera_ahead_of_the_axle_is_replayed_with_the_offset_model(tmp_path, world):
    # a platform turning on an arc (an exact unicycle at its axle) with the camera 1.5 m
    # ahead, rendered at the camera's poses; the truth is the camera's pose. Replay derives
    # the axle's velocities from it and --camera-offset-m swings the predicted camera
    # sideways as it truly moved (the prediction itself is exact: test_open_loop_motion).
    # In these 3 s the scale is still the prior, so the filter keeps each predicted step as
    # uncertain as the scale and follows the readings with either model (measured: 1 against
    # 2 rejections in 36 frames, bearing p90 0.30 and 0.29 deg; before the filter took the
    # scale's uncertainty, 18 against 20 rejections and p90 3.00 against 5.52 deg)
    from epihome.io.truth import axle_to_camera_offset
    from epihome.robot.kinematics import integrate_exact

    offset, v, omega, n = 1.5, 0.15, 0.3, 36
    cam0 = np.array([-0.5, -2.5, math.radians(-25)])
    axle = [cam0 - offset * np.array([-math.sin(cam0[2]), math.cos(cam0[2]), 0.0])]
    for _ in range(n - 1):
        axle.append(integrate_exact(axle[-1], v, omega, 1 / 12))
    cams = axle_to_camera_offset(np.array(axle), offset)
    folder = tmp_path / "frames"
    folder.mkdir()
    for k, pose in enumerate(cams):
        cv2.imwrite(
            str(folder / f"{k:04d}.png"), cv2.cvtColor(world.render(pose), cv2.COLOR_RGB2BGR)
        )
    cv2.imwrite(str(tmp_path / "target.png"),
                cv2.cvtColor(world.render((0.0, 0.0, 0.0)), cv2.COLOR_RGB2BGR))  # fmt: skip
    t = T0 + np.arange(n) / 12
    truth = write_csv(tmp_path / "truth.csv", t, cams)
    (tmp_path / "times.txt").write_text("".join(f"{x:.9f}\n" for x in t))
    cam = world.camera
    common = [str(folder), "--target", str(tmp_path / "target.png"), "--times",
              str(tmp_path / "times.txt"), "--fx", str(cam.fx), "--fy", str(cam.fy), "--cx",
              str(cam.cx), "--cy", str(cam.cy), "--truth", str(truth), "--velocities-from",
              "truth"]  # fmt: skip
    ignored, _ = _replay(tmp_path, *common, "--camera-offset-m", "0", name="ignored")
    modelled, _ = _replay(tmp_path, *common, "--camera-offset-m", str(offset), name="modelled")
    assert modelled["frames"] == ignored["frames"] == n
    assert modelled["filter_rejections"] <= ignored["filter_rejections"] <= 4
    assert modelled["psi_err_deg_p90"] < 1.0 and ignored["psi_err_deg_p90"] < 1.0


# ---------------------------------------------------------------- issue #23 item 5: keyframes
def _keyframe_folder(tmp_path: Path, sim: _Run, every: int = 12) -> Path:
    folder = tmp_path / "keyframes"
    folder.mkdir()
    for k in range(0, len(sim.frames), every):  # 12 Hz -> 1 Hz
        cv2.imwrite(str(folder / f"frame_{k:04d}.png"), cv2.cvtColor(sim.frames[k],
                    cv2.COLOR_RGB2BGR))  # fmt: skip
    return folder


def _flags(sim: _Run) -> list[str]:
    c = sim.camera
    return ["--fx", str(c.fx), "--fy", str(c.fy), "--cx", str(c.cx), "--cy", str(c.cy)]


def test_a_keyframe_recording_gets_a_gap_limit_from_its_rate_and_says_so(tmp_path, sim, capsys):
    folder = _keyframe_folder(tmp_path, sim)
    target = str(_target_png(tmp_path, sim))
    capsys.readouterr()
    summary, rows = _replay(tmp_path, str(folder), "--target", target, "--rate", "1",
                            *_flags(sim))  # fmt: skip
    first = capsys.readouterr().err.splitlines()[0]
    assert "max_gap_s 2.5 s (2.5 frame periods at the source's 1 Hz" in first, first
    assert summary["max_gap_s"] == 2.5 and summary["frames"] == 7
    assert summary["frames_ok"] >= 6, summary  # was 1 of 7: the others "bad input"
    assert all(r["message"] for r in rows if r["status"] not in ("ok", "arrived"))


def test_every_frame_without_a_state_says_why_and_is_counted(tmp_path, sim, capsys):
    folder = _keyframe_folder(tmp_path, sim)
    target = str(_target_png(tmp_path, sim))
    summary, rows = _replay(tmp_path, str(folder), "--target", target, "--rate", "1",
                            "--max-gap-s", "0.5", *_flags(sim), name="tight")  # fmt: skip
    refused = [r for r in rows if r["status"] == "bad input"]
    assert len(refused) >= 5 and all("frames were lost or the clock jumped" in r["message"]
                                     for r in refused)  # fmt: skip
    key = ("bad input: t = N s jumped N s past the previous frame (max_gap_s = N s): frames "
           "were lost or the clock jumped")  # fmt: skip
    assert summary["no_state_reasons"][key] == len(refused), summary["no_state_reasons"]


def test_a_run_with_no_state_exits_non_zero_naming_the_most_common_reason(tmp_path, sim, capsys):
    folder = _keyframe_folder(tmp_path, sim)
    noise = np.random.default_rng(1).integers(0, 255, sim.frames[0].shape, np.uint8)
    other = tmp_path / "elsewhere.png"  # a target that is not in the sequence
    cv2.imwrite(str(other), noise)
    capsys.readouterr()
    code = main(["replay", str(folder), "--target", str(other), "--rate", "1", *_flags(sim),
                 "--out", str(tmp_path / "o")])  # fmt: skip
    assert code == 2
    err = capsys.readouterr().err.strip().splitlines()
    assert err[-1].startswith("epihome: error: no frame of 7 gave a state estimate; the most "
                              "common reason (7 frames): not initialized: "), err[-1]  # fmt: skip
    summary = json.loads((tmp_path / "o" / "summary.json").read_text())
    assert summary["initialization_error"] and summary["frames_ok"] == 0


def test_frame_stamps_are_written_at_full_precision(tmp_path, sim):
    folder = _keyframe_folder(tmp_path, sim)
    stamps = [1311877820.525446 + k * 1.0 + 1e-6 * k for k in range(7)]
    times = tmp_path / "times.txt"
    times.write_text("".join(f"{t!r}\n" for t in stamps))
    summary, rows = _replay(tmp_path, str(folder), "--target", str(_target_png(tmp_path, sim)),
                            "--times", str(times), *_flags(sim), name="epoch")  # fmt: skip
    assert [float(r["t_s"]) for r in rows] == stamps  # was %.10g: 1311877821 for all
