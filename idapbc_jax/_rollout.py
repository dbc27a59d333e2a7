"""One rollout of the rig: the single place where the loop is chosen.

:attr:`Loop.SAMPLED` is the sampled-data twin of the rig (encoders, velocity estimate, saturated
ZOH torque, the observer updated once per sample; :mod:`idapbc_jax._twin`); :attr:`Loop.CONTINUOUS`
is the continuous-time closed loop of eq. (30) (:func:`closed_loop_step`), checked at the same
instants t_k = k·Ts; a recorded ``torque`` profile instead of the controller drives the sampled
rig open loop (what a data logger records for identification). In all, the plant is integrated
with steps h = Ts/substeps. :func:`rollout_sampled` and :func:`rollout_open_loop` are
:func:`rollout` with those options.

The stepper (:func:`closed_loop_stepper`) is what a ``lax.scan`` over samples needs; rollouts that
keep only statistics (the domain-of-attraction sweep) use it directly, and :func:`rollout` stacks
the states.
"""

from __future__ import annotations

import enum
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
from ._twin import encoder_model, plant_sample_step, sample_periods, sampled_loop_carry, sampled_loop_step

if TYPE_CHECKING:
    from matplotlib.figure import Figure

__all__ = [
    "Loop",
    "MODES",
    "check_mode",
    "sample_count",
    "LoopStepper",
    "closed_loop_stepper",
    "run_stepper",
    "Trajectory",
    "SampledRollout",
    "rollout",
    "rollout_sampled",
    "rollout_open_loop",
]


class Loop(enum.StrEnum):
    """The closed loop a rollout runs (the ``mode`` argument of :func:`rollout`, :func:`simulate`,
    the sweep and tuning): the library compares members, never names.

    - ``SAMPLED``: the sampled-data twin of the rig: encoders, a velocity estimate, the saturated
      torque held over each sample period, the observer updated once per sample;
    - ``CONTINUOUS``: the continuous-time closed loop of eq. (30), checked at the instants k·Ts.

    Its value is the name that configuration files, flags and provenance use (``"sampled"``,
    ``"continuous"``); :func:`check_mode` turns a name into a member where a value enters.
    """

    SAMPLED = "sampled"
    CONTINUOUS = "continuous"


MODES = tuple(m.value for m in Loop)
"""The names of the closed loops (:class:`Loop`), as configurations and the command line give them."""


