"""The paper's IDA-PBC design for the Furuta pendulum (eqs. 30-35, Appendix).

Everything here is computed from the rig and the gains; nothing printed in
the paper is hard-coded (SPEC, "Where the printed paper is wrong").
All functions take one sample: ``q`` shape (2,) [rad], ``p`` shape (2,).
"""

from __future__ import annotations

from typing import NamedTuple

import jax
import jax.numpy as jnp
import numpy as np
from jax import Array
from jax.typing import ArrayLike

from ._ida_pbc import IdaPbcDesign
from ._params import Gains, Rig
from ._plant import inertia_determinant, inertia_matrix, potential_energy

__all__ = [
    "design_constants",
    "DesignConstants",
    "desired_inertia",
    "desired_inertia_determinant",
    "desired_potential",
    "desired_hamiltonian",
    "passive_output",
    "md_rows_of_md_minv",
    "psi",
    "interconnection_j2",
    "furuta_ida_pbc",
    "furuta_design",
    "epsilon",
    "k3_lower_bound",
    "k3_bound_at",
    "k3_bound_on",
    "K3_BOUND_POINTS",
    "admissibility",
    "Admissibility",
    "md_positive_on",
    "admissible_q2_halfwidth",
]


class DesignConstants(NamedTuple):
    """r1..r4 of eqs. (32-35)."""

    r1: Array
    r2: Array
    r3: Array
    r4: Array


def design_constants(rig: Rig, gains: Gains) -> DesignConstants:
    """r1 = k1a2² + k1²k2a2a3, r2 = k1a2² + k1a3², r3 = k1a1a3 − k1²k2a3², r4 = √(k1k2a2a3)."""
    k1, k2 = gains.k1, gains.k2
    a1, a2, a3 = rig.a1, rig.a2, rig.a3
    r1 = k1 * a2**2 + k1**2 * k2 * a2 * a3
    r2 = k1 * a2**2 + k1 * a3**2
    r3 = k1 * a1 * a3 - k1**2 * k2 * a3**2
    r4 = jnp.sqrt(k1 * k2 * a2 * a3)
    return DesignConstants(r1, r2, r3, r4)


def _delta(rig: Rig, gains: Gains, q2: Array) -> Array:
    """Δ(q2) = k1k2a3 + a2 sin²q2."""
    return gains.k1 * gains.k2 * rig.a3 + rig.a2 * jnp.sin(q2) ** 2


def _md_entries(rig: Rig, gains: Gains, q2: Array):
    r = design_constants(rig, gains)
    c = jnp.cos(q2)
    dlt = _delta(rig, gains, q2)
    d1 = gains.k3 + 0.0 * c
    d2 = r.r3 * c / dlt
    d3 = (-r.r1 + r.r2 * c**2) / dlt
    return d1, d2, d3


def desired_inertia(rig: Rig, gains: Gains, q: Array) -> Array:
    """Md(q2) = [[k3, r3 cos q2/Δ], [r3 cos q2/Δ, (−r1 + r2 cos²q2)/Δ]] (eq. 32)."""
    d1, d2, d3 = _md_entries(rig, gains, q[1])
    return jnp.stack([jnp.stack([d1, d2]), jnp.stack([d2, d3])])


def desired_inertia_determinant(rig: Rig, gains: Gains, q: Array) -> Array:
    """Δd = d1 d3 − d2² (eq. 35)."""
    d1, d2, d3 = _md_entries(rig, gains, q[1])
    return d1 * d3 - d2**2


def _phi(rig: Rig, gains: Gains, qd1: Array, q: Array) -> Array:
    r4 = design_constants(rig, gains).r4
    return q[0] - qd1 + rig.a3 / r4 * jnp.arctan(rig.a2 * jnp.sin(q[1]) / r4)


def desired_potential(rig: Rig, gains: Gains, qd1: Array, q: Array) -> Array:
    """Vd(q) = (a4/k1)(1 + cos q2) + (kp/2) φ², φ = q1 − qd1 + (a3/r4) arctan(a2 sin q2/r4) (eq. 34)."""
    return rig.a4 / gains.k1 * (1.0 + jnp.cos(q[1])) + 0.5 * gains.kp * _phi(rig, gains, qd1, q) ** 2


