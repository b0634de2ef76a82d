"""Closed loops: the stages wired together (ground truth now; perception in the loop later)."""

from epihome.sim.metrics import count_cusps, path_length, run_metrics
from epihome.sim.truth import (
    DEFAULT_DT,
    BatchResult,
    SimConfig,
    Trajectory,
    simulate_batch,
    simulate_truth,
)

__all__ = [
    "DEFAULT_DT",
    "BatchResult",
    "SimConfig",
    "Trajectory",
    "count_cusps",
    "path_length",
    "run_metrics",
    "simulate_batch",
    "simulate_truth",
]
