"""The EMPS benchmark protocol computed without the package: what can a rigid-body model with
Coulomb or Dahl friction reach on the free run of DATA_EMPS_PULSES?

Everything here is numpy, scipy and numba; nothing of ``identification`` or ``idapbc_jax`` is
imported. The model is the benchmark's own (Janot, Gautier and Brunot 2019, the IDIM-LS
reference published with the data):

    M q̈ = F − Fv q̇ − f_friction − OF,    F = gtau · vir,

with f_friction = Fc tanh(q̇ / ε) (Coulomb, smoothed), Fc± by the sign of q̇ (asymmetric), or
σ0 z with ż = q̇ − σ0 |q̇| z / Fc (Dahl, the bristle state stepped exactly for a constant q̇);
one more row gives Dahl a viscous coefficient Fv± by the sign of q̇. Sub-steps of the
semi-implicit Euler rule (velocity first) at 0.25 ms.

Protocol (Nonlinear System Identification Benchmarks): train on DATA_EMPS.mat, simulate the whole
PULSES run open loop from a state estimated on its first 20 samples (position and velocity from a
quadratic fit; the bristle state at its sliding value), report the RMSE of qm in mm and
fit % = 100 (1 − ‖e‖ / ‖y − ȳ‖). Training fits are output-error fits of the whole DATA_EMPS run
(``scipy.optimize.least_squares``, the initial state free), started from the reference.

Why no model of this form reaches the published baselines on PULSES, two checks:

- **The two runs' plants differ.** The benchmark's own inverse-model least squares (IDIM-LS:
  4th-order Butterworth at 100 Hz, zero phase, as the data's reference script; central
  differences; samples with |q̇| > 5 mm/s) fitted to each run alone gives M and Fv that differ
  between DATA_EMPS and PULSES by many of their standard errors.
- **Each run fitted on itself.** Every model is also fitted by output error to PULSES, and that
  fit simulates DATA_EMPS: the form's own floor on each run, and the cost of the swap.

    python benchmarks/emps_independent.py [--shared ../shared] [--out FILE.json]
"""

from __future__ import annotations

import argparse
import json
import sys
import time
from pathlib import Path

import numba
import numpy as np
import scipy.io
from scipy.optimize import least_squares
from scipy.signal import butter, filtfilt

REFERENCE = {"M": 95.1089, "Fv": 203.5034, "Fc": 20.3935, "OF": -3.1648}  # IDIM-LS, SOURCE.md
SUBSTEPS = 4
EPS = 1e-3  # m/s, the smoothing of sign(q̇)


@numba.njit(cache=True)
def simulate(kind, p, q0, v0, force, dt, substeps):
    """Positions (N,) of the free run: kind 0 Coulomb tanh, 1 asymmetric Coulomb, 2 Dahl, 3 linear
    (no Coulomb term), 4 Dahl with Fv± by the sign of q̇. p = (M, Fv, Fc, OF, Fc_neg or σ0[, Fv_neg])."""
    m, fv_pos, fc, of, extra = p[0], p[1], p[2], p[3], p[4]
    fv_neg = p[5] if kind == 4 else fv_pos
    fv = fv_pos
    n = force.size
    q = np.empty(n)
    x, v = q0, v0
    z = fc / extra * np.tanh(v0 / EPS) if kind == 2 or kind == 4 else 0.0
    h = dt / substeps
    q[0] = x
    for k in range(n - 1):
        f = force[k]
        for _ in range(substeps):
            if kind == 0:
                fr = fc * np.tanh(v / EPS)
            elif kind == 1:
                fr = (fc if v > 0 else extra) * np.tanh(v / EPS)
            elif kind == 2 or kind == 4:
                # exact bristle step for constant v: z → z_ss + (z − z_ss) exp(−σ0 |v| h / Fc)
                zs = fc / extra * (1.0 if v > 0 else -1.0)
                z = zs + (z - zs) * np.exp(-extra * abs(v) * h / fc) if v != 0 else z
                fr = extra * z
            else:
                fr = 0.0
            if kind == 4:
                fv = fv_pos if v > 0 else fv_neg
            v = v + h * (f - fv * v - fr - of) / m
            x = x + h * v
        q[k + 1] = x
    return q


