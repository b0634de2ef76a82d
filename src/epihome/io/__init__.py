"""Recordings in and out: run files (``trajectory.csv``, ``summary.json``), image and odometry
sources for replay (bags, MCAP, video, folders), the robot's measured motion, ground-truth
trajectories (KITTI, TUM, CSV) and the MCAP log of a run (Foxglove schemas)."""

from epihome.io.files import read_csv, to_jsonable, write_csv, write_json

__all__ = ["read_csv", "to_jsonable", "write_csv", "write_json"]
