"""High-level simulation: one start, either mode, as a table of named columns.

This is the layer the command line and the notebooks use. The pure, batched
building block is :func:`idapbc_jax.rollout`.
"""

from __future__ import annotations

from functools import partial

import jax
import jax.numpy as jnp
import numpy as np
from jax import Array

from ._certificate import hd_total
from ._closed_loop import closed_loop_torque, initial_state
from ._integrate import DEFAULT_OUTPUT_DT
from ._params import Experiment, ParameterError, System
from ._plant import velocities
from ._rollout import check_mode, rollout, sample_count

__all__ = ["TABLE_COLUMNS", "simulate", "trajectory_columns"]

TABLE_COLUMNS = ("t", "q1", "q2", "dq1", "dq2", "u", "z", "z_hat", "Hd")
"""Columns of a simulated table: t [s], q1, q2 [rad], dq1, dq2 [rad/s], u [N m], z, ẑ [rad], Hd_total [J]."""


@jax.jit
def trajectory_columns(system: System, experiment: Experiment, t: Array, x: Array, u: Array) -> dict:
    """The columns of :data:`TABLE_COLUMNS` from states x (N, 6) and torques u (N,)."""
    dq = jax.vmap(lambda v: velocities(system.rig, v[:2], v[2:4]))(x)
    hd = jax.vmap(lambda v: hd_total(system, experiment, v))(x)
    return {
        "t": t,
        "q1": x[:, 0],
        "q2": x[:, 1],
        "dq1": dq[:, 0],
        "dq2": dq[:, 1],
        "u": u,
        "z": x[:, 4],
        "z_hat": x[:, 5],
        "Hd": hd,
    }


@partial(jax.jit, static_argnums=(3, 4))
def _table(system, experiment, x0, n, mode, key):
    r = rollout(system, experiment, x0, n, mode, key=key)
    t, x, u = r.t, r.x, r.u
    if mode == "continuous":  # the output grid closes at t = duration
        t = jnp.append(t, n * experiment.sample_period)
        x = jnp.concatenate([x, r.x_final[None]])
        u = jnp.append(u, closed_loop_torque(system, experiment, r.x_final))
    return trajectory_columns(system, experiment, t, x, u)


def simulate(
    system: System,
    experiment: Experiment,
    x0,
    duration: float,
    mode: str = "sampled",
    *,
    key: Array | None = None,
    output_dt: float = DEFAULT_OUTPUT_DT,
) -> dict[str, np.ndarray]:
    """Simulate one start and return the columns of :data:`TABLE_COLUMNS` as numpy arrays.

    **Arguments:**
    - ``x0``: (q1, q2, dq1, dq2) [rad, rad/s], optionally followed by z and ẑ;
    - ``mode="sampled"``: one row per sample Ts; ``"continuous"``: one row per ``output_dt``
      [s] (default 1 ms), the integrator step staying Ts/substeps (rounded to divide output_dt).

    **Returns:** {column: array}, t_k = k·dt for k < N = round(duration/dt) (sampled: the torque
    of row k is held over [t_k, t_k + Ts)), and in continuous mode also k = N (t = duration).
    """
    check_mode(mode)
    x0 = np.asarray(x0, dtype=float)
    if x0.shape not in ((4,), (5,), (6,)):
        raise ParameterError(f"x0 needs 4 values (q1, q2, dq1, dq2), optionally z and z_hat; got {x0.size}")
    if not np.all(np.isfinite(x0)):
        raise ParameterError(f"x0 must be finite, got {x0.tolist()}")
    state = initial_state(system.rig, *x0)
    if mode == "continuous":  # the output grid: Ts has no other meaning in continuous time
        h = experiment.sample_period / experiment.substeps
        experiment = experiment.replace(sample_period=output_dt, substeps=sample_count(output_dt, h))
    n = sample_count(duration, experiment.sample_period)
    cols = _table(system, experiment, state, n, mode, key)
    return {k: np.asarray(v) for k, v in cols.items()}
