"""``--record FILE.mcap`` on ``simulate`` (points and images), and the guard that keeps a
failing log off the robot's command path (issue #12; node and sim-robot in test_ros_node)."""

from __future__ import annotations

import csv
import json
from pathlib import Path

import pytest

from epihome.cli import main
from epihome.io.mcap_log import GuardedRecorder


def _read(path: Path) -> tuple[dict[str, int], dict[str, bytes], dict[str, str]]:
    from mcap.reader import make_reader

    counts: dict[str, int] = {}
    first: dict[str, bytes] = {}
    schemas: dict[str, str] = {}
    with path.open("rb") as fh:
        for schema, channel, message in make_reader(fh).iter_messages():
            counts[channel.topic] = counts.get(channel.topic, 0) + 1
            first.setdefault(channel.topic, message.data)
            schemas[channel.topic] = schema.name if schema is not None else ""
    return counts, first, schemas


def _steps(out: Path) -> list[dict[str, str]]:
    with (out / "trajectory.csv").open() as fh:
        return list(csv.DictReader(fh))


@pytest.mark.parametrize("vision", ["points", "images"])
def test_simulate_record_has_every_channel_once_a_step(tmp_path, vision):
    out, rec = tmp_path / "run", tmp_path / "logs" / "run.mcap"
    start = "--start=-1,-3,-20" if vision == "points" else "--start=-0.4,-1.6,-10"
    args = ["simulate", start, "--vision", vision, "--duration", "2", "--out", str(out),
            "--record", str(rec)]  # fmt: skip
    assert main(args) == 0
    n = len(_steps(out))
    counts, first, schemas = _read(rec)
    expected = {"/epihome/state", "/epihome/cmd", "/epihome/status", "/pose/true", "/tf"}
    if vision == "images":
        expected |= {"/camera/image/compressed", "/camera/tracks", "/epihome/timing"}
        assert schemas["/camera/image/compressed"] == "foxglove.CompressedImage"
        assert schemas["/camera/tracks"] == "foxglove.ImageAnnotations"
    assert expected <= set(counts), counts
    assert all(counts[c] == n for c in expected - {"/tf"}), (counts, n)
    state = json.loads(first["/epihome/state"])
    assert {"rho_hat_m", "alpha_deg", "phi_deg", "sigma_pos_m", "n_inliers"} <= set(state)
    assert json.loads(first["/epihome/cmd"]).keys() >= {"v_m_s", "omega_rad_s"}


def test_record_is_refused_with_truth_and_on_a_folder(tmp_path, capsys):
    assert main(["simulate", "--start=-1,-3,-20", "--truth", "--record", "x.mcap",
                 "--out", str(tmp_path / "a")]) == 2  # fmt: skip
    assert "--record applies to" in capsys.readouterr().err
    assert main(["simulate", "--start=-1,-3,-20", "--record", str(tmp_path),
                 "--out", str(tmp_path / "b")]) == 2  # fmt: skip
    assert "is a folder" in capsys.readouterr().err


class _Broken:
    def __init__(self) -> None:
        self.calls = 0

    def step(self, *args: object) -> None:
        self.calls += 1
        raise ValueError("bad value")


def test_guarded_recorder_drops_a_failing_log_and_says_why():
    broken = _Broken()
    guard = GuardedRecorder(broken)
    guard("step", 1.0)  # does not raise
    guard("step", 2.0)
    assert broken.calls == 1 and guard.recorder is None
    assert guard.error == "recording stopped: ValueError: bad value"
    quiet = GuardedRecorder()
    quiet("step", 1.0)
    assert quiet.error == ""


def test_image_run_logs_the_virtual_points(tmp_path, world):
    # the controller's FrameInfo carries where the virtual camera sees the live tracks; the
    # log's /camera/tracks gets them as a fourth (blue) point set
    import math

    import numpy as np
    from test_io_mcap_log import VIRTUAL_RGBA, read, vec

    from epihome.io.mcap_log import McapRecorder
    from epihome.pipeline.homing import HomingConfig
    from epihome.pipeline.image_homing import ImageHomingController

    target = world.render((0.0, 0.0, 0.0))
    poses = [(-0.4 + 0.01 * k, -1.6 + 0.02 * k, math.radians(-10)) for k in range(4)]
    path = tmp_path / "run.mcap"
    with (
        ImageHomingController(world.camera, HomingConfig()) as ctl,
        McapRecorder(path, camera=world.camera) as rec,
    ):
        ctl.initialize(target, world.render(poses[0]), 0.0)
        for k, pose in enumerate(poses):
            img = world.render(pose)
            cmd = ctl.step(img, k / 12)
            info = ctl.last_frame
            assert info.virtual_uv is not None and np.isfinite(info.virtual_uv).all()
            assert 20 <= len(info.virtual_uv) <= info.n_tracked
            rec.step(k / 12, cmd, frame=info, image=img)
    last = read(path)["/camera/tracks"]["messages"][-1]
    sets = {tuple(np.round(vec(a["outline_color"], "rgba"), 6)): a for a in last["points"]}
    virtual = sets[tuple(np.round(VIRTUAL_RGBA, 6))]
    assert len(virtual["points"]) == len(info.virtual_uv)
