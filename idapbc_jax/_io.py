"""Files at the edge: CSV tables, JSON and figures, and what kind of result a JSON document is."""

from __future__ import annotations

import dataclasses
import json
import math
from collections.abc import Mapping
from pathlib import Path
from typing import Any

import numpy as np

from ._params import ParameterError

__all__ = [
    "write_table_csv",
    "read_table_csv",
    "json_ready",
    "write_json",
    "read_json",
    "save_figure",
    "ResultError",
    "result_kind",
    "kind_text",
    "same_values",
]

_CONFIG_TABLES = ("rig", "friction", "model_friction", "model_rig", "gains", "experiment")


class ResultError(ParameterError):
    """A result file cannot be read as the result asked for (another kind of file, a missing
    entry); the message is one line naming the file and what it is."""


def result_kind(doc: Any) -> str:
    """What an idapbc JSON document is, by its ``kind`` entry or, in files written before there
    was one, by its shape, then by the command of its ``provenance``.

    **Arguments:** ``doc``, a parsed JSON document.

    **Returns:** ``"identify"`` (identify's result.json), ``"tune"`` (tune's result.json),
    ``"doa"`` (doa's summary.json), ``"comparison"`` (identify's comparison.json), ``"config"`` (the tables of a configuration, bare or under
    ``config`` alone), another command's name (from ``provenance.command``: ``"simulate"``, ...),
    ``"unknown"``, or ``"not an object"``.
    """
    if not isinstance(doc, Mapping):
        return "not an object"
    kind = doc.get("kind")
    if isinstance(kind, str):
        return kind
    params, gains = doc.get("params"), doc.get("gains")
    if isinstance(params, Mapping) and "friction_model" in doc:
        return "identify"
    if isinstance(gains, Mapping) and "tuned" in gains and "initial" in gains:
        return "tune"
    if "fraction_converged" in doc and "lyapunov_level" in doc:
        return "doa"
    if "criteria" in doc and "labels" in doc and "best" in doc:
        return "comparison"
    prov = doc.get("provenance")
    if isinstance(prov, Mapping) and isinstance(prov.get("command"), str):
        return str(prov["command"])
    if doc and (set(doc) <= set(_CONFIG_TABLES) or set(doc) == {"config"}):
        return "config"
    return "unknown"


def kind_text(kind: str) -> str:
    """:func:`result_kind`'s answer in words ("a result of idapbc tune", "a configuration")."""
    if kind == "config":
        return "a configuration"
    if kind in ("unknown", "not an object"):
        return "not a result file of idapbc"
    if kind == "comparison":
        return "the model comparison of idapbc identify (comparison.json)"
    return f"a result of idapbc {kind}"


def read_json(path: str | Path, error: type[ParameterError] = ResultError) -> Any:
    """The parsed JSON document of ``path``; a file that cannot be read or parsed raises ``error``
    with one line."""
    try:
        return json.loads(Path(path).read_text())
    except OSError as e:
        raise error(f"{path}: cannot read ({e.strerror or e})") from None
    except json.JSONDecodeError as e:
        raise error(f"{path}: not JSON ({e})") from None


def same_values(a: Any, b: Any) -> bool:
    """Whether two values hold the same numbers: dataclasses field by field, mappings key by key,
    sequences (lists and tuples alike) item by item, arrays by shape and value, numbers by value
    with NaN equal to NaN and None equal to NaN (JSON writes non-finite numbers as null)."""
    if a is b:
        return True
    if dataclasses.is_dataclass(a) and not isinstance(a, type):
        return type(a) is type(b) and all(
            same_values(getattr(a, f.name), getattr(b, f.name)) for f in dataclasses.fields(a) if f.compare
        )
    if isinstance(a, Mapping) or isinstance(b, Mapping):
        if not (isinstance(a, Mapping) and isinstance(b, Mapping)) or set(a) != set(b):
            return False
        return all(same_values(a[k], b[k]) for k in a)
    if isinstance(a, str) or isinstance(b, str):
        return a == b
    if isinstance(a, list | tuple) and isinstance(b, list | tuple):
        return len(a) == len(b) and all(same_values(x, y) for x, y in zip(a, b))
    if a is None or b is None:
        other = b if a is None else a
        return other is None or (_is_number(other) and math.isnan(float(other)))
    if _is_number(a) and _is_number(b):
        fa, fb = float(a), float(b)
        return fa == fb or (math.isnan(fa) and math.isnan(fb))
    if hasattr(a, "shape") and hasattr(b, "shape"):
        x, y = np.asarray(a), np.asarray(b)
        if x.shape != y.shape:
            return False
        if x.dtype.kind in "fc" or y.dtype.kind in "fc":
            return bool(np.array_equal(x, y, equal_nan=True))
        return bool(np.array_equal(x, y))
    return bool(a == b)


def _is_number(v: Any) -> bool:
    if isinstance(v, bool | int | float | np.number | np.bool_):
        return True
    return hasattr(v, "shape") and getattr(v, "shape", None) == () and np.asarray(v).dtype.kind in "biuf"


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
