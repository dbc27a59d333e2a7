"""One closed-loop rollout, sampled or continuous: the single place where the mode is chosen.

``mode="sampled"`` is the sampled-data twin of the rig (encoders, velocity estimate, saturated
ZOH torque, the observer updated once per sample; :mod:`idapbc_jax._twin`); ``"continuous"`` is
the continuous-time closed loop of eq. (30) (:func:`closed_loop_step`), checked at the same
instants t_k = k·Ts. In both, the plant is integrated with steps h = Ts/substeps.

The stepper (:func:`closed_loop_stepper`) is what a ``lax.scan`` over samples needs; rollouts that
keep only statistics (the domain-of-attraction sweep) use it directly, and :func:`rollout` stacks
the states.
"""

from __future__ import annotations

import math
from collections.abc import Callable
from typing import TYPE_CHECKING, Any, NamedTuple

import jax
import jax.numpy as jnp
import numpy as np
from jax import Array

from ._closed_loop import closed_loop_torque
from ._integrate import closed_loop_step
from ._params import Experiment, ParameterError, System
from ._twin import encoder_model, sample_periods, sampled_loop_carry, sampled_loop_step

if TYPE_CHECKING:
    from matplotlib.figure import Figure

__all__ = [
    "MODES",
    "check_mode",
    "sample_count",
    "LoopStepper",
    "closed_loop_stepper",
    "run_stepper",
    "Trajectory",
    "rollout",
]

MODES = ("sampled", "continuous")
"""The closed loops: the sampled-data twin of the rig, or continuous time."""


def check_mode(mode: str) -> str:
    """``mode`` if it is one of :data:`MODES`, else a :class:`ParameterError`."""
    if mode not in MODES:
        raise ParameterError(f"mode must be one of {', '.join(MODES)}, got {mode!r}")
    return mode


def sample_count(duration: float, period: float) -> int:
    """N = round(duration / period), at least 1: the number of samples of a run [s, s]."""
    if not (isinstance(duration, int | float) and math.isfinite(duration) and duration > 0):
        raise ParameterError(f"duration must be a positive finite number of seconds, got {duration!r}")
    return max(1, int(round(duration / period)))


class LoopStepper(NamedTuple):
    """A closed loop as a ``lax.scan`` over samples.

    **Fields:**
    - ``init(x0) -> carry`` from the state x0 = (q1, q2, p1, p2, z, ẑ), shape (6,);
    - ``step(carry, k) -> (carry, u_k)``: one sample period from t_k, and the torque applied on it;
    - ``plant(carry) -> y``: the true plant state in the carry, (q1, q2, p1, p2, z, ...);
    - ``state(carry) -> x`` (6,): the full state (q1, q2, p1, p2, z, ẑ).
    """

    init: Callable[[Array], Any]
    step: Callable[[Any, Array], tuple[Any, Array]]
    plant: Callable[[Any], Array]
    state: Callable[[Any], Array]


def closed_loop_stepper(
    system: System,
    experiment: Experiment,
    mode: str = "sampled",
    measure: Callable[[Array, Array], Array] | None = None,
    unroll: bool = False,
    periods: Array | None = None,
    remat: bool = False,
) -> LoopStepper:
    """The closed loop of ``mode`` (see the module docstring) as a :class:`LoopStepper`.

    **Arguments:**
    - ``measure(q, k)``: the encoder readings at sample k (sampled mode; default the noise-free
      encoders of the experiment, :func:`encoder_model`);
    - ``unroll``: write the ETDRK4 stages out (faster forward, and in reverse mode with ``remat``);
    - ``periods``: the holds' true lengths (N,) [s] under sample-period jitter (sampled mode,
      :func:`sample_periods`); None: every hold lasts Ts;
    - ``remat``: checkpoint each plant sub-step, for reverse mode (see :func:`rollout`).
    """
    check_mode(mode)
    if mode == "sampled":
        if measure is None:

            def measure(q, k):  # noise-free encoders in the dtype of the state
                return encoder_model(experiment, None, 1, q.dtype)(q, 0)

        body = sampled_loop_step(system, experiment, measure, unroll=unroll, periods=periods, remat=remat)

        def step(c, k):
            c, (_, u, _, _) = body(c, k)
            return c, u

        return LoopStepper(
            init=sampled_loop_carry,
            step=step,
            plant=lambda c: c.plant,
            state=lambda c: c.state(),
        )

    h = experiment.sample_period / experiment.substeps

    def sub(v, _):
        return closed_loop_step(system, experiment, v, h, unroll=unroll), None

    if remat:
        sub = jax.checkpoint(sub)

    def step_continuous(x, k):
        u = closed_loop_torque(system, experiment, x)
        x, _ = jax.lax.scan(sub, x, None, length=experiment.substeps)
        return x, u

    return LoopStepper(init=lambda x0: x0, step=step_continuous, plant=lambda x: x, state=lambda x: x)


