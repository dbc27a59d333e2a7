"""Logs in, the way users have them: CSV, NPZ, the EMPS benchmark's .mat files, or arrays.

A log is a fixed-period record of the input ``u`` and the measured position(s): ``q`` (or ``q1``)
for one joint, ``q1`` and ``q2`` for the full Furuta pendulum. CSV headers are matched without
regard to case, lines starting with ``#`` are comments, and the delimiter (comma, semicolon, tab
or spaces) is sniffed. Other column names are mapped with ``columns`` ({"t": "time_s",
"q": "theta"}, each optionally scaled: "theta*0.001"). Arrays and mappings (a dict, an NPZ file, a
pandas DataFrame: anything indexed by column name) become logs through :meth:`Log.from_arrays`
and :meth:`Log.from_mapping`. Every problem (unreadable file, missing column, NaN rows, uneven or
decreasing time stamps, too few samples) raises one :class:`LogError` naming the source and the
problem; nothing is silently dropped.
"""

from __future__ import annotations

import csv
import io
from collections.abc import Mapping
from pathlib import Path
from typing import Any, NamedTuple

import numpy as np

__all__ = [
    "Log",
    "LogError",
    "load_log",
    "join_logs",
    "torque_from_voltage",
    "save_log_csv",
    "parse_columns",
    "MIN_SAMPLES",
]

MIN_SAMPLES = 50


class LogError(ValueError):
    """A log cannot be used; the message names the file and the problem."""


def _position_names(cols: Mapping[str, Any], joints: int, source: str) -> list[str]:
    if joints == 1:
        for pos in (["q"], ["q1"]):
            if pos[0] in cols:
                return pos
        raise LogError(f"{source}: missing the position column 'q' (or 'q1'); columns are {sorted(cols)}")
    if joints == 2:
        return ["q1", "q2"]
    raise LogError(f"a log has 1 or 2 position columns, not {joints!r}")


