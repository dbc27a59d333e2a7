"""The Lyapunov estimate of the domain of attraction (eq. 18, the paper's L_V(c)).

    L_V(c) = the connected component of {x : Hd_total(x) < c} that contains the
             equilibrium x* = (qd1, π, 0, 0, z̃ = 0),
    c*     = the largest c for which L_V(c) is bounded and lies where Md(q2) ≻ 0.

Where Md ≻ 0, the kinetic term ½pᵀMd⁻¹p and the bristle term ½σ0z̃² are
non-negative and vanish only at p = 0, z̃ = 0, so over that strip of q2

    min over (q1, p, z̃) of Hd_total  =  m(q2)  =  min over q1 of Vd(q1, q2).

For fixed q2, Hd_total is a convex quadratic in (q1, p, z̃) (Vd is quadratic in φ,
which is affine in q1, kp > 0), so each q2-slice of the sublevel set is bounded
and convex, and L_V(c) is {x : q2 ∈ I(c), Hd_total(x) < c} with I(c) the interval
of {m(q2) < c} around π. L_V(c) stays inside the strip as long as c does not
exceed the lowest pass of m between π and either end of the strip:

    c* = min( max m over [π − θ*, π],  max m over [π, π + θ*] ),

θ* the half-width of the Md ≻ 0 strip (:func:`admissible_q2_halfwidth`). Nothing
here is in closed form: m(q2) is minimised over q1 by Newton's method on
∂Vd/∂q1 (automatic differentiation), the passes are found on a dense grid that
includes the strip's ends, and the ends of I(c*) by bisection.
"""

from __future__ import annotations

from typing import NamedTuple

import jax
import jax.numpy as jnp
import numpy as np
from jax import Array
from jax.typing import ArrayLike

from ._certificate import hd_total
from ._furuta_design import admissible_q2_halfwidth, desired_inertia, desired_inertia_determinant, desired_potential
from ._params import Experiment, System
from ._plant import inertia_matrix

__all__ = [
    "CertifiedReach",
    "certified_reach",
    "LyapunovEstimate",
    "lyapunov_estimate",
    "in_lyapunov_estimate",
    "starts_in_lyapunov_estimate",
    "min_potential_over_arm",
]


class LyapunovEstimate(NamedTuple):
    """The paper's L_V(c*) for one parameter set.

    level: c* [J] (Hd_total = 0 at the equilibrium); q2_interval: (lo, hi) [rad], the
    q2-extent I(c*) of L_V(c*); md_interval: (lo, hi) [rad], where Md ≻ 0; limited_by:
    "md_boundary" when the strip's end sets c*, "pass" when an inner pass of m does.
    """

    level: float
    q2_interval: tuple[float, float]
    md_interval: tuple[float, float]
    limited_by: str


def min_potential_over_arm(system: System, experiment: Experiment, q2: Array, newton_steps: int = 4) -> Array:
    """m(q2) = min over q1 of Vd(q1, q2) [J], elementwise over q2 (any shape).

    Newton's method on ∂Vd/∂q1 from q1 = qd1 (Vd is quadratic in q1, so it converges
    in one step; the extra steps only polish rounding).
    """
    rig, gains, qd1 = system.rig, system.gains, experiment.qd1

    def vd(q1, q2s):
        return desired_potential(rig, gains, qd1, jnp.stack([q1, q2s]))

    d1 = jax.grad(vd)
    d2 = jax.grad(d1)

    def one(q2s):
        q1 = jnp.asarray(qd1, dtype=q2s.dtype) + 0.0 * q2s
        for _ in range(newton_steps):
            q1 = q1 - d1(q1, q2s) / d2(q1, q2s)
        return vd(q1, q2s)

    q2 = jnp.asarray(q2)
    return jax.vmap(one)(q2.reshape(-1)).reshape(q2.shape)


_min_potential = jax.jit(lambda system, experiment, q: min_potential_over_arm(system, experiment, q))
"""min_potential_over_arm as one program per grid size, shared by every system (its data are arguments)."""


