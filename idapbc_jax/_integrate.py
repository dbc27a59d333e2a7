"""Fixed-step integration of the closed loop in ``lax.scan``.

The bristle states z and ẑ are stiff: their rate λ = (σ0/fc)|q̇1| reaches
~1.9·10⁵ s⁻¹ at 50 rad/s. Each step is the fourth-order exponential
Runge-Kutta method of Cox and Matthews (ETDRK4, J. Comput. Phys. 176, 2002)
with the diagonal linear part L = diag(0, 0, 0, 0, −λ, −λ̂) frozen at the
start of the step: the bristle relaxation is integrated exactly, whatever λh,
and the rest (the mechanics and the slowly varying forcing) at fourth order.
For the components with L = 0 the step *is* classical RK4.

    a  = e^{Lh/2} x + (h/2) φ1(Lh/2) N(x)
    b  = e^{Lh/2} x + (h/2) φ1(Lh/2) N(a)
    c  = e^{Lh/2} a + (h/2) φ1(Lh/2) (2N(b) − N(x))
    x⁺ = e^{Lh} x + h[(φ1 − 3φ2 + 4φ3) N(x) + (2φ2 − 4φ3)(N(a) + N(b)) + (4φ3 − φ2) N(c)]

with N(x) = f(x) − Lx and φk the usual φ-functions evaluated at Lh.
"""

from __future__ import annotations

import math
from collections.abc import Callable
from typing import NamedTuple

import jax
import jax.numpy as jnp
from jax import Array

from ._closed_loop import closed_loop_rate, closed_loop_torque
from ._dahl import dahl_decay_rate
from ._params import Experiment, System
from ._plant import velocities

__all__ = [
    "phi_functions",
    "etdrk4_step",
    "closed_loop_step",
    "ContinuousRollout",
    "rollout_continuous",
    "DEFAULT_DT",
    "DEFAULT_OUTPUT_DT",
]

DEFAULT_DT = 1e-4
"""Default integrator step of continuous-time simulation [s]."""
DEFAULT_OUTPUT_DT = 1e-3
"""Default spacing of continuous-time output samples [s]."""

_SERIES_TERMS = 16
_SERIES_RADIUS = 0.5


def phi_functions(z: Array) -> tuple[Array, Array, Array, Array]:
    """(eᶻ, φ1(z), φ2(z), φ3(z)), φk(z) = Σ_j zʲ/(j+k)!, elementwise.

    Near 0 (|z| < 0.5) by the Taylor series (16 terms), elsewhere by the
    recurrences φ1 = (eᶻ − 1)/z, φ_{k+1} = (φk − 1/k!)/z. Differentiable
    everywhere (the two branches never see each other's singular inputs).
    """
    small = jnp.abs(z) < _SERIES_RADIUS
    zl = jnp.where(small, -1.0, z)
    e_l = jnp.exp(zl)
    p1_l = jnp.expm1(zl) / zl
    p2_l = (p1_l - 1.0) / zl
    p3_l = (p2_l - 0.5) / zl
    zs = jnp.where(small, z, 0.0)
    p1_s = jnp.zeros_like(zs)
    p2_s = jnp.zeros_like(zs)
    p3_s = jnp.zeros_like(zs)
    zpow = jnp.ones_like(zs)
    for j in range(_SERIES_TERMS):
        p1_s = p1_s + zpow / math.factorial(j + 1)
        p2_s = p2_s + zpow / math.factorial(j + 2)
        p3_s = p3_s + zpow / math.factorial(j + 3)
        zpow = zpow * zs
    e = jnp.where(small, jnp.exp(zs), e_l)
    return (
        e,
        jnp.where(small, p1_s, p1_l),
        jnp.where(small, p2_s, p2_l),
        jnp.where(small, p3_s, p3_l),
    )


def etdrk4_step(rate: Callable[[Array], Array], x: Array, decay: Array, h: float) -> Array:
    """One ETDRK4 step of ẋ = rate(x) with linear part L = −decay (elementwise, ≥ 0)."""
    lin = -decay
    e_h, p1_h, p2_h, p3_h = phi_functions(lin * h)
    e_2, p1_2, _, _ = phi_functions(lin * (0.5 * h))

    def nonlinear(v):
        return rate(v) - lin * v

    n_x = nonlinear(x)
    a = e_2 * x + 0.5 * h * p1_2 * n_x
    n_a = nonlinear(a)
    b = e_2 * x + 0.5 * h * p1_2 * n_a
    n_b = nonlinear(b)
    c = e_2 * a + 0.5 * h * p1_2 * (2.0 * n_b - n_x)
    n_c = nonlinear(c)
    w1 = p1_h - 3.0 * p2_h + 4.0 * p3_h
    w23 = 2.0 * p2_h - 4.0 * p3_h
    w4 = 4.0 * p3_h - p2_h
    return e_h * x + h * (w1 * n_x + w23 * (n_a + n_b) + w4 * n_c)


def closed_loop_step(system: System, experiment: Experiment, x: Array, h: float) -> Array:
    """One step of the continuous-time closed loop, state shape (6,)."""
    dq1 = velocities(system.rig, x[:2], x[2:4])[0]
    lam = dahl_decay_rate(system.friction, dq1)
    lam_hat = dahl_decay_rate(system.controller_friction, dq1)
    zero = 0.0 * lam
    decay = jnp.stack([zero, zero, zero, zero, lam, lam_hat])
    return etdrk4_step(lambda v: closed_loop_rate(system, experiment, v), x, decay, h)


class ContinuousRollout(NamedTuple):
    """Output of :func:`rollout_continuous` (one initial condition).

    t (N+1,) [s]; x (N+1, 6) states (q1, q2, p1, p2, z, ẑ); u (N+1,) torque [N m].
    """

    t: Array
    x: Array
    u: Array


def rollout_continuous(
    system: System,
    experiment: Experiment,
    x0: Array,
    n_outputs: int,
    output_dt: float = DEFAULT_OUTPUT_DT,
    steps_per_output: int = 10,
) -> ContinuousRollout:
    """Integrate the continuous-time closed loop for n_outputs × output_dt seconds.

    Pure and jit-able with ``n_outputs`` and ``steps_per_output`` static; the
    integrator step is output_dt/steps_per_output (default 0.1 ms). Returns the
    state and torque at every output time, starting with x0.
    """
    h = output_dt / steps_per_output

    def inner(x, _):
        return closed_loop_step(system, experiment, x, h), None

    def outer(x, _):
        x_new, _ = jax.lax.scan(inner, x, None, length=steps_per_output)
        return x_new, x_new

    _, xs = jax.lax.scan(outer, x0, None, length=n_outputs)
    xs = jnp.concatenate([x0[None], xs], axis=0)
    us = jax.vmap(lambda v: closed_loop_torque(system, experiment, v))(xs)
    t = jnp.arange(n_outputs + 1) * output_dt
    return ContinuousRollout(t=t, x=xs, u=us)