class Log(NamedTuple):
    """t (N,) [s], q (N, n_joints) [rad or m], u (N,) [N m or N], dt [s], source path; ``breaks``,
    for several experiments joined into one log (:func:`join_logs`), the first sample of each one
    after the first (a window of a fit never spans a break), and ``parts`` their sources;
    ``joint``, the joint's kind where the file's format names it ('prismatic' for the EMPS
    benchmark's .mat files: m and N), else None (a joint model's fit then takes its units from it
    when the model's own kind is 'rotary or prismatic')."""

    t: np.ndarray
    q: np.ndarray
    u: np.ndarray
    dt: float
    source: str
    breaks: tuple[int, ...] = ()
    parts: tuple[str, ...] = ()
    joint: str | None = None

    @property
    def joints(self) -> int:
        return self.q.shape[1]

    @property
    def segments(self) -> list[tuple[int, int]]:
        """The experiments of the log as sample ranges [begin, end): one for a single log."""
        edges = [0, *(b for b in self.breaks if 0 < b < self.t.size), self.t.size]
        return list(zip(edges[:-1], edges[1:]))

    @property
    def sources(self) -> list[str]:
        """The files (or labels) of the experiments, one per :attr:`segments`."""
        return list(self.parts) if self.parts else [self.source]

    @classmethod
    def from_arrays(cls, t, q, u, source: str = "arrays") -> Log:
        """A checked log from t (N,) [s], q (N,) or (N, n_joints) and u (N,)."""
        t, u = np.asarray(t, dtype=float).ravel(), np.asarray(u, dtype=float).ravel()
        q = np.asarray(q, dtype=float)
        q = q[:, None] if q.ndim == 1 else q
        if q.ndim != 2 or q.shape[1] not in (1, 2):
            raise LogError(f"{source}: q must have shape (N,), (N, 1) or (N, 2), got {q.shape}")
        n = {"t": t.shape[0], "q": q.shape[0], "u": u.shape[0]}
        if len(set(n.values())) != 1:
            raise LogError(f"{source}: columns of different lengths {n}")
        bad = ~(np.isfinite(t) & np.all(np.isfinite(q), axis=1) & np.isfinite(u))
        if bad.any():
            rows = np.nonzero(bad)[0]
            raise LogError(
                f"{source}: {rows.size} row(s) with NaN or missing values (first at sample {rows[0]}); "
                "fill or cut them before identifying"
            )
        if t.shape[0] < MIN_SAMPLES:
            raise LogError(f"{source}: only {t.shape[0]} samples; at least {MIN_SAMPLES} are needed")
        d = np.diff(t)
        if np.any(d <= 0):
            i = int(np.nonzero(d <= 0)[0][0])
            raise LogError(
                f"{source}: time stamps do not increase at sample {i + 1} (t = {t[i]:.9g} then {t[i + 1]:.9g})"
            )
        dt = float(np.median(d))
        if np.max(np.abs(d - dt)) > 1e-3 * dt:
            i = int(np.argmax(np.abs(d - dt)))
            raise LogError(
                f"{source}: uneven sampling: step {d[i]:.6g} s at sample {i + 1} against the median {dt:.6g} s "
                "(a fixed sample period is needed)"
            )
        return cls(t=t, q=q, u=u, dt=dt, source=source)

    @classmethod
    def from_mapping(
        cls,
        data: Mapping[str, Any],
        joints: int = 1,
        columns: Mapping[str, str] | None = None,
        source: str = "mapping",
    ) -> Log:
        """A log from columns by name (a dict, an NPZ, a pandas DataFrame, ...).

        ``columns`` maps the log's names (t, q or q1[, q2], u) to the data's, each optionally
        followed by ``*SCALE`` ("theta*0.001"); names are matched without regard to case.
        """
        cols = _renamed(data, columns or {}, source)
        pos = _position_names(cols, joints, source)
        for c in ["t", *pos, "u"]:
            if c not in cols:
                raise LogError(f"{source}: missing the column {c!r}; columns are {sorted(cols)}")
        return cls.from_arrays(cols["t"], np.stack([cols[c] for c in pos], axis=1), cols["u"], source)


def parse_columns(text: str) -> dict[str, str]:
    """'t=time_s,q=theta*0.001,u=torque' -> {"t": "time_s", "q": "theta*0.001", "u": "torque"}."""
    out = {}
    for part in (p.strip() for p in text.split(",") if p.strip()):
        name, sep, col = part.partition("=")
        if not sep or not name.strip() or not col.strip():
            raise LogError(f"--columns entries are NAME=COLUMN[*SCALE], got {part!r}")
        name = name.strip().lower()
        if name not in ("t", "q", "q1", "q2", "u"):
            raise LogError(f"--columns: unknown log column {name!r}; the log's columns are t, q (or q1, q2), u")
        out[name] = col.strip()
    return out


def _renamed(data: Mapping[str, Any], columns: Mapping[str, str], source: str) -> dict[str, np.ndarray]:
    """The data's columns under the log's names: lower-cased, then ``columns`` applied."""
    by_lower: dict[str, Any] = {}
    for k in data.keys():
        key = str(k).strip().lower()
        if key in by_lower:
            raise LogError(f"{source}: the columns {k!r} and another differ only in case")
        by_lower[key] = k
    out = {key: np.asarray(data[k], dtype=float).ravel() for key, k in by_lower.items()}
    for name, spec in columns.items():
        col, _, scale = spec.partition("*")
        col = col.strip().lower()
        if col not in by_lower:
            raise LogError(f"{source}: --columns names {spec!r}, but the columns are {sorted(by_lower)}")
        try:
            factor = float(scale) if scale else 1.0
        except ValueError:
            raise LogError(f"{source}: --columns {name}={spec}: the scale {scale!r} is not a number") from None
        out[name] = out[col] * factor
    return out


