"""The stability certificate (eqs. 17, 21).

    Hd_total = Hd(q, p) + ½ σ0 z̃²,   z̃ = z − ẑ
    dHd_total/dt = −kv ([Md⁻¹p]_1)² − σ0² (|q̇1|/fc) z̃² ≤ 0

The identity holds along the continuous-time closed loop with compensation,
without saturation and with exact friction parameters. ``hd_total_rate``
differentiates Hd_total along the simulated vector field (automatic
differentiation), ``hd_total_rate_closed_form`` is the right side above; a
test checks that they agree.
"""

from __future__ import annotations

import jax
import jax.numpy as jnp
from jax import Array

from ._closed_loop import closed_loop_rate
from ._furuta_design import desired_hamiltonian, passive_output
from ._params import Experiment, System
from ._plant import velocities

__all__ = ["hd_total", "hd_total_rate", "hd_total_rate_closed_form"]


def hd_total(system: System, experiment: Experiment, x: Array) -> Array:
    """Hd_total(x) = Hd(q, p) + ½σ0(z − ẑ)² [J] for x = (q1, q2, p1, p2, z, ẑ)."""
    q, p = x[:2], x[2:4]
    hd = desired_hamiltonian(system.rig, system.gains, experiment.qd1, q, p)
    return hd + 0.5 * system.friction.sigma0 * (x[4] - x[5]) ** 2


def hd_total_rate(system: System, experiment: Experiment, x: Array) -> Array:
    """∇Hd_total(x) · ẋ along the continuous closed loop [W]."""
    grad = jax.grad(lambda v: hd_total(system, experiment, v))(x)
    return grad @ closed_loop_rate(system, experiment, x)


def hd_total_rate_closed_form(system: System, experiment: Experiment, x: Array) -> Array:
    """−kv([Md⁻¹p]_1)² − σ0²(|q̇1|/fc) z̃² [W] (eq. 21)."""
    q, p = x[:2], x[2:4]
    w = passive_output(system.rig, system.gains, q, p)
    dq1 = velocities(system.rig, q, p)[0]
    f = system.friction
    zt = x[4] - x[5]
    return -system.gains.kv * w**2 - f.sigma0**2 * jnp.abs(dq1) / f.fc * zt**2
