"""Logs in, the way users have them: CSV, NPZ, or the EMPS benchmark's .mat files.

A log is a fixed-period record of the input ``u`` and the measured position(s): ``q`` (or ``q1``)
for one joint, ``q1`` and ``q2`` for the full Furuta pendulum. Every problem (unreadable file,
missing column, NaN rows, uneven or decreasing time stamps, too few samples) raises one
:class:`LogError` naming the file and the problem; nothing is silently dropped.
"""

from __future__ import annotations

import csv
from pathlib import Path
from typing import NamedTuple

import numpy as np

__all__ = ["Log", "LogError", "load_log", "save_log_csv", "MIN_SAMPLES"]

MIN_SAMPLES = 50


class LogError(ValueError):
    """A log cannot be used; the message names the file and the problem."""


class Log(NamedTuple):
    """t (N,) [s], q (N, n_joints) [rad or m], u (N,) [N m or N], dt [s], source path."""

    t: np.ndarray
    q: np.ndarray
    u: np.ndarray
    dt: float
    source: str

    @property
    def joints(self) -> int:
        return self.q.shape[1]


def _columns_from_csv(path: Path) -> dict[str, np.ndarray]:
    try:
        with open(path, newline="") as fh:
            rows = list(csv.reader(fh))
    except (OSError, UnicodeDecodeError) as e:
        raise LogError(f"{path}: cannot read ({e})") from None
    if not rows:
        raise LogError(f"{path}: empty file")
    header = [h.strip() for h in rows[0]]
    if len(set(header)) != len(header):
        raise LogError(f"{path}: repeated column names in the header {header}")
    data = []
    for i, r in enumerate(rows[1:], start=2):
        if not r or all(not c.strip() for c in r):
            continue
        if len(r) != len(header):
            raise LogError(f"{path}: line {i} has {len(r)} fields, the header has {len(header)}")
        try:
            data.append([float(c) if c.strip() else float("nan") for c in r])
        except ValueError:
            raise LogError(f"{path}: line {i} has a value that is not a number: {r}") from None
    arr = np.array(data, dtype=float).reshape(-1, len(header))
    return {h: arr[:, j] for j, h in enumerate(header)}


def _columns_from_npz(path: Path) -> dict[str, np.ndarray]:
    try:
        with np.load(path, allow_pickle=False) as z:
            return {k: np.asarray(z[k], dtype=float).ravel() for k in z.files}
    except Exception as e:  # noqa: BLE001 - any unreadable archive
        raise LogError(f"{path}: cannot read as NPZ ({e})") from None


def _columns_from_mat(path: Path) -> dict[str, np.ndarray]:
    try:
        from scipy.io import loadmat
    except ImportError:
        raise LogError(f"{path}: reading .mat files needs scipy (pip install scipy)") from None
    try:
        d = loadmat(path)
    except Exception as e:  # noqa: BLE001
        raise LogError(f"{path}: cannot read as a MATLAB file ({e})") from None
    keys = {k for k in d if not k.startswith("__")}
    if {"qm", "vir", "gtau", "t"} <= keys:  # the EMPS benchmark: force = gtau * vir, position qm
        gtau = float(np.asarray(d["gtau"]).ravel()[0])
        return {
            "t": d["t"].ravel().astype(float),
            "q": d["qm"].ravel().astype(float),
            "u": gtau * d["vir"].ravel().astype(float),
        }
    return {k: np.asarray(d[k], dtype=float).ravel() for k in keys if np.asarray(d[k]).size > 1}


def load_log(path: str | Path, joints: int = 1) -> Log:
    """Read a log of one joint (``joints=1``: t, q or q1, u) or of the Furuta pendulum (2: t, q1, q2, u)."""
    path = Path(path)
    if not path.exists():
        raise LogError(f"{path}: no such file")
    suffix = path.suffix.lower()
    if suffix == ".csv":
        cols = _columns_from_csv(path)
    elif suffix == ".npz":
        cols = _columns_from_npz(path)
    elif suffix == ".mat":
        cols = _columns_from_mat(path)
    else:
        raise LogError(f"{path}: unknown log format {suffix!r} (use .csv, .npz or .mat)")
    if joints == 1:
        pos = ["q"] if "q" in cols else ["q1"] if "q1" in cols else None
        if pos is None:
            raise LogError(f"{path}: missing the position column 'q' (or 'q1'); columns are {sorted(cols)}")
    elif joints == 2:
        pos = ["q1", "q2"]
    else:
        raise LogError(f"a log has 1 or 2 position columns, not {joints!r}")
    for c in ["t", *pos, "u"]:
        if c not in cols:
            raise LogError(f"{path}: missing the column {c!r}; columns are {sorted(cols)}")
    n = {c: cols[c].shape[0] for c in ["t", *pos, "u"]}
    if len(set(n.values())) != 1:
        raise LogError(f"{path}: columns of different lengths {n}")
    t = cols["t"]
    q = np.stack([cols[c] for c in pos], axis=1)
    u = cols["u"]
    bad = ~(np.isfinite(t) & np.all(np.isfinite(q), axis=1) & np.isfinite(u))
    if bad.any():
        rows = np.nonzero(bad)[0]
        raise LogError(
            f"{path}: {rows.size} row(s) with NaN or missing values (first at sample {rows[0]}); "
            "fill or cut them before identifying"
        )
    if t.shape[0] < MIN_SAMPLES:
        raise LogError(f"{path}: only {t.shape[0]} samples; at least {MIN_SAMPLES} are needed")
    d = np.diff(t)
    if np.any(d <= 0):
        i = int(np.nonzero(d <= 0)[0][0])
        raise LogError(f"{path}: time stamps do not increase at sample {i + 1} (t = {t[i]:.9g} then {t[i + 1]:.9g})")
    dt = float(np.median(d))
    if np.max(np.abs(d - dt)) > 1e-3 * dt:
        i = int(np.argmax(np.abs(d - dt)))
        raise LogError(
            f"{path}: uneven sampling: step {d[i]:.6g} s at sample {i + 1} against the median {dt:.6g} s "
            "(a fixed sample period is needed)"
        )
    return Log(t=t, q=q, u=u, dt=dt, source=str(path))


def save_log_csv(path: str | Path, t: np.ndarray, q: np.ndarray, u: np.ndarray) -> None:
    """Write a log as CSV (``q`` (N,) -> column q; (N, 2) -> q1, q2)."""
    q = np.asarray(q)
    names = ["q"] if q.ndim == 1 else [f"q{i + 1}" for i in range(q.shape[1])]
    data = np.column_stack([t, q.reshape(len(t), -1), u])
    np.savetxt(path, data, delimiter=",", header=",".join(["t", *names, "u"]), comments="", fmt="%.12g")