def _columns_from_csv(path: Path) -> dict[str, np.ndarray]:
    try:
        text = path.read_text()
    except (OSError, UnicodeDecodeError) as e:
        raise LogError(f"{path}: cannot read ({e})") from None
    lines = [ln for ln in text.splitlines() if ln.strip() and not ln.lstrip().startswith("#")]
    if not lines:
        raise LogError(f"{path}: empty file")
    try:
        dialect: Any = csv.Sniffer().sniff("\n".join(lines[:20]), delimiters=",;\t ")
    except csv.Error:
        dialect = csv.excel
    rows = list(csv.reader(io.StringIO("\n".join(lines)), dialect))
    if dialect.delimiter == " ":
        rows = [[c for c in r if c.strip()] for r in rows]
    header = [h.strip() for h in rows[0]]
    if len(set(header)) != len(header):
        raise LogError(f"{path}: repeated column names in the header {header}")
    data = []
    for i, r in enumerate(rows[1:], start=2):
        if len(r) != len(header):
            raise LogError(f"{path}: data line {i} has {len(r)} fields, the header has {len(header)}")
        try:
            data.append([float(c) if c.strip() else float("nan") for c in r])
        except ValueError:
            raise LogError(f"{path}: data line {i} has a value that is not a number: {r}") from None
    arr = np.array(data, dtype=float).reshape(-1, len(header))
    return {h: arr[:, j] for j, h in enumerate(header)}


def _columns_from_npz(path: Path) -> dict[str, np.ndarray]:
    try:
        with np.load(path, allow_pickle=False) as z:
            return {k: np.asarray(z[k], dtype=float).ravel() for k in z.files}
    except Exception as e:  # noqa: BLE001 - any unreadable archive
        raise LogError(f"{path}: cannot read as NPZ ({e})") from None


def _increasing(x: np.ndarray) -> bool:
    return x.size > 1 and bool(np.all(np.diff(x) > 0))


def _matrix_columns(name: str, a: np.ndarray, out: dict[str, np.ndarray]) -> None:
    """A (k, N) or (N, k) matrix of k signals as columns NAME_1 .. NAME_k (MATLAB's numbering; the
    long side is time); QUARC's To File writes time as its first row, which then is also ``t``."""
    rows = a if a.shape[0] < a.shape[1] else a.T
    for i, row in enumerate(rows, start=1):
        out[f"{name}_{i}"] = np.asarray(row, dtype=float)
    if "t" not in out and _increasing(rows[0]):
        out["t"] = np.asarray(rows[0], dtype=float)


def _mat_variable(name: str, v: Any, out: dict[str, np.ndarray]) -> None:
    """The columns of one MATLAB variable: a vector as itself, a matrix by :func:`_matrix_columns`,
    a Simulink "structure with time" (``time``, ``signals.values``) as NAME_1 .. NAME_k and ``t``."""
    if hasattr(v, "_fieldnames"):  # a struct (loadmat's struct_as_record=False)
        signals = getattr(v, "signals", None)
        values = getattr(signals, "values", None) if signals is not None else None
        time = getattr(v, "time", None)
        if values is None:
            return
        values = np.asarray(values, dtype=float)
        values = values[:, None] if values.ndim == 1 else values
        for i in range(values.shape[1]):
            out[f"{name}_{i + 1}"] = values[:, i]
        if time is not None and np.asarray(time).size == values.shape[0] and "t" not in out:
            out["t"] = np.asarray(time, dtype=float).ravel()
        return
    a = np.asarray(v)
    if a.dtype.kind not in "biuf" or a.size < 2:
        return
    if a.ndim == 2 and min(a.shape) > 1:
        _matrix_columns(name, a.astype(float), out)
    else:
        out[name] = a.astype(float).ravel()


EMPS_KEYS = frozenset({"qm", "vir", "gtau", "t"})
"""The variables by which a .mat file is recognised as the EMPS benchmark's (a prismatic drive)."""