def check_mode(mode: Loop | str) -> Loop:
    """The :class:`Loop` that ``mode`` is or names (``"sampled"``, ``"continuous"``).

    **Raises:** :class:`ParameterError` naming the known loops otherwise.
    """
    if isinstance(mode, Loop):
        return mode
    if isinstance(mode, str) and mode in MODES:
        return Loop(mode)
    raise ParameterError(f"mode must be one of {', '.join(MODES)}, got {mode!r}")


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
    mode: Loop | str = Loop.SAMPLED,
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
    if check_mode(mode) is Loop.SAMPLED:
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

    t (N,) [s]; x (N, 6) state (q1, q2, p1, p2, z, ẑ) at t_k, ẑ the controller's estimate used
    at t_k (open loop: no observer runs, ẑ stays x0[5]); u (N,) the torque at t_k [N m], held
    over [t_k, t_k + Ts) in the sampled and open loops (there the saturated torque the plant
    felt); x_final (6,) the state at t_N = N·Ts; q_meas (N, 2) the encoder readings [rad] and
    dq_est (N, 2) the controller's velocity estimates [rad/s] of the sampled loop (the open loop
    has readings and no estimates; the continuous loop neither: None).
    """

    t: Array
    x: Array
    u: Array
    x_final: Array
    q_meas: Array | None = None
    dq_est: Array | None = None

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
    mode: Loop | str = Loop.SAMPLED,
    *,
    key: Array | None = None,
    remat: bool = False,
    torque: Array | None = None,
) -> Trajectory:
    """Run the rig for ``n_samples`` sample periods from x0 = (q1, q2, p1, p2, z, ẑ) (6,): the
    closed loop of ``mode``, or open loop under a recorded ``torque``.

    **Arguments:**
    - ``mode``: :attr:`Loop.SAMPLED`, the sampled-data twin (encoders, velocity estimate, saturated
      ZOH torque, the observer once per sample), or :attr:`Loop.CONTINUOUS`, the loop of eq. (30)
      (or their names, ``"sampled"`` and ``"continuous"``);
    - ``key``: turns on the experiment's measurement noise and sample-period jitter (sampled and
      open loop; ``t`` stays the nominal k·Ts); without it the readings are noise-free (still
      quantised);
    - ``remat``: checkpoint each sample and, inside it, each plant sub-step, for reverse-mode
      gradients: the memory of one carry per sample whatever the horizon, and no stack of a
      sample's sub-step intermediates (BENCHMARKS.md, "Gradient cost": the gradient about 5x the
      forward rollout);
    - ``torque``: (N,) [N m], one value per sample, N = ``n_samples``: the plant is driven by this
      profile instead of the controller (ZOH, saturated at the system's limit if the experiment
      saturates; with a :class:`~idapbc_jax.Motor` it is the torque command g·V of a recorded
      voltage V, and the plant feels the back-EMF). Sampled mode only.

    **Returns:** a :class:`Trajectory`.

    The ETDRK4 stages are written out (``unroll`` of :func:`closed_loop_stepper`): faster both
    ways. Pure and jit-able with ``n_samples`` and ``mode`` static; batch over starts with
    :func:`jax.vmap`.

    Gradients of the sampled mode: differentiate ``experiment.differentiable()`` (or
    ``experiment.differentiable(dither=True)`` with a ``key``); through the default rounding
    encoders ``jax.grad`` is not the derivative of the sampled cost (see
    :meth:`Experiment.differentiable`) and warns once. The continuous mode has no encoders.
    """
    mode = check_mode(mode)
    t = jnp.arange(n_samples, dtype=x0.dtype) * experiment.sample_period
    if mode is Loop.CONTINUOUS:
        if key is not None or torque is not None:
            raise ParameterError("measurement noise (a PRNG key) and a torque profile apply to the sampled mode only")
        loop = closed_loop_stepper(system, experiment, mode, unroll=True, remat=remat)
        xs, us, x_final = run_stepper(loop, x0, n_samples, remat)
        return Trajectory(t=t, x=xs, u=us, x_final=x_final)
    measure = encoder_model(experiment, key, n_samples, x0.dtype)
    periods = sample_periods(experiment, key, n_samples, x0.dtype)
    if torque is not None:
        return _open_loop(system, experiment, x0, torque, n_samples, measure, periods, remat, t)
    step = sampled_loop_step(system, experiment, measure, unroll=True, periods=periods, remat=remat)
    if remat:
        step = jax.checkpoint(step)
    final, (xs, us, qms, vs) = jax.lax.scan(step, sampled_loop_carry(x0), jnp.arange(n_samples))
    return Trajectory(t=t, x=xs, u=us, x_final=final.state(), q_meas=qms, dq_est=vs)


def _open_loop(system, experiment, x0, torque, n_samples, measure, periods, remat, t) -> Trajectory:
    torque = jnp.asarray(torque)
    if torque.shape != (n_samples,):
        raise ParameterError(f"torque must have one value per sample, shape ({n_samples},), got {torque.shape}")
    if experiment.saturate:
        limit = system.torque_limit(experiment)
        torque = jnp.clip(torque, -limit, limit)

    def step(y, k):
        period = None if periods is None else periods[k]
        y_new = plant_sample_step(system, experiment, y, torque[k], period=period, remat=remat)
        return y_new, (y, measure(y[:2], k))

    if remat:
        step = jax.checkpoint(step)
    final, (ys, qms) = jax.lax.scan(step, x0[:5], jnp.arange(n_samples))
    zhat = jnp.broadcast_to(x0[5], (n_samples, 1))
    xs = jnp.concatenate([ys, zhat], axis=1)
    return Trajectory(t=t, x=xs, u=torque, x_final=jnp.concatenate([final, x0[5:6]]), q_meas=qms)


SampledRollout = Trajectory
"""The output of :func:`rollout_sampled`: a :class:`Trajectory` with its readings and estimates."""


def rollout_sampled(
    system: System,
    experiment: Experiment,
    x0: Array,
    n_samples: int,
    key: Array | None = None,
    remat: bool = False,
) -> Trajectory:
    """The sampled-data twin for ``n_samples`` samples from x0 (6,), ``x0[5]`` the observer's
    initial ẑ: :func:`rollout` in its sampled mode (``key`` and ``remat`` as there), whose
    :class:`Trajectory` holds the encoder readings ``q_meas`` (N, 2) [rad] and the velocity
    estimates ``dq_est`` (N, 2) [rad/s] beside the states.

    Gradients: differentiate ``experiment.differentiable()`` (ideal encoders), or
    ``experiment.differentiable(dither=True)`` with a ``key``. Through the default rounding
    encoders ``jax.grad`` gives the straight-through derivative of :func:`quantize`, not the
    derivative of the sampled cost (finite differences disagree at every step size), and warns
    once (:class:`RoundingGradientWarning`).
    """
    return rollout(system, experiment, x0, n_samples, key=key, remat=remat)


def rollout_open_loop(
    system: System, experiment: Experiment, y0: Array, torque: Array, key: Array | None = None
) -> tuple[Array, Array]:
    """The rig driven by a recorded torque profile: :func:`rollout` with ``torque``, from the
    plant state y0 = (q1, q2, p1, p2, z) (5,), torque (N,) [N m] one value per sample.

    **Returns:** (states (N, 5) at the sample instants, encoder readings (N, 2) [rad]): what a
    data logger on the rig would record, with the experiment's quantisation and (with ``key``)
    noise. The states are differentiable; the readings through rounding encoders have the
    straight-through derivative of :func:`quantize`, not that of the rounded values.
    """
    x0 = jnp.concatenate([y0, jnp.zeros(1, dtype=y0.dtype)])
    tr = rollout(system, experiment, x0, torque.shape[0], key=key, torque=torque)
    assert tr.q_meas is not None
    return tr.x[:, :5], tr.q_meas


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