def load(path: Path):
    d = scipy.io.loadmat(path)
    t = d["t"].ravel()
    return t, d["qm"].ravel(), (d["gtau"] * d["vir"]).ravel(), float(t[1] - t[0])


def initial_state(q: np.ndarray, dt: float, samples: int = 20) -> tuple[float, float]:
    c = np.polyfit(np.arange(samples) * dt, q[:samples], 2)
    return float(c[2]), float(c[1])


def scores(q_sim: np.ndarray, q: np.ndarray) -> dict:
    e = q_sim - q
    return {
        "rmse_mm": 1e3 * float(np.sqrt(np.mean(e**2))),
        "fit_percent": 100 * (1 - float(np.linalg.norm(e) / np.linalg.norm(q - q.mean()))),
    }


MODELS = {  # name: (kind, start (M, Fv, Fc, OF, extra[, Fv_neg]), which of them are free)
    "coulomb": (0, [*REFERENCE.values(), 1.0], [0, 1, 2, 3]),
    "asymmetric coulomb": (1, [*REFERENCE.values(), REFERENCE["Fc"]], [0, 1, 2, 3, 4]),
    "dahl": (2, [*REFERENCE.values(), 1e6], [0, 1, 2, 3, 4]),
    "dahl, viscous Fv± by direction": (4, [*REFERENCE.values(), 1e6, REFERENCE["Fv"]], [0, 1, 2, 3, 4, 5]),
    "linear (no Coulomb)": (3, [REFERENCE["M"], REFERENCE["Fv"], 0.0, REFERENCE["OF"], 1.0], [0, 1, 3]),
}


def fit_output_error(kind, start, free, q, force, state, dt):
    """(parameters, RMSE [mm]) of the output-error fit of the whole run ``q`` driven by ``force``,
    the initial ``state`` (q0, v0) refined with the parameters; σ0 (Dahl) fitted in log."""
    p0 = np.array(start, dtype=float)
    logp = kind in (2, 4)

    def params(th):
        p = p0.copy()
        p[free] = th[: len(free)]
        if logp:
            p[4] = np.exp(p[4])
        return p

    def residual(th):
        return (
            simulate(kind, params(th), state[0] + th[len(free)], state[1] + th[len(free) + 1], force, dt, SUBSTEPS) - q
        )

    th0 = p0[free].copy()
    if logp:
        th0[free.index(4)] = np.log(th0[free.index(4)])
    scale = np.r_[np.maximum(np.abs(th0) * 0.1, 0.1), 1e-4, 1e-3]
    r = least_squares(residual, np.r_[th0, 0.0, 0.0], x_scale=scale, max_nfev=400)
    return params(r.x), 1e3 * float(np.sqrt(np.mean(r.fun**2)))


def idim_ls(q: np.ndarray, force: np.ndarray, dt: float) -> dict:
    """The inverse-model least squares M q̈ + Fv q̇ + Fc sign(q̇) + OF = F on one run: positions and
    force through a 4th-order Butterworth low-pass at 100 Hz (zero phase, the cut-off of the data's
    reference script), central differences, every 10th sample with |q̇| > 5 mm/s away from the
    ends. Returns the estimates and their least-squares standard errors."""
    b, a = butter(4, 100.0 / (0.5 / dt))
    qf, ff = filtfilt(b, a, q), filtfilt(b, a, force)
    v = np.gradient(qf, dt)
    acc = np.gradient(v, dt)
    keep = np.zeros(q.size, dtype=bool)
    keep[200:-200:10] = True
    keep &= np.abs(v) > 5e-3
    X = np.column_stack([acc, v, np.sign(v), np.ones_like(v)])[keep]
    theta, *_ = np.linalg.lstsq(X, ff[keep], rcond=None)
    r = ff[keep] - X @ theta
    cov = np.linalg.inv(X.T @ X) * float(r @ r) / (r.size - theta.size)
    names = ("M", "Fv", "Fc", "OF")
    return {"values": dict(zip(names, theta.tolist())), "std": dict(zip(names, np.sqrt(np.diag(cov)).tolist()))}