def _columns_from_mat(path: Path) -> tuple[dict[str, np.ndarray], str | None]:
    """The file's columns, and the joint's kind where the file is the EMPS benchmark's (prismatic)."""
    try:
        from scipy.io import loadmat
    except ImportError:
        raise LogError(f"{path}: reading .mat files needs scipy (pip install 'idapbc-jax[mat]')") from None
    try:
        d = loadmat(path, squeeze_me=True, struct_as_record=False)
    except Exception as e:  # noqa: BLE001
        raise LogError(f"{path}: cannot read as a MATLAB file ({e})") from None
    keys = sorted(k for k in d if not k.startswith("__"))
    if EMPS_KEYS <= set(keys):  # the EMPS benchmark: force = gtau * vir, position qm
        gtau = float(np.asarray(d["gtau"]).ravel()[0])
        return {
            "t": np.asarray(d["t"], dtype=float).ravel(),
            "q": np.asarray(d["qm"], dtype=float).ravel(),
            "u": gtau * np.asarray(d["vir"], dtype=float).ravel(),
        }, "prismatic"
    out: dict[str, np.ndarray] = {}
    for k in (k for k in keys if k in ("t", "time")):  # a time vector of its own comes first
        _mat_variable("t", d[k], out)
    for k in keys:
        if k not in ("t", "time"):
            _mat_variable(k, d[k], out)
    return out, None


def _columns_from_tdms(path: Path) -> dict[str, np.ndarray]:
    """A LabVIEW TDMS file's channels, each as its name and as GROUP/NAME; ``t`` from a waveform
    channel's timing (wf_increment) where no channel is called t."""
    try:
        from nptdms import TdmsFile
    except ImportError:
        raise LogError(f"{path}: reading .tdms files needs npTDMS (pip install 'idapbc-jax[tdms]')") from None
    try:
        f = TdmsFile.read(path)
    except Exception as e:  # noqa: BLE001 - any unreadable file
        raise LogError(f"{path}: cannot read as TDMS ({e})") from None
    out: dict[str, np.ndarray] = {}
    names: dict[str, int] = {}
    channels = [c for g in f.groups() for c in g.channels()]
    for c in channels:
        names[c.name.strip().lower()] = names.get(c.name.strip().lower(), 0) + 1
    time = None
    for g in f.groups():
        for c in g.channels():
            data = np.asarray(c[:])
            if data.dtype.kind not in "biuf" or data.size < 2:
                continue
            out[f"{g.name}/{c.name}"] = data.astype(float)
            if names[c.name.strip().lower()] == 1:  # a name in one group only is also its own column
                out[c.name] = data.astype(float)
            if time is None and "wf_increment" in c.properties:
                try:
                    time = np.asarray(c.time_track(), dtype=float)
                except Exception:  # noqa: BLE001 - no usable timing: the log names its time column
                    time = None
    if time is not None and not any(k.strip().lower() == "t" for k in out):
        out["t"] = time
    if not out:
        raise LogError(f"{path}: no numeric channel in the TDMS file")
    return out


def load_log(path: str | Path, joints: int = 1, columns: Mapping[str, str] | None = None) -> Log:
    """Read a log of one joint (``joints=1``: t, q or q1, u) or of the Furuta pendulum (2: t, q1, q2,
    u) from .csv, .npz, .mat or .tdms; ``columns`` maps other names (see :meth:`Log.from_mapping`).

    The columns of each format: CSV its header; NPZ its arrays; a MATLAB file its vectors by
    name, each matrix of k signals as NAME_1 .. NAME_k (QUARC's To File: time is row 1, and then
    also ``t``), a Simulink "structure with time" as NAME_1 .. NAME_k of its ``signals.values`` and
    ``t`` of its ``time``, and the EMPS benchmark's file by its own keys; a LabVIEW TDMS file (the
    ``tdms`` extra, npTDMS) its channels by name and by GROUP/NAME, and ``t`` from a waveform
    channel's timing."""
    path = Path(path)
    if not path.exists():
        raise LogError(f"{path}: no such file")
    suffix = path.suffix.lower()
    joint: str | None = None
    if suffix == ".csv":
        cols = _columns_from_csv(path)
    elif suffix == ".npz":
        cols = _columns_from_npz(path)
    elif suffix == ".mat":
        cols, joint = _columns_from_mat(path)
    elif suffix == ".tdms":
        cols = _columns_from_tdms(path)
    else:
        raise LogError(f"{path}: unknown log format {suffix!r} (use .csv, .npz, .mat or .tdms)")
    log = Log.from_mapping(cols, joints, columns, str(path))
    return log if joint is None else log._replace(joint=joint)


