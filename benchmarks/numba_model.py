"""The sampled-data twin written as plain scalar loops and compiled with numba.

The hardware's proxy for :mod:`benchmarks.rollouts`: the same model as
``idapbc_jax.rollout_sampled`` with the default experiment (rounding encoders,
backward-difference velocities, or their first-order filter, IDA-PBC closed form
with friction compensation, the exact observer update, saturation, ZOH, ``substeps`` ETDRK4 steps of the
plant with the exact bristle decay and its coupling into ṗ1), one start per
iteration of a ``numba.prange`` loop over all cores. ``tests/test_benchmarks.py``
checks it against the JAX path to rounding level.

Only the benchmark and its test import this module; numba is not a dependency
of the package.
"""

from __future__ import annotations

import math

import numba
import numpy as np

# parameter vector layout
A1, A2, A3, A4, SIG, FC, FV, K1, K2, K3, KP, KV, QD1, ULIM, TS, R1, R2, R3, R4, STEP_ARM, STEP_PEN, B2, FVC, ALPHA = (
    range(24)
)
N_PARAMS = 24


def pack(system, experiment) -> np.ndarray:
    """Parameter vector for the kernels from an ``idapbc_jax`` System and Experiment."""
    from idapbc_jax.design import design_constants

    rig, f, g = system.rig, system.plant_friction, system.gains  # the plant's: with a motor's back-EMF
    r = design_constants(rig, g)
    vals = [0.0] * N_PARAMS
    vals[A1], vals[A2], vals[A3], vals[A4] = (float(v) for v in (rig.a1, rig.a2, rig.a3, rig.a4))
    vals[SIG], vals[FC], vals[FV] = float(f.sigma0), float(f.fc), float(f.fv)
    vals[K1], vals[K2], vals[K3], vals[KP], vals[KV] = (float(getattr(g, k)) for k in ("k1", "k2", "k3", "kp", "kv"))
    vals[QD1], vals[ULIM], vals[TS] = (
        float(experiment.qd1),
        float(system.torque_limit(experiment)),
        experiment.sample_period,
    )
    vals[B2] = float(rig.b2)
    # the controller's torque per estimated velocity: its compensation's fv and a driver's back-EMF
    vals[FVC] = float(system.controller_friction.fv) + float(system.back_emf_command)
    vals[R1], vals[R2], vals[R3], vals[R4] = (float(v) for v in r)
    vals[STEP_ARM] = 2 * math.pi / experiment.counts_arm
    vals[STEP_PEN] = 2 * math.pi / experiment.counts_pendulum
    # the velocity estimate's first-order filter, v_k = a v_(k-1) + (1 - a) (q_k - q_(k-1))/Ts from the
    # second sample on (a = exp(-cutoff Ts)); a = 0 is the backward difference itself
    estimator = str(experiment.velocity_estimator)
    if estimator not in ("backward", "filtered"):
        raise ValueError(f"the numba twin has the backward and filtered velocity estimates, not {estimator!r}")
    if estimator == "filtered":
        vals[ALPHA] = math.exp(-float(experiment.velocity_estimator.cutoff) * experiment.sample_period)
    return np.array(vals)


_INV_FACT = tuple(1.0 / math.factorial(j) for j in range(20))
_jit = numba.njit(cache=True, fastmath=False, inline="always")


@_jit
def _velocities(P, q2, p1, p2):
    s, c = math.sin(q2), math.cos(q2)
    m11 = P[A1] + P[A2] * s * s
    m12 = P[A3] * c
    det = m11 * P[A2] - m12 * m12
    return (P[A2] * p1 - m12 * p2) / det, (-m12 * p1 + m11 * p2) / det


@_jit
def _mechanics(P, q2, p1, p2):
    """(q̇1, q̇2, ∂H/∂q2) at (q2, p), as idapbc_jax._plant.hamiltonian_rates."""
    s, c = math.sin(q2), math.cos(q2)
    m11 = P[A1] + P[A2] * s * s
    m12 = P[A3] * c
    det = m11 * P[A2] - m12 * m12
    dq1 = (P[A2] * p1 - m12 * p2) / det
    dq2 = (-m12 * p1 + m11 * p2) / det
    # ∂H/∂q2 = −½ q̇ᵀ (∂M/∂q2) q̇ + a4 sin q2
    dm11 = 2 * P[A2] * s * c
    dm12 = -P[A3] * s
    dh2 = -0.5 * (dm11 * dq1 * dq1 + 2 * dm12 * dq1 * dq2) + P[A4] * s
    return dq1, dq2, dh2


