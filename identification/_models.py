"""The two models that are fitted, as pure functions of a parameter dict.

(a) one actuated joint with Dahl friction (rotary: rad, N m, kg m²; prismatic: m, N, kg)::

        J q̈ = u − f − offset,   f = σ0 z + fv q̇,   ż = q̇ − (σ0/fc)|q̇| z

    state (q, q̇, z);
(b) the full Furuta plant of the core (eq. 5), driven by u − offset, with J the arm's own inertia
    I1 of Table I; state (q1, q2, p1, p2, z).

Both are integrated sample by sample with the input held (ZOH), by the core's exponential
integrator (the Dahl decay and its coupling into the momentum integrated exactly).
"""

from __future__ import annotations

import jax
import jax.numpy as jnp
from jax import Array

from idapbc_jax import Dahl, Experiment, Rig, System, etdrk4_step, momenta, plant_sample_step

__all__ = ["PARAMETERS", "POSITIVE", "MODELS", "joint_sample_step", "simulate_window", "initial_state", "n_joints"]

PARAMETERS = ("sigma0", "fc", "fv", "inertia", "offset")
POSITIVE = ("sigma0", "fc", "fv", "inertia")
MODELS = ("joint", "furuta")


def n_joints(model: str) -> int:
    return 1 if model == "joint" else 2


def _joint_rate(p: dict, x: Array, u: Array) -> Array:
    q, v, z = x[0], x[1], x[2]
    lam = p["sigma0"] / p["fc"] * jnp.abs(v)
    acc = (u - p["sigma0"] * z - p["fv"] * v - p["offset"]) / p["inertia"]
    return jnp.stack([v + 0.0 * q, acc, v - lam * z])


def joint_sample_step(p: dict, x: Array, u: Array, dt: float, substeps: int) -> Array:
    """The joint's state after one sample of held input u."""
    h = dt / substeps
    coupling = jnp.zeros((3, 3), dtype=x.dtype).at[1, 2].set(-p["sigma0"] / p["inertia"])

    def sub(xx, _):
        lam = p["sigma0"] / p["fc"] * jnp.abs(xx[1])
        decay = jnp.stack([0.0 * lam, 0.0 * lam, lam])
        return etdrk4_step(lambda v: _joint_rate(p, v, u), xx, decay, h, coupling), None

    x_new, _ = jax.lax.scan(sub, x, None, length=substeps)
    return x_new


def _furuta_system(p: dict, rig: Rig) -> System:
    return System(rig=rig.replace(I1=p["inertia"]), friction=Dahl(sigma0=p["sigma0"], fc=p["fc"], fv=p["fv"]))


def initial_state(model: str, p: dict, q0: Array, v0: Array, z0: Array, rig: Rig | None = None) -> Array:
    """Model state from positions q0, velocities v0 (each (n_joints,)) and the bristle state z0."""
    if model == "joint":
        return jnp.stack([q0[0], v0[0], z0])
    sysm = _furuta_system(p, rig)
    return jnp.concatenate([q0, momenta(sysm.rig, q0, v0), z0[None]])


def simulate_window(
    model: str, p: dict, x0: Array, u: Array, dt: float, substeps: int, rig: Rig | None = None
) -> tuple[Array, Array]:
    """Positions (W, n_joints) at the W samples after x0 under the inputs u (W,), and the states."""
    if model == "joint":

        def step(x, uk):
            x_new = joint_sample_step(p, x, uk, dt, substeps)
            return x_new, x_new

        _, xs = jax.lax.scan(step, x0, u)
        return xs[:, :1], xs
    sysm = _furuta_system(p, rig)
    exp = Experiment(sample_period=dt, substeps=substeps)

    def step_f(y, uk):
        y_new = plant_sample_step(sysm, exp, y, uk - p["offset"])
        return y_new, y_new

    _, ys = jax.lax.scan(step_f, x0, u)
    return ys[:, :2], ys