class Trajectory(NamedTuple):
    """Output of :func:`rollout`, one row per sample k = 0..N−1.

    t (N,) [s]; x (N, 6) state (q1, q2, p1, p2, z, ẑ) at t_k; u (N,) the torque at t_k [N m]
    (held over the sample in sampled mode); x_final (6,) the state at t_N = N·Ts.
    """

    t: Array
    x: Array
    u: Array
    x_final: Array

    def to_table(self, system: System, experiment: Experiment) -> dict[str, np.ndarray]:
        """The columns of :data:`idapbc_jax.TABLE_COLUMNS` (t [s], q1, q2 [rad], dq1, dq2 [rad/s],
        u [N m], z, ẑ [rad], Hd [J]) as numpy arrays, one row per sample, for the ``system`` and
        ``experiment`` that ran (the velocities and Hd_total are computed from the states); with a
        :class:`~idapbc_jax.Motor`, also ``"V"`` [V], the driver's voltage u/g.

        **Raises:** :class:`~idapbc_jax.ParameterError` for a batch of trajectories (index one).
        """
        from ._simulate import table_with_voltage, trajectory_columns  # the columns sit above the rollout

        if np.ndim(self.u) != 1:
            raise ParameterError(f"to_table takes one trajectory; this one has u of shape {np.shape(self.u)}: index it")
        return table_with_voltage(system, trajectory_columns(system, experiment, self.t, self.x, self.u))

    def plot(self, system: System, experiment: Experiment, title: str = "", fig: Figure | None = None) -> Figure:
        """q1, q2, the torque (the limit dashed) and Hd_total against t
        (:func:`idapbc_jax.plots.plot_trajectory` of :meth:`to_table`); ``fig``: an empty figure to
        draw into. **Returns:** the figure."""
        from ._plots import plot_trajectory

        limit = float(system.torque_limit(experiment))
        return plot_trajectory(
            self.to_table(system, experiment), title, qd1=float(experiment.qd1), fig=fig, torque_limit=limit
        )


def rollout(
    system: System,
    experiment: Experiment,
    x0: Array,
    n_samples: int,
    mode: str = "sampled",
    *,
    key: Array | None = None,
    remat: bool = False,
) -> Trajectory:
    """Run the closed loop of ``mode`` for ``n_samples`` sample periods from x0 (6,).

    ``key`` turns on the experiment's measurement noise and sample-period jitter (sampled mode
    only; ``t`` stays the nominal k·Ts); ``remat`` checkpoints each sample and, inside it, each
    plant sub-step, for reverse-mode gradients: the memory of one carry per sample whatever the
    horizon, and no stack of a sample's sub-step intermediates (measured in BENCHMARKS.md,
    "Gradient cost": the gradient about 5x the forward rollout). The ETDRK4 stages are written
    out (``unroll`` of :func:`closed_loop_stepper`): faster both ways. Pure and jit-able with
    ``n_samples`` and ``mode`` static; batch over starts with :func:`jax.vmap`.

    Gradients of the sampled mode: differentiate ``experiment.differentiable()`` (or
    ``experiment.differentiable(dither=True)`` with a ``key``); through the default rounding
    encoders ``jax.grad`` is not the derivative of the sampled cost (see
    :meth:`Experiment.differentiable`) and warns once. The continuous mode has no encoders.
    """
    measure = periods = None
    if key is not None:
        if mode != "sampled":
            raise ParameterError("measurement noise (a PRNG key) applies to the sampled mode only")
        measure = encoder_model(experiment, key, n_samples, x0.dtype)
        periods = sample_periods(experiment, key, n_samples, x0.dtype)
    loop = closed_loop_stepper(system, experiment, mode, measure, unroll=True, periods=periods, remat=remat)
    xs, us, x_final = run_stepper(loop, x0, n_samples, remat)
    t = jnp.arange(n_samples, dtype=x0.dtype) * experiment.sample_period
    return Trajectory(t=t, x=xs, u=us, x_final=x_final)


def run_stepper(loop: LoopStepper, x0: Array, n_samples: int, remat: bool = False) -> tuple[Array, Array, Array]:
    """``loop`` scanned over ``n_samples`` samples from x0 (6,): the states (N, 6) at t_k, the
    torques (N,) [N m] and the final state (6,); ``remat`` checkpoints each sample."""

    def body(c, k):
        x = loop.state(c)
        c, u = loop.step(c, k)
        return c, (x, u)

    if remat:
        body = jax.checkpoint(body)
    c, (xs, us) = jax.lax.scan(body, loop.init(x0), jnp.arange(n_samples))
    return xs, us, loop.state(c)