@_jit
def _plant_rate(P, y, u, out):
    z = y[4]
    dq1, dq2, dh2 = _mechanics(P, y[1], y[2], y[3])
    out[0] = dq1
    out[1] = dq2
    out[2] = u - (P[SIG] * z + P[FV] * dq1)
    out[3] = -dh2 - P[B2] * dq2
    out[4] = dq1 - P[SIG] / P[FC] * abs(dq1) * z


@_jit
def _phi(x):
    """(eˣ, φ1..φ4) as in idapbc_jax.phi_functions."""
    if abs(x) < 0.5:
        p4 = _INV_FACT[19]
        for j in range(14, -1, -1):
            p4 = p4 * x + _INV_FACT[j + 4]
        p3 = 1.0 / 6.0 + x * p4
        p2 = 0.5 + x * p3
        p1 = 1.0 + x * p2
        return 1.0 + x * p1, p1, p2, p3, p4
    em1 = math.expm1(x)
    p1 = em1 / x
    p2 = (p1 - 1.0) / x
    p3 = (p2 - 0.5) / x
    p4 = (p3 - 1.0 / 6.0) / x
    return em1 + 1.0, p1, p2, p3, p4


@_jit
def _apply(ph, k, h, sig, v, out):
    """φk(hL) v for L = −diag(0, 0, 0, 0, λ) + C, C[p1, z] = −σ0 (ph: φ-functions of −λh)."""
    inv = (1.0, 1.0, 0.5, 1.0 / 6.0, 1.0 / 24.0)
    for i in range(4):
        out[i] = inv[k] * v[i]
    out[4] = ph[k] * v[4]
    out[2] += h * (-sig) * ph[k + 1] * v[4]


@_jit
def _substep(P, y, u, h, w):
    """One ETDRK4 step of the plant (same stages as idapbc_jax.etdrk4_step), in place on y."""
    n0, na, nb, nc, a, b, c, t1, t2 = w[0], w[1], w[2], w[3], w[4], w[5], w[6], w[7], w[8]
    sig = P[SIG]
    dq1, _ = _velocities(P, y[1], y[2], y[3])
    lam = sig / P[FC] * abs(dq1)
    phf = _phi(-lam * h)
    phh = _phi(-lam * 0.5 * h)

    def nonlin(v, out):
        _plant_rate(P, v, u, out)
        out[4] += lam * v[4]
        out[2] += sig * v[4]

    nonlin(y, n0)
    _apply(phh, 0, 0.5 * h, sig, y, t1)  # e^{Lh/2} x
    _apply(phh, 1, 0.5 * h, sig, n0, t2)
    for i in range(5):
        a[i] = t1[i] + 0.5 * h * t2[i]
    nonlin(a, na)
    _apply(phh, 1, 0.5 * h, sig, na, t2)
    for i in range(5):
        b[i] = t1[i] + 0.5 * h * t2[i]
    nonlin(b, nb)
    _apply(phh, 0, 0.5 * h, sig, a, t1)
    for i in range(5):
        t2[i] = 2.0 * nb[i] - n0[i]
    _apply(phh, 1, 0.5 * h, sig, t2, c)
    for i in range(5):
        c[i] = t1[i] + 0.5 * h * c[i]
    nonlin(c, nc)
    # x⁺ = e^{Lh}x + h[φ1 n0 + φ2(−3n0 + 2(na+nb) − nc) + φ3(4n0 − 4(na+nb) + 4nc)]
    _apply(phf, 0, h, sig, y, t1)
    _apply(phf, 1, h, sig, n0, t2)
    for i in range(5):
        t1[i] += h * t2[i]
        a[i] = -3.0 * n0[i] + 2.0 * (na[i] + nb[i]) - nc[i]
        b[i] = 4.0 * n0[i] - 4.0 * (na[i] + nb[i]) + 4.0 * nc[i]
    _apply(phf, 2, h, sig, a, t2)
    for i in range(5):
        t1[i] += h * t2[i]
    _apply(phf, 3, h, sig, b, t2)
    for i in range(5):
        y[i] = t1[i] + h * t2[i]


@_jit
def _bristle(P, z, dq1, h):
    """(z(h), mean of z over h) at constant q̇1, as idapbc_jax.dynamics.dahl_bristle_update."""
    lam = P[SIG] / P[FC] * abs(dq1)
    x = lam * h
    if x < 0.1:  # φ1(−x), φ2(−x) by their series
        ph1 = _INV_FACT[9]
        ph2 = _INV_FACT[10]
        for j in range(7, -1, -1):
            sign = 1.0 if j % 2 == 0 else -1.0
            ph1 = ph1 * x + sign * _INV_FACT[j + 1]
            ph2 = ph2 * x + sign * _INV_FACT[j + 2]
    else:
        em1 = math.expm1(-x)
        ph1 = -em1 / x
        ph2 = (em1 + x) / (x * x)
    dz = dq1 - lam * z
    return z + h * ph1 * dz, z + h * ph2 * dz


