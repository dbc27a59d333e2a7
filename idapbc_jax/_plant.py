"""The Furuta pendulum as a port-Hamiltonian system (eqs. 1, 5, 26-28).

State convention: ``q = (q1, q2)`` [rad] with ``q2 = π`` upright (SPEC),
momenta ``p = M(q2) q̇`` [kg m^2/s]. All functions take one sample; batch them
with :func:`jax.vmap`.
"""

from __future__ import annotations

import jax.numpy as jnp
from jax import Array

from ._params import Rig

__all__ = [
    "inertia_matrix",
    "inertia_determinant",
    "inverse_inertia",
    "potential_energy",
    "hamiltonian",
    "velocities",
    "velocity_components",
    "hamiltonian_rates",
    "momenta",
]


def inertia_matrix(rig: Rig, q: Array) -> Array:
    """M(q2) = [[a1 + a2 sin²q2, a3 cos q2], [a3 cos q2, a2]] (eq. 26), shape (2, 2)."""
    s, c = jnp.sin(q[1]), jnp.cos(q[1])
    m11 = rig.a1 + rig.a2 * s**2
    m12 = rig.a3 * c
    return jnp.stack([jnp.stack([m11, m12]), jnp.stack([m12, rig.a2 + 0.0 * c])])


def inertia_determinant(rig: Rig, q: Array) -> Array:
    """Λ(q2) = (a1 + a2 sin²q2) a2 − a3² cos²q2 (SPEC; the paper's Λ is garbled)."""
    s, c = jnp.sin(q[1]), jnp.cos(q[1])
    return (rig.a1 + rig.a2 * s**2) * rig.a2 - rig.a3**2 * c**2


def inverse_inertia(rig: Rig, q: Array) -> Array:
    """M(q2)⁻¹ by the 2×2 adjugate formula, shape (2, 2)."""
    s, c = jnp.sin(q[1]), jnp.cos(q[1])
    det = inertia_determinant(rig, q)
    m11 = rig.a1 + rig.a2 * s**2
    m12 = rig.a3 * c
    return jnp.stack([jnp.stack([rig.a2 + 0.0 * c, -m12]), jnp.stack([-m12, m11])]) / det


def potential_energy(rig: Rig, q: Array) -> Array:
    """V(q2) = −a4 cos q2 [J] (eq. 27 corrected: the printed sign is wrong, SPEC)."""
    return -rig.a4 * jnp.cos(q[1])


def hamiltonian(rig: Rig, q: Array, p: Array) -> Array:
    """H(q, p) = ½ pᵀM⁻¹p + V(q) [J] (eq. 1)."""
    dq = velocities(rig, q, p)
    return 0.5 * (p[0] * dq[0] + p[1] * dq[1]) + potential_energy(rig, q)


def velocity_components(rig: Rig, q2: Array, p1: Array, p2: Array) -> tuple[Array, Array]:
    """(q̇1, q̇2) = M(q2)⁻¹ (p1, p2) as two scalars [rad/s] (eq. 4).

    Written out elementwise, with no 2-vector built: batched with vmap, tiny matrix
    products become batched dots, and small stacked vectors layout copies, that XLA's
    CPU backend runs several times slower than the same arithmetic on scalars.
    """
    s, c = jnp.sin(q2), jnp.cos(q2)
    m11 = rig.a1 + rig.a2 * s**2
    m12 = rig.a3 * c
    det = m11 * rig.a2 - m12**2
    return (rig.a2 * p1 - m12 * p2) / det, (-m12 * p1 + m11 * p2) / det


def hamiltonian_rates(rig: Rig, q2: Array, p1: Array, p2: Array) -> tuple[Array, Array, Array]:
    """(q̇1, q̇2, ∂H/∂q2) at (q2, p) as three scalars; ∂H/∂q1 = 0.

    ∂H/∂q2 = −½ q̇ᵀ(∂M/∂q2)q̇ + a4 sin q2 (∂M⁻¹/∂q2 = −M⁻¹(∂M/∂q2)M⁻¹), written out elementwise
    (see :func:`velocity_components`); the mechanics of the plant's rate and of the cheap steps.
    """
    dq1, dq2 = velocity_components(rig, q2, p1, p2)
    s, c = jnp.sin(q2), jnp.cos(q2)
    dm11, dm12 = 2.0 * rig.a2 * s * c, -rig.a3 * s
    return dq1, dq2, -0.5 * (dm11 * dq1**2 + 2.0 * dm12 * dq1 * dq2) + rig.a4 * s


def velocities(rig: Rig, q: Array, p: Array) -> Array:
    """q̇ = M(q)⁻¹ p [rad/s] (eq. 4), shape (2,) (see :func:`velocity_components`)."""
    return jnp.stack(velocity_components(rig, q[1], p[0], p[1]))


def momenta(rig: Rig, q: Array, dq: Array) -> Array:
    """p = M(q) q̇, shape (2,) (elementwise, see :func:`velocities`)."""
    s, c = jnp.sin(q[1]), jnp.cos(q[1])
    m11 = rig.a1 + rig.a2 * s**2
    m12 = rig.a3 * c
    return jnp.stack([m11 * dq[0] + m12 * dq[1], m12 * dq[0] + rig.a2 * dq[1]])
