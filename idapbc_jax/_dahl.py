"""Dahl friction at the actuated joint (eqs. 2-3).

    ż = q̇1 − (σ0/fc) |q̇1| z,      f = σ0 z + fv q̇1

z is the bristle deflection [rad] (|z| ≤ fc/σ0 is invariant), f the friction
torque [N m]. The bristle equation is stiff: its rate (σ0/fc)|q̇1| is about
3700 s⁻¹ per rad/s on the rig, which is why the integrators treat it
exponentially (see :mod:`idapbc_jax._integrate`).
"""

from __future__ import annotations

import jax.numpy as jnp
from jax import Array

from ._params import Dahl

__all__ = ["dahl_rate", "dahl_decay_rate", "dahl_force", "dahl_bristle_step"]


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
