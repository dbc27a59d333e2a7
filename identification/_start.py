"""Starting values of a fit from the log alone: the reading resolution, local velocities and an
IDIM-style linear least-squares guess of J, fv, fc and the offset."""

from __future__ import annotations

import numpy as np

from ._logs import Log

__all__ = ["position_resolution", "local_velocity", "initial_guess"]


def position_resolution(q: np.ndarray) -> float:
    """Smallest non-zero step between consecutive readings (the encoder's resolution, if quantised)."""
    d = np.abs(np.diff(q))
    d = d[d > 1e-15]
    return float(d.min()) if d.size else 0.0


def local_velocity(q: np.ndarray, dt: float, idx: np.ndarray, half: int = 4) -> np.ndarray:
    """Velocity at samples idx by a least-squares quadratic through ±half samples."""
    out = np.zeros((idx.size, q.shape[1]))
    n = q.shape[0]
    for i, k in enumerate(idx):
        lo, hi = max(0, k - half), min(n, k + half + 1)
        tt = (np.arange(lo, hi) - k) * dt
        for j in range(q.shape[1]):
            c = np.polyfit(tt, q[lo:hi, j], 2)
            out[i, j] = c[1]
    return out


def initial_guess(log: Log) -> dict[str, float]:
    """IDIM-style linear least squares on smoothed velocity/acceleration of the first joint:
    u = J q̈ + fv q̇ + fc sign(q̇) + offset; σ0 from fc and a presliding of ~10 resolution steps."""
    q = log.q[:, 0]
    k = 7
    n = q.size
    v = np.zeros(n)
    a = np.zeros(n)
    tt = (np.arange(-k, k + 1)) * log.dt
    V = np.vander(tt, 3)
    pinv = np.linalg.pinv(V)
    for i in range(k, n - k):
        c = pinv @ q[i - k : i + k + 1]
        v[i], a[i] = c[1], 2 * c[0]
    sel = np.arange(k, n - k)
    moving = np.abs(v[sel]) > 1e-3 * np.abs(v).max()
    sel = sel[moving]
    A = np.column_stack([a[sel], v[sel], np.sign(v[sel]), np.ones(sel.size)])
    coef, *_ = np.linalg.lstsq(A, log.u[sel], rcond=None)
    J, fv, fc, off = coef
    J = abs(J) if abs(J) > 0 else 1.0
    fv = max(fv, 1e-3 * abs(fc) + 1e-12)
    fc = max(abs(fc), 1e-3 * np.abs(log.u).max())
    res = position_resolution(q)
    disp = 10 * res if res > 0 else 1e-3 * max(np.ptp(q), 1e-9)
    return {"inertia": float(J), "fv": float(fv), "fc": float(fc), "offset": float(off), "sigma0": float(fc / disp)}