def _md_inv_p(rig: Rig, gains: Gains, q: Array, p: Array) -> Array:
    d1, d2, d3 = _md_entries(rig, gains, q[1])
    det = d1 * d3 - d2**2
    return jnp.stack([d3 * p[0] - d2 * p[1], -d2 * p[0] + d1 * p[1]]) / det


def desired_hamiltonian(rig: Rig, gains: Gains, qd1: Array, q: Array, p: Array) -> Array:
    """Hd(q, p) = ½ pᵀMd⁻¹p + Vd(q) (eq. 6)."""
    w = _md_inv_p(rig, gains, q, p)
    return 0.5 * (p[0] * w[0] + p[1] * w[1]) + desired_potential(rig, gains, qd1, q)


def passive_output(rig: Rig, gains: Gains, q: Array, p: Array) -> Array:
    """y = [Md⁻¹p]_1, the passive output whose square kv damps (eq. 21)."""
    return _md_inv_p(rig, gains, q, p)[0]


def md_rows_of_md_minv(rig: Rig, gains: Gains, q: Array) -> tuple[Array, Array, Array, Array]:
    """γ1..γ4 (Appendix): [γ1 γ2] and [γ3 γ4] are the rows of Md M⁻¹.

    γ1 = (k3 a2 Δ − r3 a3 cos²q2)/(Λ Δ), γ2 = (d2 − γ1 a3 cos q2)/a2,
    γ3 = k1 a3 cos q2/Δ, γ4 = −k1, with Λ = det M(q2).
    """
    r = design_constants(rig, gains)
    c = jnp.cos(q[1])
    dlt = _delta(rig, gains, q[1])
    lam = inertia_determinant(rig, q)
    _, d2, _ = _md_entries(rig, gains, q[1])
    g1 = (gains.k3 * rig.a2 * dlt - r.r3 * rig.a3 * c**2) / (lam * dlt)
    g2 = (d2 - g1 * rig.a3 * c) / rig.a2
    g3 = gains.k1 * rig.a3 * c / dlt
    g4 = -gains.k1 + 0.0 * c
    return g1, g2, g3, g4


def psi(rig: Rig, gains: Gains, q: Array) -> Array:
    """ψ = (ψ1, ψ2) of the Appendix, shape (2,).

    ψ1 = −sin q2 (a2 γ1² cos q2 − a3 γ1 γ2)
    ψ2 = −sin q2 (2a2 γ1 γ3 cos q2 − a3 γ1 γ4 − a3 γ2 γ3) + k1 r3 sin q2 (Δ + 2a2 cos²q2)/Δ²
    """
    g1, g2, g3, g4 = md_rows_of_md_minv(rig, gains, q)
    r = design_constants(rig, gains)
    s, c = jnp.sin(q[1]), jnp.cos(q[1])
    dlt = _delta(rig, gains, q[1])
    a2, a3 = rig.a2, rig.a3
    psi1 = -s * (a2 * g1**2 * c - a3 * g1 * g2)
    psi2 = (
        -s * (2 * a2 * g1 * g3 * c - a3 * g1 * g4 - a3 * g2 * g3) + gains.k1 * r.r3 * s * (dlt + 2 * a2 * c**2) / dlt**2
    )
    return jnp.stack([psi1, psi2])


def interconnection_j2(rig: Rig, gains: Gains, q: Array, p: Array) -> Array:
    """j2 = pᵀ Md⁻¹ ψ (eq. 35); J2 = [[0, j2], [−j2, 0]] (eq. 33)."""
    w, ps = _md_inv_p(rig, gains, q, p), psi(rig, gains, q)
    return w[0] * ps[0] + w[1] * ps[1]


