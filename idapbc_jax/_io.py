"""Files at the edge: CSV tables, JSON and figures."""

from __future__ import annotations

import json
import math
from pathlib import Path

import numpy as np

__all__ = ["write_table_csv", "read_table_csv", "json_ready", "write_json", "save_figure"]


def write_table_csv(path: str | Path, columns: dict[str, np.ndarray], order: tuple[str, ...]) -> None:
    """Write equally long 1-D columns with a header row in the given order."""
    data = np.column_stack([np.asarray(columns[k], dtype=float) for k in order])
    path = Path(path)
    path.parent.mkdir(parents=True, exist_ok=True)
    np.savetxt(path, data, delimiter=",", header=",".join(order), comments="", fmt="%.12g")


def read_table_csv(path: str | Path) -> dict[str, np.ndarray]:
    """Read a CSV written by :func:`write_table_csv` into columns."""
    with open(path) as fh:
        header = fh.readline().strip().split(",")
    data = np.loadtxt(path, delimiter=",", skiprows=1, ndmin=2)
    return {name: data[:, i] for i, name in enumerate(header)}


def json_ready(obj):
    """``obj`` with numpy scalars and arrays as Python values and non-finite floats as None."""
    if isinstance(obj, dict):
        return {k: json_ready(v) for k, v in obj.items()}
    if isinstance(obj, (list, tuple)):
        return [json_ready(v) for v in obj]
    if isinstance(obj, (np.floating, float)):
        v = float(obj)
        return v if math.isfinite(v) else None
    if isinstance(obj, (np.integer,)):
        return int(obj)
    if isinstance(obj, np.bool_):
        return bool(obj)
    if isinstance(obj, np.ndarray):
        return json_ready(obj.tolist())
    return obj


def write_json(path: str | Path, obj) -> None:
    """Write JSON; non-finite floats become null (JSON has no NaN)."""
    path = Path(path)
    path.parent.mkdir(parents=True, exist_ok=True)
    path.write_text(json.dumps(json_ready(obj), indent=2) + "\n")


def save_figure(fig, path: str | Path, dpi: int = 110) -> Path:
    """Save a matplotlib ``Figure`` as PNG (folders created) and return the path."""
    path = Path(path)
    path.parent.mkdir(parents=True, exist_ok=True)
    fig.savefig(path, dpi=dpi)
    return path
