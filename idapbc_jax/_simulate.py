"""High-level simulation: one start, either mode, as a table of named columns.

This is the layer the command line and the notebooks use. The pure, batched
building blocks are :func:`rollout_continuous` and :func:`rollout_sampled`.
"""

from __future__ import annotations

import math
from functools import partial

import jax
import numpy as np
from jax import Array

from ._certificate import hd_total
from ._closed_loop import initial_state
from ._integrate import DEFAULT_OUTPUT_DT, rollout_continuous
from ._params import Experiment, ParameterError, System
from ._plant import velocities
from ._twin import rollout_sampled

__all__ = ["TABLE_COLUMNS", "simulate", "number_of_steps", "trajectory_columns"]

TABLE_COLUMNS = ("t", "q1", "q2", "dq1", "dq2", "u", "z", "z_hat", "Hd")
MODES = ("continuous", "sampled")


def number_of_steps(duration: float, step: float) -> int:
    """round(duration/step), at least 1; raises ParameterError on bad input."""
    if not (isinstance(duration, (int, float)) and math.isfinite(duration) and duration > 0):
        raise ParameterError(f"duration must be a positive finite number of seconds, got {duration!r}")
    return max(1, int(round(duration / step)))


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


@partial(jax.jit, static_argnums=(3, 4, 5))
def _continuous(system, experiment, x0, n, output_dt, spo):
    return rollout_continuous(system, experiment, x0, n, output_dt, spo)


@partial(jax.jit, static_argnums=(3,))
def _sampled(system, experiment, x0, n, key):
    return rollout_sampled(system, experiment, x0, n, key)


def simulate(
    system: System,
    experiment: Experiment,
    x0,
    duration: float,
    mode: str = "sampled",
    *,
    key: Array | None = None,
    output_dt: float = DEFAULT_OUTPUT_DT,
    steps_per_output: int = 10,
) -> dict[str, np.ndarray]:
    """Simulate one start and return the columns of :data:`TABLE_COLUMNS` as numpy arrays.

    ``x0``: (q1, q2, dq1, dq2) [rad, rad/s], optionally followed by z and ẑ.
    ``mode="sampled"``: one row per sample (Ts); ``"continuous"``: one row per
    ``output_dt`` (default 1 ms), integrator step output_dt/steps_per_output.
    """
    if mode not in MODES:
        raise ParameterError(f"mode must be one of {MODES}, got {mode!r}")
    x0 = np.asarray(x0, dtype=float)
    if x0.shape not in ((4,), (5,), (6,)):
        raise ParameterError(f"x0 needs 4 values (q1, q2, dq1, dq2), optionally z and z_hat; got {x0.size}")
    if not np.all(np.isfinite(x0)):
        raise ParameterError(f"x0 must be finite, got {x0.tolist()}")
    state = initial_state(system.rig, *x0)
    if mode == "continuous":
        n = number_of_steps(duration, output_dt)
        r = _continuous(system, experiment, state, n, output_dt, steps_per_output)
        cols = trajectory_columns(system, experiment, r.t, r.x, r.u)
    else:
        n = number_of_steps(duration, experiment.sample_period)
        r = _sampled(system, experiment, state, n, key)
        cols = trajectory_columns(system, experiment, r.t, r.x, r.u)
    return {k: np.asarray(v) for k, v in cols.items()}