@_jit
def _semi_implicit_substep(P, y, u, h):
    """One semi-implicit step of the plant (idapbc_jax.integrate.semi_implicit_plant_step), in place on y."""
    dq1, dq2, dh2 = _mechanics(P, y[1], y[2], y[3])
    z_new, z_mean = _bristle(P, y[4], dq1, h)
    p1n = y[2] + h * (u - P[SIG] * z_mean - P[FV] * dq1)
    p2n = y[3] - h * (dh2 + P[B2] * dq2)
    dq1n, dq2n = _velocities(P, y[1], p1n, p2n)
    y[0] += h * dq1n
    y[1] += h * dq2n
    y[2], y[3], y[4] = p1n, p2n, z_new


@_jit
def _midpoint_substep(P, y, u, h):
    """One exponential-midpoint step of the plant (idapbc_jax.integrate.midpoint_plant_step), in place on y."""
    dq1, dq2, dh2 = _mechanics(P, y[1], y[2], y[3])
    _, z_half = _bristle(P, y[4], dq1, 0.5 * h)
    p1m = y[2] + 0.5 * h * (u - P[SIG] * z_half - P[FV] * dq1)
    p2m = y[3] - 0.5 * h * (dh2 + P[B2] * dq2)
    dq1m, dq2m, dh2m = _mechanics(P, y[1] + 0.5 * h * dq2, p1m, p2m)
    z_new, z_mean = _bristle(P, y[4], dq1m, h)
    y[0] += h * dq1m
    y[1] += h * dq2m
    y[2] += h * (u - P[SIG] * z_mean - P[FV] * dq1m)
    y[3] -= h * (dh2m + P[B2] * dq2m)
    y[4] = z_new


SCHEMES = {"etdrk4": 0, "semi-implicit": 1, "midpoint": 2}
"""The ``scheme`` argument of :func:`rollout_batch` for each ``Experiment.integrator``."""


@_jit
def _control(P, q1, q2, p1, p2, zhat):
    """u = u_es + u_di + u_fric, saturated (idapbc_jax.furuta_ida_pbc + friction_compensation)."""
    a1, a2, a3, a4 = P[A1], P[A2], P[A3], P[A4]
    k1, k2, k3, kp, kv = P[K1], P[K2], P[K3], P[KP], P[KV]
    r1, r2, r3, r4 = P[R1], P[R2], P[R3], P[R4]
    s, c = math.sin(q2), math.cos(q2)
    dlt = k1 * k2 * a3 + a2 * s * s
    ddlt = 2 * a2 * s * c
    d1 = k3
    d2 = r3 * c / dlt
    d3 = (-r1 + r2 * c * c) / dlt
    det_d = d1 * d3 - d2 * d2
    ph = q1 - P[QD1] + a3 / r4 * math.atan(a2 * s / r4)
    lam_m = (a1 + a2 * s * s) * a2 - a3 * a3 * c * c
    g1 = (k3 * a2 * dlt - r3 * a3 * c * c) / (lam_m * dlt)
    g2 = (d2 - g1 * a3 * c) / a2
    g3 = k1 * a3 * c / dlt
    g4 = -k1
    grad1_vd = kp * ph
    grad2_vd = -a4 * s / k1 + kp * a2 * a3 * c * ph / (r4 * r4 + a2 * a2 * s * s)
    f1 = -2 * r2 * c * s / dlt - (-r1 + r2 * c * c) * ddlt / (dlt * dlt)
    f2 = (-r3 * s * dlt - r3 * c * ddlt) / (dlt * dlt)
    f3 = k3 * f1 - 2 * d2 * f2
    quad = d3 * p1 * p1 - 2 * d2 * p1 * p2 + d1 * p2 * p2
    grad2_hd = (det_d * (f1 * p1 * p1 - 2 * f2 * p1 * p2) - f3 * quad) / (2 * det_d * det_d) + grad2_vd
    w1 = (d3 * p1 - d2 * p2) / det_d
    w2 = (-d2 * p1 + d1 * p2) / det_d
    psi1 = -s * (a2 * g1 * g1 * c - a3 * g1 * g2)
    psi2 = -s * (2 * a2 * g1 * g3 * c - a3 * g1 * g4 - a3 * g2 * g3) + k1 * r3 * s * (dlt + 2 * a2 * c * c) / (
        dlt * dlt
    )
    j2 = w1 * psi1 + w2 * psi2
    u_es = -(g1 * grad1_vd + g2 * grad2_hd) + j2 * (-d2 * p1 + d1 * p2) / det_d
    u_di = -kv * w1
    dq1, _ = _velocities(P, q2, p1, p2)
    u = u_es + u_di + P[FVC] * dq1 + P[SIG] * zhat
    return min(max(u, -P[ULIM]), P[ULIM]), w1


