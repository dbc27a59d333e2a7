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


def phi_functions(z: Array) -> tuple[Array, Array, Array, Array, Array]:
    """(eᶻ, φ1(z), φ2(z), φ3(z), φ4(z)), φk(z) = Σ_j zʲ/(j+k)!, elementwise.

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
    p4_l = (p3_l - 1.0 / 6.0) / zl
    zs = jnp.where(small, z, 0.0)
    series = [jnp.zeros_like(zs) for _ in range(4)]
    zpow = jnp.ones_like(zs)
    for j in range(_SERIES_TERMS):
        for k in range(4):
            series[k] = series[k] + zpow / math.factorial(j + k + 1)
        zpow = zpow * zs
    e = jnp.where(small, jnp.exp(zs), e_l)
    large = (p1_l, p2_l, p3_l, p4_l)
    return (e,) + tuple(jnp.where(small, series[k], large[k]) for k in range(4))


class _PhiOperators:
    """φk(hL) applied to vectors, for L = −diag(decay) + C.

    C (n, n) couples stiff components j into non-stiff rows i (decay_i = 0),
    e.g. the friction torque −σ0 z in ṗ1. For such an upper-triangular L the
    matrix functions are exact in closed form: φk(hL)v = φk(x)⊙v +
    hC(φ_{k+1}(x)⊙v) with x = −h·decay (divided differences, φk(x) = 1/k! +
    xφ_{k+1}(x)); e^{hL}v = eˣ⊙v + hC(φ1(x)⊙v).
    """

    def __init__(self, decay: Array, coupling: Array | None, h: float):
        self.h = h
        self.c = coupling
        self.phi = phi_functions(-decay * h)

    def apply(self, k: int, v: Array) -> Array:
        out = self.phi[k] * v
        if self.c is not None:
            out = out + self.h * (self.c @ (self.phi[k + 1] * v))
        return out


def etdrk4_step(
    rate: Callable[[Array], Array],
    x: Array,
    decay: Array,
    h: float,
    coupling: Array | None = None,
) -> Array:
    """One ETDRK4 step of ẋ = rate(x) with linear part L = −diag(decay) + coupling.

    ``decay`` (n,) ≥ 0 is frozen over the step; ``coupling`` (n, n), optional,
    may only have entries in rows whose decay is 0 (see :class:`_PhiOperators`).
    With decay = 0 and no coupling this is classical RK4.
    """
    lin_diag = -decay
    full = _PhiOperators(decay, coupling, h)
    half = _PhiOperators(decay, coupling, 0.5 * h)

    def nonlinear(v):
        r = rate(v) - lin_diag * v
        if coupling is not None:
            r = r - coupling @ v
        return r

    # The four stages run in a lax.scan so that the vector field appears once in
    # the compiled graph (unrolled, the gradient of a step compiles ~5x slower).
    weights = jnp.array([[1.0, -3.0, 4.0], [0.0, 2.0, -4.0], [0.0, 2.0, -4.0], [0.0, -1.0, 4.0]], dtype=x.dtype)
    ex_half = half.apply(0, x)

    def stage(carry, k):
        s, n0, a, incr = carry
        nk = nonlinear(s)
        n0 = jnp.where(k == 0, nk, n0)
        w = weights[k]
        incr = incr + w[0] * full.apply(1, nk) + w[1] * full.apply(2, nk) + w[2] * full.apply(3, nk)
        # next stage input: a (k=0), b (k=1), c (k=2); unused after k=3
        base = jnp.where(k == 2, half.apply(0, a), ex_half)
        forcing = jnp.where(k == 2, 2.0 * nk - n0, nk)
        s_next = base + 0.5 * h * half.apply(1, forcing)
        a = jnp.where(k == 0, s_next, a)
        return (s_next, n0, a, incr), None

    zeros = jnp.zeros_like(x)
    (_, _, _, incr), _ = jax.lax.scan(stage, (x, zeros, zeros, zeros), jnp.arange(4))
    return full.apply(0, x) + h * incr


def friction_coupling(system: System, n: int, observer_gain: Array | None = None) -> Array:
    """C with C[p1, z] = −σ0 (and C[p1, ẑ] = observer_gain), shape (n, n)."""
    sigma0 = jnp.asarray(system.friction.sigma0)
    c = jnp.zeros((n, n), dtype=sigma0.dtype)
    c = c.at[2, 4].set(-sigma0)
    if observer_gain is not None:
        c = c.at[2, 5].set(observer_gain)
    return c


def closed_loop_step(system: System, experiment: Experiment, x: Array, h: float) -> Array:
    """One step of the continuous-time closed loop, state shape (6,)."""
    dq1 = velocities(system.rig, x[:2], x[2:4])[0]
    lam = dahl_decay_rate(system.friction, dq1)
    lam_hat = dahl_decay_rate(system.controller_friction, dq1)
    zero = 0.0 * lam
    decay = jnp.stack([zero, zero, zero, zero, lam, lam_hat])
    gain = None
    if experiment.compensation:
        # u_fric = ... + σ0 ẑ enters ṗ1 linearly unless the torque saturates
        gain = jnp.asarray(system.controller_friction.sigma0) + zero
        if experiment.saturate:
            u = closed_loop_torque(system, experiment.replace(saturate=False), x)
            gain = jnp.where(jnp.abs(u) < experiment.torque_limit, gain, zero)
    coupling = friction_coupling(system, 6, gain)
    return etdrk4_step(lambda v: closed_loop_rate(system, experiment, v), x, decay, h, coupling)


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
    t = jnp.arange(n_outputs + 1, dtype=xs.dtype) * output_dt
    return ContinuousRollout(t=t, x=xs, u=us)