def furuta_ida_pbc(rig: Rig, gains: Gains, qd1: Array, q: Array, p: Array) -> Array:
    """u_es + u_di of eq. (30) in the Appendix's closed form [N m], scalar.

    u_es = −[γ1 ∇1Vd + γ2 ∇2Hd] + j2 (−d2 p1 + d1 p2)/Δd,
    u_di = −kv (d3 p1 − d2 p2)/Δd,
    with ∇1Vd = kp φ, ∇2Vd = −a4 sin q2/k1 + kp a2 a3 cos q2 φ/(r4² + a2² sin²q2),
    ∇2Hd = [Δd (f1 p1² − 2 f2 p1 p2) − f3 (d3 p1² − 2 d2 p1 p2 + d1 p2²)]/(2Δd²) + ∇2Vd,
    f1 = ∂d3/∂q2, f2 = ∂d2/∂q2, f3 = ∂Δd/∂q2 = k3 f1 − 2 d2 f2.
    The friction compensation u_fric is added by the closed loop.
    """
    r = design_constants(rig, gains)
    s, c = jnp.sin(q[1]), jnp.cos(q[1])
    a2, a3 = rig.a2, rig.a3
    dlt = _delta(rig, gains, q[1])
    ddlt = 2 * a2 * s * c
    d1, d2, d3 = _md_entries(rig, gains, q[1])
    det_d = d1 * d3 - d2**2
    ph = _phi(rig, gains, qd1, q)
    g1, g2, _, _ = md_rows_of_md_minv(rig, gains, q)
    p1, p2 = p[0], p[1]
    grad1_vd = gains.kp * ph
    grad2_vd = -rig.a4 * s / gains.k1 + gains.kp * a2 * a3 * c * ph / (r.r4**2 + a2**2 * s**2)
    f1 = -2 * r.r2 * c * s / dlt - (-r.r1 + r.r2 * c**2) * ddlt / dlt**2
    f2 = (-r.r3 * s * dlt - r.r3 * c * ddlt) / dlt**2
    f3 = gains.k3 * f1 - 2 * d2 * f2
    quad = d3 * p1**2 - 2 * d2 * p1 * p2 + d1 * p2**2
    grad2_hd = (det_d * (f1 * p1**2 - 2 * f2 * p1 * p2) - f3 * quad) / (2 * det_d**2) + grad2_vd
    j2 = interconnection_j2(rig, gains, q, p)
    u_es = -(g1 * grad1_vd + g2 * grad2_hd) + j2 * (-d2 * p1 + d1 * p2) / det_d
    u_di = -gains.kv * (d3 * p1 - d2 * p2) / det_d
    return u_es + u_di


def furuta_design(rig: Rig, gains: Gains, qd1: Array) -> IdaPbcDesign:
    """The paper's design as generic callables, for :func:`ida_pbc_law`."""

    def j2_matrix(q, p):
        j2 = interconnection_j2(rig, gains, q, p)
        z = 0.0 * j2
        return jnp.stack([jnp.stack([z, j2]), jnp.stack([-j2, z])])

    return IdaPbcDesign(
        inertia=lambda q: inertia_matrix(rig, q),
        potential=lambda q: potential_energy(rig, q),
        desired_inertia=lambda q: desired_inertia(rig, gains, q),
        desired_potential=lambda q: desired_potential(rig, gains, qd1, q),
        interconnection=j2_matrix,
        input_matrix=jnp.array([[1.0], [0.0]]),
    )


# ---------------------------------------------------------------------------
# Admissible gains (Appendix)


def epsilon(rig: Rig, gains: Gains) -> Array:
    """ε = arccos(√(r1/r2)) [rad]: d3 > 0 for q2 ∈ (π − ε, π + ε). NaN if (A1) fails."""
    r = design_constants(rig, gains)
    return jnp.arccos(jnp.sqrt(r.r1 / r.r2))


def k3_bound_at(rig: Rig, gains: Gains, theta: ArrayLike) -> Array:
    """The right side of (A2) at |q2 − π| = θ [rad]: k3 above it keeps Md ≻ 0 out to θ.

    r3² cos²θ / ((k1k2a3 + a2 sin²θ)(−r1 + r2 cos²θ)); (A3) is this at θ = ε − δ.
    """
    r = design_constants(rig, gains)
    c2 = jnp.cos(theta) ** 2
    return r.r3**2 * c2 / ((gains.k1 * gains.k2 * rig.a3 + rig.a2 * jnp.sin(theta) ** 2) * (-r.r1 + r.r2 * c2))


K3_BOUND_POINTS = 513
"""Points of the grid on [0, θ] over which :func:`k3_bound_on` takes the largest bound."""


def k3_bound_on(rig: Rig, gains: Gains, theta: ArrayLike) -> Array:
    """The smallest k3 that keeps Md ≻ 0 on all of |q2 − π| ≤ θ: the largest :func:`k3_bound_at`
    over [0, θ] (on a grid of :data:`K3_BOUND_POINTS`, endpoints included; differentiable).

    The printed (A3) evaluates the bound at the edge θ only. That suffices where the bound grows
    towards the edge, as for Table I, but not in general: for small k1 k2 it is largest at the
    upright position (for k1 = 0.255, k2 = 0.196, 0.294 at θ = 0 against 0.084 at the edge), and a
    k3 between the two leaves Md indefinite near upright (docs/errata.md).
    """
    s = jnp.linspace(0.0, 1.0, K3_BOUND_POINTS)
    return jnp.max(jax.vmap(lambda f: k3_bound_at(rig, gains, f * theta))(s))