def lyapunov_estimate(system: System, experiment: Experiment, n_grid: int = 20001) -> LyapunovEstimate:
    """c* and the q2-extent of L_V(c*), computed from the parameters (see the module docstring).

    Raises ValueError if Md is not positive definite at the upright position (then no
    sublevel set around the equilibrium is certified).
    """
    theta = admissible_q2_halfwidth(system.rig, system.gains)
    if theta <= 0.0:
        raise ValueError("Md is not positive definite at q2 = pi for these gains: no Lyapunov estimate")

    def m(q):
        return _min_potential(system, experiment, q)

    left = np.linspace(np.pi - theta, np.pi, n_grid)
    right = np.linspace(np.pi, np.pi + theta, n_grid)
    m_left, m_right = np.asarray(m(jnp.asarray(left))), np.asarray(m(jnp.asarray(right)))
    pass_left, pass_right = float(np.max(m_left)), float(np.max(m_right))
    level = min(pass_left, pass_right)
    at_ends = (float(m_left[0]), float(m_right[-1]))
    limited_by = "md_boundary" if np.isclose(level, min(at_ends), rtol=1e-12, atol=0.0) else "pass"

    def edge(grid, values, toward_pi):
        # walk from π outwards to the first grid point where m >= level, then bisect
        order = np.arange(len(grid))[::-1] if toward_pi else np.arange(len(grid))
        idx = order[np.argmax(values[order] >= level)]
        inner = idx + (1 if toward_pi else -1)
        a, b = grid[inner], grid[idx]
        for _ in range(60):
            mid = 0.5 * (a + b)
            if float(m(jnp.asarray([mid]))[0]) < level:
                a = mid
            else:
                b = mid
        return float(b)

    lo = edge(left, m_left, toward_pi=True)
    hi = edge(right, m_right, toward_pi=False)
    return LyapunovEstimate(
        level=level,
        q2_interval=(lo, hi),
        md_interval=(float(np.pi - theta), float(np.pi + theta)),
        limited_by=limited_by,
    )


def in_lyapunov_estimate(system: System, experiment: Experiment, estimate: LyapunovEstimate, x: Array) -> Array:
    """Whether x = (q1, q2, p1, p2, z, ẑ) lies in L_V(c*): Hd_total(x) < c* and q2 ∈ I(c*)."""
    lo, hi = estimate.q2_interval
    inside = (x[1] > lo) & (x[1] < hi)
    return inside & (hd_total(system, experiment, x) < estimate.level)


def starts_in_lyapunov_estimate(
    system: System, experiment: Experiment, estimate: LyapunovEstimate, starts: ArrayLike
) -> np.ndarray:
    """For starts (N, 5) = (q1, q2, q̇1, q̇2, z) with ẑ = 0: which lie in L_V(c*), shape (N,) bool."""
    # the label is not data: the estimate's numbers are the program's arguments, so one serves all
    numbers = estimate._replace(limited_by=None)  # type: ignore[arg-type]
    return np.asarray(_starts_inside(system, experiment, numbers, jnp.asarray(starts)))


@jax.jit
def _starts_inside(system: System, experiment: Experiment, estimate: LyapunovEstimate, starts: Array) -> Array:
    from ._closed_loop import initial_state

    def one(s):
        x = initial_state(system.rig, s[0], s[1], s[2], s[3], s[4], 0.0)
        return in_lyapunov_estimate(system, experiment, estimate, x)

    return jax.vmap(one)(starts)


class CertifiedReach(NamedTuple):
    """The size of L_V(c*) as differentiable functions of the parameters (:func:`certified_reach`).

    halfwidth: θ* [rad], the half-width of the Md ≻ 0 strip; level: c* [J]; area: the area of the
    slice of L_V(c*) at q̇1 = 0, z̃ = 0 (q1 in the potential's valley) in the (q2, q̇2) plane [rad²/s].
    """

    halfwidth: Array
    level: Array
    area: Array


