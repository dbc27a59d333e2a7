"""The generic IDA-PBC law for mechanical systems of underactuation degree one.

A design is given by callables (eqs. 1, 6-7, 9-11)::

    inertia(q) -> M (n, n)          potential(q) -> V ()
    desired_inertia(q) -> Md (n, n) desired_potential(q) -> Vd ()
    interconnection(q, p) -> J2 (n, n), skew-symmetric
    input_matrix: G (n, n-1), constant

and every gradient is taken by automatic differentiation, so a user can check
a new design (the matching residuals) and get its control law without writing
a single derivative. :mod:`idapbc_jax._furuta_design` supplies the paper's
design for the Furuta pendulum, both as such callables and in closed form.
"""

from __future__ import annotations

from collections.abc import Callable
from typing import NamedTuple

import jax
import jax.numpy as jnp
from jax import Array

__all__ = [
    "IdaPbcDesign",
    "annihilator",
    "energy_shaping",
    "damping_injection",
    "ida_pbc_law",
    "matching_residuals",
]


class IdaPbcDesign(NamedTuple):
    """Callables of an IDA-PBC design (shapes for a system with n joints).

    inertia: q -> M(q), (n, n); potential: q -> V(q), ();
    desired_inertia: q -> Md(q), (n, n); desired_potential: q -> Vd(q), ();
    interconnection: (q, p) -> J2(q, p), (n, n); input_matrix: G, (n, m).
    """

    inertia: Callable[[Array], Array]
    potential: Callable[[Array], Array]
    desired_inertia: Callable[[Array], Array]
    desired_potential: Callable[[Array], Array]
    interconnection: Callable[[Array, Array], Array]
    input_matrix: Array


def annihilator(G: Array) -> Array:
    """G⊥, a full-rank left annihilator of G (G⊥ G = 0), shape (n − m, n).

    Taken from the left singular vectors of G; for G = [1, 0]ᵀ it is ±[0, 1].
    The sign is normalised so that the largest entry of each row is positive.
    """
    G = jnp.atleast_2d(jnp.asarray(G).T).T
    n, m = G.shape
    u, _, _ = jnp.linalg.svd(G, full_matrices=True)
    gp = u[:, m:].T
    idx = jnp.argmax(jnp.abs(gp), axis=1)
    sign = jnp.sign(gp[jnp.arange(n - m), idx])
    return gp * sign[:, None]


def _kinetic(matrix_fn: Callable[[Array], Array], q: Array, p: Array) -> Array:
    """pᵀ A(q)⁻¹ p for A = matrix_fn(q)."""
    return p @ jnp.linalg.solve(matrix_fn(q), p)


def _hamiltonian(design: IdaPbcDesign, q: Array, p: Array) -> Array:
    return 0.5 * _kinetic(design.inertia, q, p) + design.potential(q)


def _desired_hamiltonian(design: IdaPbcDesign, q: Array, p: Array) -> Array:
    return 0.5 * _kinetic(design.desired_inertia, q, p) + design.desired_potential(q)


def energy_shaping(design: IdaPbcDesign, q: Array, p: Array) -> Array:
    """u_es = (GᵀG)⁻¹Gᵀ [∇qH − Md M⁻¹ ∇qHd + J2 Md⁻¹ p] (eq. 11), shape (m,)."""
    G = jnp.atleast_2d(jnp.asarray(design.input_matrix).T).T
    M = design.inertia(q)
    Md = design.desired_inertia(q)
    grad_h = jax.grad(_hamiltonian, argnums=1)(design, q, p)
    grad_hd = jax.grad(_desired_hamiltonian, argnums=1)(design, q, p)
    inner = grad_h - Md @ jnp.linalg.solve(M, grad_hd) + design.interconnection(q, p) @ jnp.linalg.solve(Md, p)
    return jnp.linalg.solve(G.T @ G, G.T @ inner)


def damping_injection(design: IdaPbcDesign, kv: Array, q: Array, p: Array) -> Array:
    """u_di = −Kv Gᵀ Md⁻¹ p (eq. 11), shape (m,). ``kv`` scalar or (m, m)."""
    G = jnp.atleast_2d(jnp.asarray(design.input_matrix).T).T
    y = G.T @ jnp.linalg.solve(design.desired_inertia(q), p)
    kv = jnp.asarray(kv)
    return -(kv @ y if kv.ndim == 2 else kv * y)


def ida_pbc_law(design: IdaPbcDesign, kv: Array, q: Array, p: Array) -> Array:
    """u_es + u_di of eq. (11) (no friction compensation), shape (m,)."""
    return energy_shaping(design, q, p) + damping_injection(design, kv, q, p)


def matching_residuals(design: IdaPbcDesign, q: Array, p: Array) -> tuple[Array, Array]:
    """Residuals of the matching equations (9) and (10), each shape (n − m,).

    kinetic:   G⊥ { ∇q(pᵀM⁻¹p) − Md M⁻¹ ∇q(pᵀMd⁻¹p) + 2 J2 Md⁻¹ p }
    potential: G⊥ { ∇q V − Md M⁻¹ ∇q Vd }

    Both vanish identically for a valid design; evaluate them at sample
    states to check one.
    """
    G = jnp.asarray(design.input_matrix)
    gp = annihilator(G)
    M = design.inertia(q)
    Md = design.desired_inertia(q)
    gk = jax.grad(lambda qq: _kinetic(design.inertia, qq, p))(q)
    gkd = jax.grad(lambda qq: _kinetic(design.desired_inertia, qq, p))(q)
    kinetic = gp @ (gk - Md @ jnp.linalg.solve(M, gkd) + 2.0 * design.interconnection(q, p) @ jnp.linalg.solve(Md, p))
    gv = jax.grad(design.potential)(q)
    gvd = jax.grad(design.desired_potential)(q)
    potential = gp @ (gv - Md @ jnp.linalg.solve(M, gvd))
    return kinetic, potential