def k3_lower_bound(rig: Rig, gains: Gains, delta: ArrayLike) -> Array:
    """(A3), made sufficient: k3 must exceed the largest r3² cos²θ/((k1k2a3 + a2 sin²θ)(−r1 + r2 cos²θ))
    over 0 ≤ θ ≤ ε − δ, 0 < δ < ε (the paper takes θ = ε − δ only; see :func:`k3_bound_on`)."""
    return k3_bound_on(rig, gains, epsilon(rig, gains) - delta)


class Admissibility(NamedTuple):
    """Result of :func:`admissibility` (plain Python numbers)."""

    a1_holds: bool
    a1_margin: float  # a3/a2 − k1 k2
    epsilon: float
    delta: float
    delta_valid: bool  # 0 < δ < ε
    k3_bound: float
    a3_holds: bool
    a3_margin: float  # k3 − bound
    interval: tuple[float, float]  # π ∓ (ε − δ)

    @property
    def ok(self) -> bool:
        return self.a1_holds and self.delta_valid and self.a3_holds


def admissibility(rig: Rig, gains: Gains, delta: float = 0.15) -> Admissibility:
    """Evaluate (A1) and (A3) for concrete parameters."""
    a1_margin = float(rig.a3 / rig.a2 - gains.k1 * gains.k2)
    a1 = a1_margin > 0
    eps = float(epsilon(rig, gains)) if a1 else float("nan")
    dvalid = bool(a1 and 0.0 < delta < eps)
    bound = float(k3_lower_bound(rig, gains, delta)) if dvalid else float("nan")
    a3_margin = float(gains.k3) - bound
    a3 = bool(dvalid and a3_margin > 0)
    half = eps - delta
    return Admissibility(
        a1_holds=bool(a1),
        a1_margin=a1_margin,
        epsilon=eps,
        delta=float(delta),
        delta_valid=dvalid,
        k3_bound=bound,
        a3_holds=a3,
        a3_margin=a3_margin,
        interval=(float(np.pi - half), float(np.pi + half)),
    )


_md_entries_compiled = jax.jit(_md_entries)  # host-side scans and bisections: one program, not one per op


def md_positive_on(rig: Rig, gains: Gains, q2_lo: float, q2_hi: float, n: int = 4001) -> bool:
    """Whether Md(q2) ≻ 0 (d1 > 0 and Δd > 0) at every q2 of a dense grid on [q2_lo, q2_hi]."""
    if not q2_hi >= q2_lo:
        raise ValueError(f"empty q2 interval [{q2_lo}, {q2_hi}]")
    q2 = np.linspace(q2_lo, q2_hi, n)
    d1, d2, d3 = (np.asarray(x) for x in _md_entries_compiled(rig, gains, jnp.asarray(q2)))
    det = d1 * d3 - d2**2
    return bool(np.all(d1 > 0) and np.all(det > 0) and np.all(np.isfinite(det)))


def admissible_q2_halfwidth(rig: Rig, gains: Gains, tol: float = 1e-12) -> float:
    """θ* such that Md ≻ 0 for all |q2 − π| < θ* and not just beyond [rad].

    Found by a grid scan for the first θ where d1 ≤ 0 or Δd ≤ 0, refined by
    bisection. 0 if Md is not positive definite at the upright position.
    """

    def pos(theta):
        d1, d2, d3 = (np.asarray(x) for x in _md_entries_compiled(rig, gains, jnp.asarray(np.pi + theta)))
        return (d1 > 0) & (d1 * d3 - d2**2 > 0)

    grid = np.linspace(0.0, np.pi / 2, 20001)
    ok = pos(grid)
    if not ok[0]:
        return 0.0
    bad = np.nonzero(~ok)[0]
    if bad.size == 0:
        return float(np.pi / 2)
    lo, hi = grid[bad[0] - 1], grid[bad[0]]
    while hi - lo > tol:
        mid = 0.5 * (lo + hi)
        if pos(np.array(mid)):
            lo = mid
        else:
            hi = mid
    return float(lo)