def _strip_halfwidth(system: System, n_scan: int = 2049, n_bisect: int = 60) -> Array:
    """θ*, traceable: the first zero of Δd(π + θ) on (0, π/2] (d1 = k3 > 0), by a scan and bisection,
    with its derivative by implicit differentiation, dθ*/dp = −(∂Δd/∂p)/(∂Δd/∂θ), through one
    Newton step whose search is stopped (the value stays the bisection's). π/2 if Md ≻ 0 throughout."""
    rig, gains = system.rig, system.gains

    def det(theta, g):
        return desired_inertia_determinant(rig, g, jnp.stack([0.0 * theta, jnp.pi + theta]))

    frozen = jax.tree_util.tree_map(jax.lax.stop_gradient, gains)
    grid = jnp.linspace(0.0, jnp.pi / 2, n_scan)
    bad = jax.vmap(lambda t: det(t, frozen))(grid) <= 0
    first = jnp.argmax(bad)
    found = bad[first]
    lo0, hi0 = grid[jnp.maximum(first - 1, 0)], grid[first]

    def bisect(_, ab):
        a, b = ab
        mid = 0.5 * (a + b)
        inside = det(mid, frozen) > 0
        return jnp.where(inside, mid, a), jnp.where(inside, b, mid)

    lo, hi = jax.lax.fori_loop(0, n_bisect, bisect, (lo0, hi0))
    theta0 = jax.lax.stop_gradient(jnp.where(found, 0.5 * (lo + hi), jnp.pi / 2))
    slope = jax.lax.stop_gradient(jax.grad(det)(theta0, frozen))
    newton = theta0 - det(theta0, gains) / slope
    # the Newton step's value is theta0 up to rounding; keep theta0's value, newton's derivative
    return jnp.where(found, theta0 + (newton - jax.lax.stop_gradient(newton)), theta0)


def certified_reach(system: System, experiment: Experiment, n_grid: int = 2001) -> CertifiedReach:
    """θ*, c* and the (q2, q̇2) area of L_V(c*), differentiable in every leaf of ``system`` (jit-able).

    c* = min over the two sides of the largest m(q2) = min over q1 of Vd between π and the strip's end
    (the module docstring), on a grid that moves with θ*: the derivative of a maximum is the
    derivative at its argument (envelope theorem), and θ*'s comes from :func:`_strip_halfwidth`.
    At q̇1 = 0, p = q̇2 M(q2) e2, so the slice is |q̇2| < √(2 (c* − m(q2)) / (e2ᵀ M Md⁻¹ M e2)) over
    I(c*), the q2 around π where m < c*; its area is integrated by the trapezoidal rule.
    The value equals :func:`lyapunov_estimate`'s level to the grids' accuracy.
    """
    theta = _strip_halfwidth(system)
    s = jnp.linspace(0.0, 1.0, n_grid)
    q2 = jnp.concatenate([jnp.pi - theta * s[::-1], jnp.pi + theta * s[1:]])
    m = min_potential_over_arm(system, experiment, q2)
    left, right = m[:n_grid], m[n_grid - 1 :]
    level = jnp.minimum(jnp.max(left), jnp.max(right))
    # the connected component around π: from π outwards until m first reaches c*
    below = m < level
    keep_left = jnp.cumprod(below[:n_grid][::-1])[::-1]
    keep_right = jnp.cumprod(below[n_grid - 1 :])
    keep = jnp.concatenate([keep_left, keep_right[1:]]).astype(m.dtype)
    rig, gains = system.rig, system.gains

    def stiffness(q2s):
        q = jnp.stack([0.0 * q2s, q2s])
        col = inertia_matrix(rig, q)[:, 1]
        return col @ jnp.linalg.solve(desired_inertia(rig, gains, q), col)

    gap = (level - m) * keep
    pos = gap > 0
    # Md is singular at the strip's ends, where the slice has no width: evaluate k away from them,
    # so that no infinite intermediate reaches the derivative through the unselected branch
    k = jax.vmap(stiffness)(jnp.where(pos, q2, jnp.pi))
    width = jnp.where(pos, 2.0 * jnp.sqrt(2.0 * jnp.where(pos, gap, 1.0) / k), 0.0)
    area = jnp.sum(0.5 * (width[1:] + width[:-1]) * jnp.diff(q2))
    return CertifiedReach(halfwidth=theta, level=level, area=area)
