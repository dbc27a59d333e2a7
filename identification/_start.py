"""Starting values of a fit from the log alone, built so that none can be absurd.

1. **Filtered derivatives.** q̇ and q̈ from a least-squares quadratic through ±k samples
   (a Savitzky–Golay filter), k set by the sample period (about ``SMOOTHING_S`` seconds) and
   widened until the noise it passes into q̈ is small.
2. **IDIM-LS** (the inverse dynamic model by linear least squares, the method of the EMPS
   benchmark) on the samples that clearly move::

       u = J q̈ + fv q̇ + fc sign(q̇) + offset

3. **σ0 from the presliding.** The bristle force along the log, F = u − J q̈ − fv q̇ − offset,
   behaves as a spring while |F| < fc/2 (the Dahl slope dz/dx = 1 ∓ σ0 z/fc stays within
   [0.5, 1.5]): along each such run F ≈ σ0 x + d_run, and σ0 is the pooled within-run slope
   (measured within 10 % on the study's logs, a little low). When the log shows no presliding
   (no run of 2k samples that moves by 5 resolutions), σ0 is a physically bounded guess instead: the
   presliding displacement fc/σ0 at the geometric mean of 3 reading resolutions and 1 % of the
   motion's span (the decades the fit then compares reach both).

The fit then compares σ0 values about this start and keeps the best: over
:data:`SIGMA0_DECADES` for a guess, over :data:`SIGMA0_DECADES_PRESLIDING` for an estimate.
"""

from __future__ import annotations

import math
from typing import NamedTuple

import numpy as np

from ._logs import Log
from ._noise import MeasurementNoise, measurement_noise

__all__ = [
    "position_resolution",
    "smoothed_derivatives",
    "local_velocity",
    "initial_guess",
    "Start",
    "SIGMA0_DECADES",
    "SIGMA0_DECADES_PRESLIDING",
    "SMOOTHING_S",
]

SMOOTHING_S = 0.01
"""Half-width [s] of the derivative filter before it is widened for noise."""
SIGMA0_DECADES = (-2.0, 2.0)
"""Decades of σ0 about a bounded guess that the fit compares (four values per decade) before it iterates."""
SIGMA0_DECADES_PRESLIDING = (-0.25, 0.25)
"""The same about a presliding estimate."""


def position_resolution(q: np.ndarray) -> float:
    """The smallest displacement the readings q (N,) show (:attr:`MeasurementNoise.resolution`)."""
    return measurement_noise(q).resolution


