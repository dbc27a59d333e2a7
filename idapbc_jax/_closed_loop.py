"""The closed loop: plant + Dahl friction + observer + IDA-PBC law (eqs. 5, 30-31).

Continuous-time state ``x = (q1, q2, p1, p2, z, ẑ)``, shape (6,): angles
[rad], momenta [kg m²/s], plant bristle state z [rad], observer state ẑ [rad].
"""

from __future__ import annotations

import jax.numpy as jnp
from jax import Array

from ._dahl import dahl_force, dahl_rate
from ._furuta_design import furuta_ida_pbc, passive_output
from ._observer import observer_rate
from ._params import Dahl, Experiment, Rig, System
from ._plant import hamiltonian_rates, momenta, velocities

__all__ = [
    "friction_compensation",
    "control_torque",
    "plant_rate",
    "closed_loop_rate",
    "closed_loop_torque",
    "controller_momenta",
    "controller_passive_output",
    "initial_state",
]


def friction_compensation(friction: Dahl, dq1: Array, zhat: Array) -> Array:
    """u_fric = fv q̇1 + σ0 ẑ [N m] (eq. 30)."""
    return friction.fv * dq1 + friction.sigma0 * zhat


def control_torque(
    system: System, experiment: Experiment, q: Array, p: Array, zhat: Array, compensate: Array | None = None
) -> Array:
    """u = u_es + u_di (+ u_fric if compensating), saturated if asked [N m].

    With a motor (``system.motor``, :class:`~idapbc_jax.Motor`), u is the torque command g·V of
    the driver's voltage V: it adds the back-EMF compensation b v̂1 where the motor says so, and
    saturates at the motor's g·voltage_limit (:meth:`System.torque_limit`).

    ``q``, ``p`` are what the controller believes (in continuous time the true q and
    :func:`controller_momenta`, in the sampled twin measurements and estimates);
    q̇1 = [M̂⁻¹p]_1, with M̂ the inertia of ``system.controller_rig``. ``compensate``, where
    given, multiplies u_fric (a traced 0/1 switch: a log whose compensation was switched on
    part-way; ``experiment.compensation`` False still leaves u_fric out).
    """
    rig = system.controller_rig
    u = furuta_ida_pbc(rig, system.gains, experiment.qd1, q, p)
    if experiment.compensation:
        dq1 = velocities(rig, q, p)[0]
        u_fric = friction_compensation(system.controller_friction, dq1, zhat)
        u = u + (u_fric if compensate is None else compensate * u_fric)
    if system.motor is not None and system.motor.compensate_back_emf:
        u = u + system.back_emf_command * velocities(rig, q, p)[0]  # the driver's n km v̂1, as torque
    if experiment.saturate:
        limit = system.torque_limit(experiment)
        u = jnp.clip(u, -limit, limit)
    return u


def plant_rate(rig: Rig, friction: Dahl, y: Array, u: Array) -> Array:
    """Plant with Dahl friction (eq. 5), state y = (q1, q2, p1, p2, z), shape (5,).

    q̇ = M⁻¹p, ṗ = −∇qH + G(u − f) − e2 b2 q̇2, ż = q̇1 − (σ0/fc)|q̇1|z, G = e1, with
    ∂H/∂q1 = 0 and ∂H/∂q2 = −½ q̇ᵀ(∂M/∂q2)q̇ + a4 sin q2 (∂M⁻¹/∂q2 = −M⁻¹(∂M/∂q2)M⁻¹),
    written out elementwise; a test checks it against ``jax.grad`` of :func:`hamiltonian`.
    ``rig.b2`` is the pendulum joint's viscous friction (0 in eq. 5).
    """
    z = y[4]
    dq1, dq2, dh2 = hamiltonian_rates(rig, y[1], y[2], y[3])
    f = dahl_force(friction, z, dq1)
    return jnp.stack([dq1, dq2, u - f, -dh2 - rig.b2 * dq2, dahl_rate(friction, z, dq1)])


def controller_momenta(system: System, q: Array, p: Array) -> Array:
    """p̂ = M̂(q) M(q)⁻¹ p: the momenta the controller computes from the true q and q̇ with its
    model rig M̂ (``system.controller_rig``); ``p`` itself when the model is the rig, shape (2,)."""
    if system.model_rig is None:
        return p
    return momenta(system.model_rig, q, velocities(system.rig, q, p))


def controller_passive_output(system: System, x: Array) -> Array:
    """The passive output y = [M̂d⁻¹p̂]_1 the controller feeds its observer at state x, with
    its model rig (``system.controller_rig``) and :func:`controller_momenta`."""
    q = x[:2]
    return passive_output(system.controller_rig, system.gains, q, controller_momenta(system, q, x[2:4]))


def closed_loop_torque(system: System, experiment: Experiment, x: Array) -> Array:
    """The torque the continuous-time controller applies at state x [N m]."""
    q = x[:2]
    return control_torque(system, experiment, q, controller_momenta(system, q, x[2:4]), x[5])


def closed_loop_rate(system: System, experiment: Experiment, x: Array) -> Array:
    """ẋ of the continuous-time closed loop (eqs. 5, 30, 31), shape (6,)."""
    zhat = x[5]
    u = closed_loop_torque(system, experiment, x)
    dy = plant_rate(system.rig, system.plant_friction, x[:5], u)
    dq1 = dy[0]
    w = controller_passive_output(system, x)
    dzhat = observer_rate(system.controller_friction, zhat, dq1, w)
    return jnp.concatenate([dy, dzhat[None]])


def initial_state(rig: Rig, q1, q2, dq1=0.0, dq2=0.0, z=0.0, zhat=0.0) -> Array:
    """x0 = (q1, q2, p1, p2, z, ẑ) from angles [rad] and rates [rad/s]."""
    q = jnp.stack([jnp.asarray(q1, dtype=float), jnp.asarray(q2, dtype=float)])
    dq = jnp.stack([jnp.asarray(dq1, dtype=float), jnp.asarray(dq2, dtype=float)])
    p = momenta(rig, q, dq)
    return jnp.concatenate([q, p, jnp.stack([jnp.asarray(z, dtype=float), jnp.asarray(zhat, dtype=float)])])