@_jit
def _quantize(angle, step):
    return np.rint(angle / step) * step


@_jit
def rollout_one(P, x0, n_samples, substeps, scheme, out_final, tail, angle_tol, rate_tol, out_tail):
    """Sampled twin from x0 = (q1, q2, p1, p2, z, ẑ) for n_samples samples; final state into out_final.

    ``scheme``: the plant step, see :data:`SCHEMES`. ``tail`` > 0: the largest |q1 − qd1|,
    |wrap(q2 − π)| [rad], |q̇1|, |q̇2| [rad/s] of the true state at the last ``tail`` samples into
    ``out_tail[:4]``, and into ``out_tail[4]`` the most consecutive samples at which all four stayed
    below ``angle_tol`` [rad] and ``rate_tol`` [rad/s]."""
    ts = P[TS]
    h = ts / substeps
    y = np.empty(5)
    w = np.empty((9, 5))
    for i in range(5):
        y[i] = x0[i]
    zhat = x0[5]
    qp1, qp2 = 0.0, 0.0
    vf1, vf2 = 0.0, 0.0
    run = 0
    for k in range(n_samples):
        qm1 = _quantize(y[0], P[STEP_ARM])
        qm2 = _quantize(y[1], P[STEP_PEN])
        if k == 0:
            qp1, qp2 = qm1, qm2
        v1 = (qm1 - qp1) / ts
        v2 = (qm2 - qp2) / ts
        if k > 0:
            v1 = P[ALPHA] * vf1 + (1.0 - P[ALPHA]) * v1
            v2 = P[ALPHA] * vf2 + (1.0 - P[ALPHA]) * v2
        vf1, vf2 = v1, v2
        s, c = math.sin(qm2), math.cos(qm2)
        m11 = P[A1] + P[A2] * s * s
        m12 = P[A3] * c
        pe1 = m11 * v1 + m12 * v2
        pe2 = m12 * v1 + P[A2] * v2
        u, wd = _control(P, qm1, qm2, pe1, pe2, zhat)
        x = -P[SIG] / P[FC] * abs(v1) * ts
        ph = _phi(x)
        zhat = ph[0] * zhat + ts * ph[1] * (v1 - wd)
        if scheme == 1:
            for _ in range(substeps):
                _semi_implicit_substep(P, y, u, h)
        elif scheme == 2:
            for _ in range(substeps):
                _midpoint_substep(P, y, u, h)
        else:
            for _ in range(substeps):
                _substep(P, y, u, h, w)
        qp1, qp2 = qm1, qm2
        if tail > 0:
            dq1t, dq2t = _velocities(P, y[1], y[2], y[3])
            e2 = (y[1] - math.pi) - 2 * math.pi * math.floor((y[1] - math.pi) / (2 * math.pi) + 0.5)
            errs = (abs(y[0] - P[QD1]), abs(e2), abs(dq1t), abs(dq2t))
            inside = errs[0] < angle_tol and errs[1] < angle_tol and errs[2] < rate_tol and errs[3] < rate_tol
            run = run + 1 if inside else 0
            out_tail[4] = max(out_tail[4], run)
            if k >= n_samples - tail:
                for i in range(4):
                    if k == n_samples - tail or errs[i] > out_tail[i]:
                        out_tail[i] = errs[i]
    for i in range(5):
        out_final[i] = y[i]
    out_final[5] = zhat


@numba.njit(parallel=True, cache=True)
def rollout_batch(P, x0s, n_samples, substeps, scheme):
    """rollout_one over the rows of x0s (N, 6) on all cores; returns the final states (N, 6)."""
    out = np.empty_like(x0s)
    unused = np.zeros((x0s.shape[0], 5))
    for i in numba.prange(x0s.shape[0]):
        rollout_one(P, x0s[i], n_samples, substeps, scheme, out[i], 0, 0.0, 0.0, unused[i])
    return out


@numba.njit(parallel=True, cache=True)
def rollout_tail_batch(P, x0s, n_samples, substeps, scheme, tail, angle_tol, rate_tol):
    """rollout_one over the rows of x0s (N, 6) on all cores: (the final states (N, 6), the largest
    errors (N, 4) of each over its last ``tail`` samples, the most consecutive samples (N,) each
    stayed inside ``angle_tol`` [rad] and ``rate_tol`` [rad/s]), as :func:`rollout_one`."""
    out = np.empty_like(x0s)
    errs = np.zeros((x0s.shape[0], 5))
    for i in numba.prange(x0s.shape[0]):
        rollout_one(P, x0s[i], n_samples, substeps, scheme, out[i], tail, angle_tol, rate_tol, errs[i])
    return out, errs[:, :4], errs[:, 4]