_JOINED = " + "


def torque_from_voltage(log: Log, motor) -> Log:
    """The log with its input u, a voltage [V] (what a voltage-driven rig's driver logs), as the
    torque command g·V [N m] of the motor that drove it, g = n kt / R
    (:attr:`idapbc_jax.Motor.torque_per_volt`): the input the models take. The back-EMF is not in
    it: a model of the rig with that motor (``FurutaModel.of(System(..., motor=motor))``) feels it.
    """
    return log._replace(u=np.asarray(log.u, dtype=float) * float(motor.torque_per_volt))


def join_logs(logs) -> Log:
    """Several experiments on one rig as one log whose fit windows never cross from one into the
    next: the samples are concatenated, each experiment's time continuing one sample period after
    the previous one's end, and :attr:`Log.breaks` marks where each begins.

    **Arguments:** ``logs``, a sequence of :class:`Log` (a single one is returned as it is).
    **Returns:** a :class:`Log` with ``source`` the experiments' sources joined by " + ", and
    ``joint`` theirs where they agree (else None).
    **Raises:** :class:`LogError` if the logs differ in their position columns or sample period
    (more than 0.1 %), or a log is itself already joined.
    """
    logs = list(logs)
    if not logs:
        raise LogError("no log given")
    if len(logs) == 1:
        return logs[0]
    first = logs[0]
    for lg in logs[1:]:
        if lg.joints != first.joints:
            raise LogError(
                f"{lg.source}: {lg.joints} position column(s), {first.source} has {first.joints}: one rig, one model"
            )
        if abs(lg.dt - first.dt) > 1e-3 * first.dt:
            raise LogError(
                f"{lg.source}: sample period {lg.dt:.6g} s, {first.source} has {first.dt:.6g} s: logs fitted "
                "together need one sample period (resample them first)"
            )
    if any(lg.breaks for lg in logs):
        raise LogError("join single logs, not logs already joined")
    dt = first.dt
    t, breaks, offset, count = [], [], 0.0, 0
    for lg in logs:
        if count:
            breaks.append(count)
        t.append(lg.t - lg.t[0] + offset)
        offset = float(t[-1][-1]) + dt
        count += lg.t.size
    return Log(
        t=np.concatenate(t),
        q=np.concatenate([lg.q for lg in logs]),
        u=np.concatenate([lg.u for lg in logs]),
        dt=dt,
        source=_JOINED.join(lg.source for lg in logs),
        breaks=tuple(breaks),
        parts=tuple(lg.source for lg in logs),
        joint=first.joint if all(lg.joint == first.joint for lg in logs) else None,
    )


def save_log_csv(path: str | Path, t: np.ndarray, q: np.ndarray, u: np.ndarray) -> None:
    """Write a log as CSV (``q`` (N,) -> column q; (N, 2) -> q1, q2)."""
    q = np.asarray(q)
    names = ["q"] if q.ndim == 1 else [f"q{i + 1}" for i in range(q.shape[1])]
    data = np.column_stack([t, q.reshape(len(t), -1), u])
    np.savetxt(path, data, delimiter=",", header=",".join(["t", *names, "u"]), comments="", fmt="%.12g")
