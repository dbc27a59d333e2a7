"""Dahl friction at the actuated joint (eqs. 2-3).

    ż = q̇1 − (σ0/fc) |q̇1| z,      f = σ0 z + fv q̇1

z is the bristle deflection [rad] (|z| ≤ fc/σ0 is invariant), f the friction
torque [N m]. The bristle equation is stiff: its rate (σ0/fc)|q̇1| is about
3700 s⁻¹ per rad/s on the rig, which is why the integrators treat it
exponentially (see :mod:`idapbc_jax._integrate`).
"""

from __future__ import annotations

import math

import jax.numpy as jnp
from jax import Array

from ._params import Dahl

__all__ = ["dahl_rate", "dahl_decay_rate", "dahl_force", "dahl_bristle_step", "dahl_bristle_update"]


def dahl_decay_rate(friction: Dahl, dq1: Array) -> Array:
    """λ = (σ0/fc)|q̇1| [1/s], the rate at which z relaxes (eq. 2)."""
    return friction.sigma0 / friction.fc * jnp.abs(dq1)


def dahl_rate(friction: Dahl, z: Array, dq1: Array) -> Array:
    """ż = q̇1 − (σ0/fc)|q̇1| z [rad/s] (eq. 2)."""
    return dq1 - dahl_decay_rate(friction, dq1) * z


def dahl_force(friction: Dahl, z: Array, dq1: Array) -> Array:
    """f = σ0 z + fv q̇1 [N m] (eq. 3)."""
    return friction.sigma0 * z + friction.fv * dq1


def dahl_bristle_step(friction: Dahl, z: Array, dq1: Array, dt: Array) -> Array:
    """Exact z after ``dt`` seconds at constant velocity q̇1 (eq. 2 solved).

    z(dt) = z_ss + (z − z_ss) exp(−λ dt), with z_ss = sign(q̇1) fc/σ0 and
    λ = (σ0/fc)|q̇1|; for q̇1 = 0, z does not move. Written with the
    displacement d = q̇1 dt as z + (1 − e^{−c|d|})(sign(d)/c − z), c = σ0/fc,
    which is regular at d = 0.
    """
    c = friction.sigma0 / friction.fc
    d = dq1 * dt
    return z + (-jnp.expm1(-c * jnp.abs(d))) * (jnp.sign(d) / c - z)


_SERIES_BELOW = 0.1
_SERIES_TERMS = 9


def _phi12_negative(x: Array) -> tuple[Array, Array]:
    """(φ1(−x), φ2(−x)) for x ≥ 0, φ1(−x) = (1 − e^{−x})/x, φ2(−x) = (e^{−x} − 1 + x)/x².

    By their Taylor series below x = 0.1 (9 terms: relative error < 1e-16) and in closed form
    above, where the cancellation costs at most two digits; regular and differentiable at 0.
    """
    small = x < _SERIES_BELOW
    xl = jnp.where(small, 1.0, x)
    em1 = jnp.expm1(-xl)
    p1_l = -em1 / xl
    p2_l = (em1 + xl) / (xl * xl)
    xs = jnp.where(small, x, 0.0)
    p1_s = 0.0 * xs + (-1.0) ** (_SERIES_TERMS - 1) / math.factorial(_SERIES_TERMS)
    p2_s = 0.0 * xs + (-1.0) ** (_SERIES_TERMS - 1) / math.factorial(_SERIES_TERMS + 1)
    for j in range(_SERIES_TERMS - 2, -1, -1):
        p1_s = p1_s * xs + (-1.0) ** j / math.factorial(j + 1)
        p2_s = p2_s * xs + (-1.0) ** j / math.factorial(j + 2)
    return jnp.where(small, p1_s, p1_l), jnp.where(small, p2_s, p2_l)


def dahl_bristle_update(friction: Dahl, z: Array, dq1: Array, h: Array | float) -> tuple[Array, Array]:
    """(z(h), z̄): the bristle state after ``h`` seconds at constant velocity q̇1, and its mean over them.

    Eq. (2) at constant q̇1 is linear, ż = q̇1 − λz with λ = (σ0/fc)|q̇1|, so exactly

        z(h) = z + h φ1(−λh) ż(z),      z̄ = (1/h)∫₀ʰ z dt = z + h φ2(−λh) ż(z)

    (φ1, φ2 the φ-functions, see :func:`idapbc_jax.integrate.phi_functions`): |z| ≤ fc/σ0 stays
    invariant whatever λh, and the friction torque σ0 z̄ + fv q̇1 is the exact mean over the step of
    eq. (3). The bristle step of the semi-implicit integrator (:mod:`idapbc_jax._integrate`).
    """
    lam = dahl_decay_rate(friction, dq1)
    p1, p2 = _phi12_negative(lam * h)
    dz = dq1 - lam * z
    return z + h * p1 * dz, z + h * p2 * dz
