"""The EMPS benchmark protocol computed without the package: what can a rigid-body model with
Coulomb or Dahl friction reach on the free run of DATA_EMPS_PULSES? (issue #13)

Everything here is numpy, scipy and numba; nothing of ``identification`` or ``idapbc_jax`` is
imported. The model is the benchmark's own (Janot, Gautier and Brunot 2019, the IDIM-LS
reference published with the data):

    M q̈ = F − Fv q̇ − f_friction − OF,    F = gtau · vir,

with f_friction = Fc tanh(q̇ / ε) (Coulomb, smoothed), Fc± by the sign of q̇ (asymmetric), or
σ0 z with ż = q̇ − σ0 |q̇| z / Fc (Dahl, the bristle state stepped exactly for a constant q̇).
Sub-steps of the semi-implicit Euler rule (velocity first) at 0.25 ms.

Protocol (Nonlinear System Identification Benchmarks): train on DATA_EMPS.mat, simulate the whole
PULSES run open loop from a state estimated on its first 20 samples (position and velocity from a
quadratic fit; the bristle state at its sliding value), report the RMSE of qm in mm and
fit % = 100 (1 − ‖e‖ / ‖y − ȳ‖). Training fits are output-error fits of the whole DATA_EMPS run
(``scipy.optimize.least_squares``, the initial state free), started from the reference.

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

REFERENCE = {"M": 95.1089, "Fv": 203.5034, "Fc": 20.3935, "OF": -3.1648}  # IDIM-LS, SOURCE.md
SUBSTEPS = 4
EPS = 1e-3  # m/s, the smoothing of sign(q̇)


@numba.njit(cache=False)
def simulate(kind, p, q0, v0, force, dt, substeps):
    """Positions (N,) of the free run: kind 0 Coulomb tanh, 1 asymmetric Coulomb, 2 Dahl, 3 linear
    (no Coulomb term). p = (M, Fv, Fc, OF, Fc_neg or σ0)."""
    m, fv, fc, of, extra = p[0], p[1], p[2], p[3], p[4]
    n = force.size
    q = np.empty(n)
    x, v = q0, v0
    z = fc / extra * np.tanh(v0 / EPS) if kind == 2 else 0.0
    h = dt / substeps
    q[0] = x
    for k in range(n - 1):
        f = force[k]
        for _ in range(substeps):
            if kind == 0:
                fr = fc * np.tanh(v / EPS)
            elif kind == 1:
                fr = (fc if v > 0 else extra) * np.tanh(v / EPS)
            elif kind == 2:
                # exact bristle step for constant v: z → z_ss + (z − z_ss) exp(−σ0 |v| h / Fc)
                zs = fc / extra * (1.0 if v > 0 else -1.0)
                z = zs + (z - zs) * np.exp(-extra * abs(v) * h / fc) if v != 0 else z
                fr = extra * z
            else:
                fr = 0.0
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


MODELS = {  # name: (kind, start (M, Fv, Fc, OF, extra), which of the five are free)
    "coulomb": (0, [*REFERENCE.values(), 1.0], [0, 1, 2, 3]),
    "asymmetric coulomb": (1, [*REFERENCE.values(), REFERENCE["Fc"]], [0, 1, 2, 3, 4]),
    "dahl": (2, [*REFERENCE.values(), 1e6], [0, 1, 2, 3, 4]),
    "linear (no Coulomb)": (3, [REFERENCE["M"], REFERENCE["Fv"], 0.0, REFERENCE["OF"], 1.0], [0, 1, 3]),
}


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
    rows = []
    for name, (kind, start, free) in MODELS.items():
        p0 = np.array(start, dtype=float)
        if name == "coulomb":  # the reference itself, nothing fitted
            rows.append(
                {
                    "model": "reference (IDIM-LS), Coulomb",
                    "params": p0[:4].tolist(),
                    "train": scores(simulate(kind, p0, *s_tr, f_tr, dt, SUBSTEPS), q_tr),
                    "pulses": scores(simulate(kind, p0, *s_te, f_te, dt, SUBSTEPS), q_te),
                }
            )
        logp = kind == 2  # σ0 over decades: fitted in log

        def params(th, p0=p0, free=free, logp=logp):
            p = p0.copy()
            p[free] = th[: len(free)]
            if logp:
                p[4] = np.exp(p[4])
            return p

        def residual(th, kind=kind, params=params, free=free):
            return (
                simulate(kind, params(th), s_tr[0] + th[len(free)], s_tr[1] + th[len(free) + 1], f_tr, dt, SUBSTEPS)
                - q_tr
            )

        th0 = p0[free].copy()
        if logp:
            th0[-1] = np.log(th0[-1])
        scale = np.r_[np.maximum(np.abs(th0) * 0.1, 0.1), 1e-4, 1e-3]
        t0 = time.perf_counter()
        r = least_squares(residual, np.r_[th0, 0.0, 0.0], x_scale=scale, max_nfev=400)
        p = params(r.x)
        rows.append(
            {
                "model": f"{name}, output error on DATA_EMPS",
                "params": p.tolist(),
                "seconds": time.perf_counter() - t0,
                "train": scores(q_tr + r.fun, q_tr),
                "pulses": scores(simulate(kind, p, *s_te, f_te, dt, SUBSTEPS), q_te),
            }
        )
    print(f"{'model':45s} {'train mm':>9s} {'PULSES mm':>10s} {'fit %':>7s}")
    for row in rows:
        print(
            f"{row['model']:45s} {row['train']['rmse_mm']:9.2f} {row['pulses']['rmse_mm']:10.2f} {row['pulses']['fit_percent']:7.2f}"
        )
    if a.out:
        a.out.write_text(json.dumps({"substeps": SUBSTEPS, "eps": EPS, "rows": rows}, indent=2))


if __name__ == "__main__":
    main()