def _half_width(n: int, dt: float, noise_std: float, span_acc: float) -> int:
    k = max(3, int(round(SMOOTHING_S / dt)))
    # std of q̈ from a quadratic through m = 2k+1 points ≈ 2·√180·σ/(m^2.5 dt²); keep it under 2 % of q̈'s scale
    while k < n // 8:
        m = 2 * k + 1
        if 2 * math.sqrt(180) * noise_std / (m**2.5 * dt**2) <= 0.02 * max(span_acc, 1e-300):
            break
        k = int(k * 1.5) + 1
    return min(k, max(3, n // 8))


def smoothed_derivatives(q: np.ndarray, dt: float, k: int) -> tuple[np.ndarray, np.ndarray, np.ndarray]:
    """(q, q̇, q̈) (N,) from a least-squares quadratic through ±k samples (NaN within k of the ends)."""
    n = q.size
    tt = np.arange(-k, k + 1) * dt
    pinv = np.linalg.pinv(np.vander(tt, 3))  # rows: c2, c1, c0
    out = np.full((3, n), np.nan)
    if n > 2 * k:
        win = np.lib.stride_tricks.sliding_window_view(q, 2 * k + 1)
        c = win @ pinv.T
        out[0, k : n - k] = c[:, 2]
        out[1, k : n - k] = c[:, 1]
        out[2, k : n - k] = 2 * c[:, 0]
    return out[0], out[1], out[2]


def local_velocity(q: np.ndarray, dt: float, idx: np.ndarray, half: int = 4, acceleration: bool = False, breaks=()):
    """Velocity (len(idx), n_joints) at samples idx by a least-squares quadratic through ±half
    samples (one-sided at the ends, and at the ``breaks`` between joined experiments, whose
    samples are not each other's neighbours); with ``acceleration``, (velocity, acceleration)."""
    out = np.zeros((idx.size, q.shape[1]))
    acc = np.zeros((idx.size, q.shape[1]))
    n = q.shape[0]
    edges = np.array([0, *breaks, n])
    for i, k in enumerate(idx):
        seg = int(np.searchsorted(edges, k, side="right")) - 1
        lo, hi = max(int(edges[seg]), k - half), min(int(edges[seg + 1]), k + half + 1)
        tt = (np.arange(lo, hi) - k) * dt
        for j in range(q.shape[1]):
            c = np.polyfit(tt, q[lo:hi, j], 2)
            out[i, j], acc[i, j] = c[1], 2 * c[0]
    return (out, acc) if acceleration else out


class Start(NamedTuple):
    """Starting values, how σ0 was found (``sigma0_from``: 'presliding' or 'bounded guess'), the
    presliding runs used and the derivative filter's half-width k [samples]."""

    values: dict[str, float]
    sigma0_from: str
    presliding_runs: int
    half_width: int


def _presliding_sigma0(x, F, fc, resolution, min_run) -> tuple[float | None, int]:
    """σ0 from the presliding runs of x (N,) under the bristle force F (N,), or None.

    While |F| stays below fc/2 the Dahl bristle barely saturates (dz/dx = 1 ∓ σ0 z/fc within
    [0.5, 1.5]), so along each run of at least ``min_run`` such samples F ≈ σ0 x + d_run. σ0 is
    the pooled within-run slope; a run counts if it moves by at least 5 reading resolutions.
    """
    inside = np.isfinite(F) & np.isfinite(x) & (np.abs(F) < 0.5 * fc)
    edges = np.flatnonzero(np.diff(np.concatenate([[0], inside.astype(int), [0]])))
    sxx = sxy = 0.0
    runs = 0
    for a, b in zip(edges[::2], edges[1::2]):
        if b - a < min_run or np.ptp(x[a:b]) < 5 * resolution:
            continue
        dx, dF = x[a:b] - x[a:b].mean(), F[a:b] - F[a:b].mean()
        sxx += float(dx @ dx)
        sxy += float(dx @ dF)
        runs += 1
    if runs == 0 or not (sxx > 0 and sxy > 0):
        return None, runs
    return sxy / sxx, runs


def _stribeck_columns(v: np.ndarray, vs: float) -> np.ndarray:
    return np.sign(v) * np.exp(-((v / vs) ** 2))


def initial_guess(
    log: Log, noise: MeasurementNoise | None = None, asymmetric: bool = False, stribeck: bool = False
) -> Start:
    """IDIM-LS of J, fv, fc and the offset, and σ0 from the presliding (see the module docstring).

    **Arguments:** ``log``; ``noise`` of its first position column (measured if None);
    ``asymmetric``: the Coulomb level one way (fc, for q̇ > 0) and the other (``fc_neg``), with
    the offset then left at 0 (in sliding the three are confounded); ``stribeck``: also the
    LuGre Stribeck curve, u = J q̈ + fv q̇ + fc sign(q̇) + (fs − fc) sign(q̇) exp(−(q̇/vs)²) + offset,
    linear for each vs, with vs the best of a log-spaced grid from 0.3 % to 30 % of the fastest
    motion (fs = 1.1 fc and vs 3 % of it when no grid value lowers the residual by 1 %), and
    σ1 = 0.1 √(σ0 J).

    **Returns:** a :class:`Start`; every value is finite and J, fc, fv, σ0 (and fc_neg, fs, vs,
    σ1) are positive.
    """
    q = log.q[:, 0]
    dt = log.dt
    noise = measurement_noise(q) if noise is None else noise
    span = max(float(np.ptp(q)), 1e-300)
    k0 = max(3, int(round(SMOOTHING_S / dt)))
    _, _, a0 = smoothed_derivatives(q, dt, k0)
    acc_scale = float(np.nanpercentile(np.abs(a0), 90)) if np.isfinite(a0).any() else 1.0
    k = _half_width(q.size, dt, noise.std, acc_scale)
    qs, v, a = smoothed_derivatives(q, dt, k)
    ok = np.isfinite(v)
    vmax = float(np.nanmax(np.abs(v))) if ok.any() else 0.0
    # samples that clearly slide: well above the velocity noise and 2 % of the fastest motion
    v_noise = math.sqrt(3.0 / (k * (k + 1) * (2 * k + 1))) * noise.std / dt
    sel = np.nonzero(ok & (np.abs(np.nan_to_num(v)) > max(0.02 * vmax, 5 * v_noise)))[0]
    u = log.u
    u_scale = float(np.abs(u).max()) or 1.0
    fc_neg = None
    extra: dict[str, float] = {}
    if sel.size >= 8:
        vv = v[sel]
        if asymmetric:  # the columns of fc+ and fc−; the offset is confounded with them
            base = [a[sel], vv, (vv > 0).astype(float), -(vv < 0).astype(float)]
        else:
            base = [a[sel], vv, np.sign(vv), np.ones(sel.size)]
        A = np.column_stack(base)
        coef, *_ = np.linalg.lstsq(A, u[sel], rcond=None)
        if stribeck:
            ssr0 = float(np.sum((A @ coef - u[sel]) ** 2))
            best = (ssr0 * 0.99, None, None)
            for vs in np.geomspace(3e-3, 0.3, 13) * max(vmax, 1e-300):
                As = np.column_stack([A, _stribeck_columns(vv, vs)])
                c, *_ = np.linalg.lstsq(As, u[sel], rcond=None)
                ssr = float(np.sum((As @ c - u[sel]) ** 2))
                if ssr < best[0] and c[-1] > 0:
                    best = (ssr, vs, c)
            if best[1] is not None:
                coef, extra = best[2][:-1], {"vs": float(best[1]), "dfs": float(best[2][-1])}
        if asymmetric:
            J, fv, fc, fc_neg = (float(c) for c in coef)
            off = 0.0
        else:
            J, fv, fc, off = (float(c) for c in coef)
    else:
        J, fv, fc, off = 0.0, 0.0, 0.0, 0.0
    # physically bounded: positive, and not absurdly small against what the log shows
    J_floor = 1e-3 * u_scale / max(float(np.nanpercentile(np.abs(a), 99)) if ok.any() else 1.0, 1e-300)
    J = J if J > J_floor else J_floor
    fc = abs(fc) if abs(fc) > 1e-3 * u_scale else 1e-3 * u_scale
    if fc_neg is not None:
        fc_neg = abs(fc_neg) if abs(fc_neg) > 1e-3 * u_scale else 1e-3 * u_scale
    fv_floor = 1e-3 * u_scale / max(vmax, 1e-300)
    fv = fv if fv > fv_floor else fv_floor
    off = off if math.isfinite(off) and abs(off) < u_scale else 0.0
    F = u - J * np.nan_to_num(a) - fv * np.nan_to_num(v) - off
    sigma0, nrev = _presliding_sigma0(np.where(ok, qs, q), F, fc, noise.resolution, max(20, 2 * k))
    source = "presliding"
    if sigma0 is None:
        res = noise.resolution if noise.resolution > 0 else 1e-6 * span
        lo, hi = 3 * res, max(0.01 * span, 3 * res)
        sigma0 = fc / math.sqrt(lo * hi)
        source = "bounded guess"
    values = {"inertia": J, "fv": fv, "fc": fc, "offset": off, "sigma0": float(sigma0)}
    if asymmetric:
        values["fc_neg"] = fc_neg if fc_neg is not None else fc
    if stribeck:
        values["fs"] = fc + extra["dfs"] if extra else 1.1 * fc
        values["vs"] = extra["vs"] if extra else 0.03 * max(vmax, 1e-300)
        values["sigma1"] = 0.1 * math.sqrt(values["sigma0"] * J)
    return Start(values, source, nrev, k)
