"""Writing runs to disk: ``trajectory.csv`` and ``summary.json``."""

from __future__ import annotations

import json
import math
from pathlib import Path
from typing import Any

import numpy as np
from numpy.typing import NDArray


def write_csv(path: str | Path, columns: dict[str, NDArray]) -> Path:
    """One row per step, a header naming each column (units in the names)."""
    path = Path(path)
    names = list(columns)
    data = np.column_stack([np.asarray(columns[n], dtype=float) for n in names])
    np.savetxt(path, data, delimiter=",", header=",".join(names), comments="", fmt="%.10g")
    return path


def read_csv(path: str | Path) -> dict[str, NDArray]:
    """Inverse of :func:`write_csv`."""
    data = np.genfromtxt(path, delimiter=",", names=True)
    return {n: np.asarray(data[n]) for n in data.dtype.names}


def to_jsonable(obj: Any) -> Any:
    """NumPy scalars/arrays to Python; non-finite floats to ``None`` (valid JSON)."""
    if isinstance(obj, dict):
        return {str(k): to_jsonable(v) for k, v in obj.items()}
    if isinstance(obj, list | tuple):
        return [to_jsonable(v) for v in obj]
    if isinstance(obj, np.ndarray):
        return to_jsonable(obj.tolist())
    if isinstance(obj, np.bool_):
        return bool(obj)
    if isinstance(obj, np.integer):
        return int(obj)
    if isinstance(obj, float | np.floating):
        return float(obj) if math.isfinite(obj) else None
    return obj


def write_json(path: str | Path, obj: Any) -> Path:
    path = Path(path)
    path.write_text(json.dumps(to_jsonable(obj), indent=2) + "\n")
    return path