def main() -> None:
    ap = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    ap.add_argument("--shared", type=Path, default=Path(__file__).resolve().parents[2] / "shared")
    ap.add_argument("--out", type=Path)
    a = ap.parse_args()
    folder = a.shared / "data" / "emps"
    for name in ("DATA_EMPS.mat", "DATA_EMPS_PULSES.mat"):
        if not (folder / name).is_file():
            print(f"emps_independent: --shared {a.shared}: no {folder / name}", file=sys.stderr)
            raise SystemExit(2)
    _, q_tr, f_tr, dt = load(folder / "DATA_EMPS.mat")
    _, q_te, f_te, _ = load(folder / "DATA_EMPS_PULSES.mat")
    s_tr, s_te = initial_state(q_tr, dt), initial_state(q_te, dt)
    idim = {"DATA_EMPS": idim_ls(q_tr, f_tr, dt), "DATA_EMPS_PULSES": idim_ls(q_te, f_te, dt)}
    p_ref = np.array([*REFERENCE.values(), 1.0])
    rows = [
        {
            "model": "reference (IDIM-LS), Coulomb",
            "params": p_ref[:4].tolist(),
            "train": scores(simulate(0, p_ref, *s_tr, f_tr, dt, SUBSTEPS), q_tr),
            "pulses": scores(simulate(0, p_ref, *s_te, f_te, dt, SUBSTEPS), q_te),
        }
    ]
    for name, (kind, start, free) in MODELS.items():
        t0 = time.perf_counter()
        p, train_mm = fit_output_error(kind, start, free, q_tr, f_tr, s_tr, dt)
        p_own, own_mm = fit_output_error(kind, start, free, q_te, f_te, s_te, dt)
        rows.append(
            {
                "model": f"{name}, output error on DATA_EMPS",
                "params": p.tolist(),
                "seconds": time.perf_counter() - t0,
                "train_rmse_mm": train_mm,  # the fit's own, from its fitted initial state
                "train": scores(simulate(kind, p, *s_tr, f_tr, dt, SUBSTEPS), q_tr),  # from the first 20 samples
                "pulses": scores(simulate(kind, p, *s_te, f_te, dt, SUBSTEPS), q_te),
                # the same form fitted to PULSES itself, and that fit's free run of DATA_EMPS
                "fitted_on_pulses": {
                    "params": p_own.tolist(),
                    "pulses_rmse_mm": own_mm,
                    "train": scores(simulate(kind, p_own, *s_tr, f_tr, dt, SUBSTEPS), q_tr),
                },
            }
        )
    print("IDIM-LS on each run alone (± least-squares std):")
    for run, r in idim.items():
        print(f"  {run:17s} " + "  ".join(f"{k} {v:9.3f} ± {r['std'][k]:.3f}" for k, v in r["values"].items()))
    print(
        f"{'model':46s} {'train mm':>9s} {'PULSES mm':>10s} {'fit %':>7s} {'PULSES on itself':>17s} {'its DATA_EMPS':>14s}"
    )
    for row in rows:
        own = row.get("fitted_on_pulses")
        tail = f" {own['pulses_rmse_mm']:17.2f} {own['train']['rmse_mm']:14.2f}" if own else ""
        print(
            f"{row['model']:46s} {row.get('train_rmse_mm', row['train']['rmse_mm']):9.2f} {row['pulses']['rmse_mm']:10.2f} "
            f"{row['pulses']['fit_percent']:7.2f}{tail}"
        )
    if a.out:
        a.out.write_text(json.dumps({"substeps": SUBSTEPS, "eps": EPS, "idim_ls": idim, "rows": rows}, indent=2))


if __name__ == "__main__":
    main()
