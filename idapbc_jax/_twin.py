"""The sampled-data twin of the rig (Section 3.1).

Every Ts the controller reads the encoders (positions quantised to the
encoder resolution, plus optional Gaussian noise), estimates the velocities
(backward differences by default), computes the IDA-PBC torque with friction
compensation from these estimates, saturates it at the motor limit and holds
it over the sample (ZOH), and updates its observer ẑ exactly over the sample
(or by forward Euler). Between samples the plant (q, p, z) is integrated with
``substeps`` steps of the exact Dahl model (ETDRK4 unless ``Experiment.integrator`` says otherwise).

Plant state ``y = (q1, q2, p1, p2, z)``; controller state: the previous
measured positions, the filtered velocity estimate and ẑ. At the first sample
there is no previous reading, so the backward difference starts from zero
velocity (as on the rig, started at rest).
"""

from __future__ import annotations

import functools
import warnings
from typing import NamedTuple

import jax
import jax.numpy as jnp
from jax import Array

from ._closed_loop import control_torque, plant_rate
from ._dahl import dahl_decay_rate
from ._furuta_design import passive_output
from ._integrate import PLANT_STEPS, etdrk4_step, friction_coupling
from ._observer import observer_step_euler, observer_step_exact
from ._params import Experiment, System
from ._plant import momenta, velocities, velocity_components

__all__ = [
    "SampledRollout",
    "quantize",
    "RoundingGradientWarning",
    "encoder_model",
    "sample_periods",
    "sampled_loop_carry",
    "ControllerState",
    "controller_update",
    "ControllerReplay",
    "replay_controller",
    "sampled_loop_step",
    "rollout_sampled",
    "plant_sample_step",
    "rollout_open_loop",
]


class SampledRollout(NamedTuple):
    """Output of :func:`rollout_sampled`, one row per sample k = 0..N−1.

    t (N,) [s]; x (N, 6) true state (q1, q2, p1, p2, z, ẑ) at t_k, ẑ the
    controller's estimate used at t_k; u (N,) torque applied over
    [t_k, t_k + Ts) [N m]; q_meas (N, 2) encoder readings [rad]; dq_est (N, 2)
    velocity estimates [rad/s]; x_final (6,) state at t_N = N Ts.
    """

    t: Array
    x: Array
    u: Array
    q_meas: Array
    dq_est: Array
    x_final: Array


class RoundingGradientWarning(UserWarning):
    """A gradient was taken through the encoders' rounding (``Experiment.quantization="round"``
    with ``counts_arm``/``counts_pendulum`` set): it is the straight-through derivative of
    :func:`quantize`, not the derivative of the sampled cost (see :meth:`Experiment.differentiable`)."""


ROUNDING_GRADIENT_MESSAGE = (
    "a derivative was traced through the encoders' rounding: it is the straight-through derivative "
    "(the ideal-sensor loop along the quantised trajectory), not the derivative of the sampled cost, "
    "which finite differences would not confirm at any step; differentiate experiment.differentiable() "
    "(ideal encoders) or experiment.differentiable(dither=True) with a PRNG key instead"
)


@functools.partial(jax.custom_jvp, nondiff_argnums=(1,))
def _round_straight_through(angle: Array, step: float) -> Array:
    return angle + jax.lax.stop_gradient(jnp.round(angle / step) * step - angle)


@_round_straight_through.defjvp
def _round_straight_through_jvp(step, primals, tangents):
    # runs when a derivative is traced (not when it is evaluated): the warning costs nothing per call,
    # and Python's warning filter shows it once per process
    warnings.warn(ROUNDING_GRADIENT_MESSAGE, RoundingGradientWarning, stacklevel=1)
    (angle,), (d_angle,) = primals, tangents
    return _round_straight_through(angle, step), d_angle


def quantize(angle: Array, counts: int | None) -> Array:
    """Encoder reading: angle rounded to the nearest of ``counts`` steps per revolution.

    The value is exactly quantised; the derivative is the identity (straight-through). Rounding
    has derivative zero almost everywhere, which would cut the feedback out of every gradient and
    leave that of the open-loop, unstable pendulum (exploding over a few seconds); the
    straight-through derivative is that of the ideal-sensor loop along the quantised trajectory.
    That is *not* the derivative of the sampled cost, a piecewise-constant function of the
    parameters between roundings (finite differences disagree with it at every step size), so
    tracing a derivative through it warns once (:class:`RoundingGradientWarning`); differentiate
    :meth:`Experiment.differentiable` instead.
    """
    if counts is None:
        return angle
    return _round_straight_through(angle, 2.0 * jnp.pi / counts)


def plant_sample_step(
    system: System,
    experiment: Experiment,
    y: Array,
    u: Array,
    unroll: bool = False,
    period: Array | None = None,
    remat: bool = False,
) -> Array:
    """Plant state after one sample with the torque u held (``substeps`` steps of ``experiment.integrator``).

    ``unroll``: write the ETDRK4 stages out (see :func:`etdrk4_step`); ``period``: the hold's true
    length [s] where it is not Ts (sample-period jitter, :func:`sample_periods`); ``remat``:
    checkpoint each sub-step (``jax.checkpoint``), so that reverse mode keeps one plant state per
    sub-step, not the stages' intermediates (see :func:`rollout_sampled`).
    """
    h = (experiment.sample_period if period is None else period) / experiment.substeps
    coupling = friction_coupling(system, 5)

    def sub(yy, _):
        if experiment.integrator in PLANT_STEPS:
            return PLANT_STEPS[experiment.integrator](system.rig, system.plant_friction, yy, u, h), None
        dq1, _ = velocity_components(system.rig, yy[1], yy[2], yy[3])
        decay = ((4, dahl_decay_rate(system.plant_friction, dq1)),)
        return etdrk4_step(
            lambda v: plant_rate(system.rig, system.plant_friction, v, u), yy, decay, h, coupling, unroll
        ), None

    if remat:
        sub = jax.checkpoint(sub)
    y_new, _ = jax.lax.scan(sub, y, None, length=experiment.substeps)
    return y_new


def encoder_model(experiment: Experiment, key: Array | None, n: int, dtype):
    """The encoders as a function measure(q, k): the readings of positions q (2,) at sample k < n.

    Gaussian noise of the experiment's size when a PRNG key is given, then the encoders'
    rounding, or with ``quantization="dither"`` one count of uniform noise instead.
    """
    dither = experiment.quantization == "dither"
    if key is None:
        if dither:
            raise ValueError("Experiment(quantization='dither') needs a PRNG key")
        noise = jnp.zeros((n, 2), dtype=dtype)
    else:
        k_noise, k_dither = jax.random.split(key)
        std = jnp.stack([jnp.asarray(experiment.noise_arm), jnp.asarray(experiment.noise_pendulum)])
        noise = jax.random.normal(k_noise, (n, 2), dtype=dtype) * std[None, :]
        if dither:
            steps = jnp.asarray(
                [0.0 if c is None else 2 * jnp.pi / c for c in (experiment.counts_arm, experiment.counts_pendulum)],
                dtype=dtype,
            )
            noise = noise + jax.random.uniform(k_dither, (n, 2), dtype=dtype, minval=-0.5, maxval=0.5) * steps[None, :]

    def measure(q, k):
        qn = q + noise[k]
        if dither:
            return qn
        return jnp.stack([quantize(qn[0], experiment.counts_arm), quantize(qn[1], experiment.counts_pendulum)])

    return measure


def sample_periods(experiment: Experiment, key: Array | None, n: int, dtype) -> Array | None:
    """The true lengths (n,) [s] of the n holds, Ts·(1 + sample_jitter·ε_k) with ε_k uniform in
    [−1, 1] (from ``fold_in(key, 1)``, so the noise of :func:`encoder_model` is the same with or
    without jitter); None (every hold Ts) without a key or where ``sample_jitter`` is a plain 0."""
    jitter = experiment.sample_jitter
    if key is None or (isinstance(jitter, int | float) and jitter == 0):
        return None
    eps = jax.random.uniform(jax.random.fold_in(key, 1), (n,), dtype=dtype, minval=-1.0, maxval=1.0)
    return experiment.sample_period * (1.0 + jnp.asarray(jitter, dtype=dtype) * eps)


def sampled_loop_carry(x0: Array) -> tuple[Array, Array, Array, Array]:
    """The twin's scan carry at t = 0 from x0 = (q1, q2, p1, p2, z, ẑ): (plant y, previous reading, velocity filter, ẑ)."""
    return (x0[:5], x0[:2], jnp.zeros(2, dtype=x0.dtype), x0[5])


class ControllerState(NamedTuple):
    """What the sampled controller carries from one sample to the next: the previous readings
    ``q_prev`` (2,) [rad], the filtered velocity estimate ``v_filt`` (2,) [rad/s] and the observer
    state ``zhat`` [rad] (the ẑ it uses at the coming sample)."""

    q_prev: Array
    v_filt: Array
    zhat: Array


def controller_update(
    system: System,
    experiment: Experiment,
    state: ControllerState,
    q_m: Array,
    k: Array,
    v_true: Array | None = None,
    compensate: Array | None = None,
) -> tuple[Array, ControllerState, Array]:
    """One sample of the controller on the readings q_m (2,) at sample k: (u_k [N m], the state
    for sample k + 1, the velocity estimate (2,) [rad/s]).

    The velocity estimate (backward difference, its first-order filter, or with
    ``velocity_estimator="exact"`` the true ``v_true``), p̂ = M̂(q_m) v̂, the saturated torque of
    :func:`control_torque` (``compensate`` as there) and the observer's update over Ts with the
    passive output. At k = 0 there is no previous reading: the difference starts from zero.
    """
    ts = experiment.sample_period
    gains, model = system.gains, system.controller_rig
    q_prev = jnp.where(k == 0, q_m, state.q_prev)
    v_raw = (q_m - q_prev) / ts
    if experiment.velocity_estimator == "backward":
        v_est = v_raw
    elif experiment.velocity_estimator == "filtered":
        alpha = jnp.exp(-experiment.velocity_cutoff * ts)
        v_est = jnp.where(k == 0, v_raw, alpha * state.v_filt + (1.0 - alpha) * v_raw)
    else:  # "exact"
        if v_true is None:
            raise ValueError("velocity_estimator='exact' needs the true velocities (v_true)")
        v_est = v_true
    p_est = momenta(model, q_m, v_est)
    zhat = state.zhat
    u = control_torque(system, experiment, q_m, p_est, zhat, compensate)
    w = passive_output(model, gains, q_m, p_est)
    if experiment.observer == "exact":
        zhat_new = observer_step_exact(system.controller_friction, zhat, v_est[0], w, ts)
    else:
        zhat_new = observer_step_euler(system.controller_friction, zhat, v_est[0], w, ts)
    return u, ControllerState(q_m, v_est, zhat_new), v_est


class ControllerReplay(NamedTuple):
    """The controller of :func:`replay_controller` run on recorded readings, one row per sample.

    ``u`` (N,) its torque [N m]; ``v_est`` (N, 2) its velocity estimates [rad/s]; ``state``, a
    :class:`ControllerState` of (N, ...) arrays, the state it held *before* the update at each
    sample (what a simulation started at sample k needs).
    """

    u: Array
    v_est: Array
    state: ControllerState


def replay_controller(
    system: System, experiment: Experiment, q_meas: Array, zhat0=0.0, compensate: Array | None = None
) -> ControllerReplay:
    """The sampled controller run on recorded encoder readings q_meas (N, 2) [rad].

    The controller is a function of its readings alone, so on a log of the rig in closed loop it
    gives the torque the rig applied (a check of the controller's settings) and its internal state
    at every sample. ``zhat0`` is the observer's ẑ at sample 0; ``compensate`` (N,) a per-sample
    multiplier of u_fric (:func:`control_torque`). ``velocity_estimator="exact"`` cannot be
    replayed (the true velocities are not in a log).
    """
    if experiment.velocity_estimator == "exact":
        raise ValueError("the 'exact' velocity estimator cannot be replayed from readings")
    n = q_meas.shape[0]
    comp = jnp.ones(n, dtype=q_meas.dtype) if compensate is None else jnp.asarray(compensate, dtype=q_meas.dtype)
    state0 = ControllerState(q_meas[0], jnp.zeros(2, dtype=q_meas.dtype), jnp.asarray(zhat0, dtype=q_meas.dtype))

    def step(state, inp):
        q_m, k, c = inp
        u, new, v = controller_update(system, experiment, state, q_m, k, compensate=c)
        return new, (u, v, state)

    _, (u, v, states) = jax.lax.scan(step, state0, (q_meas, jnp.arange(n), comp))
    return ControllerReplay(u=u, v_est=v, state=states)


def sampled_loop_step(
    system: System,
    experiment: Experiment,
    measure,
    unroll: bool = False,
    periods: Array | None = None,
    remat: bool = False,
):
    """One sample of the twin as a ``lax.scan`` body: (carry, k) -> (carry, (x_k, u_k, q_meas_k, dq_est_k)).

    Reads the encoders (``measure(q, k)``, see :func:`encoder_model`), runs the controller
    (:func:`controller_update`: the velocities, the saturated torque, the observer update), and
    advances the plant by one sample (of length ``periods[k]`` where given, :func:`sample_periods`;
    the controller computes with Ts). Shared by :func:`rollout_sampled` and the
    domain-of-attraction sweep (which passes ``unroll=True``, see :func:`plant_sample_step`);
    ``remat`` checkpoints each plant sub-step (:func:`plant_sample_step`).
    """
    rig = system.rig

    def step(carry, k):
        y, q_prev, v_filt, zhat = carry
        q_m = measure(y[:2], k)
        v_true = velocities(rig, y[:2], y[2:4]) if experiment.velocity_estimator == "exact" else None
        u, new, v_est = controller_update(system, experiment, ControllerState(q_prev, v_filt, zhat), q_m, k, v_true)
        y_new = plant_sample_step(system, experiment, y, u, unroll, None if periods is None else periods[k], remat)
        out = (jnp.concatenate([y, zhat[None]]), u, q_m, v_est)
        return (y_new, new.q_prev, new.v_filt, new.zhat), out

    return step


def rollout_sampled(
    system: System,
    experiment: Experiment,
    x0: Array,
    n_samples: int,
    key: Array | None = None,
    remat: bool = False,
) -> SampledRollout:
    """Run the sampled-data twin for ``n_samples`` samples from x0 (shape (6,)).

    ``x0[5]`` is the observer's initial ẑ. ``key`` (a PRNG key) turns on the
    measurement noise of ``experiment.noise_arm``/``noise_pendulum`` and the
    sample-period jitter of ``experiment.sample_jitter`` (``t`` stays the nominal
    k·Ts); without it the measurements are noise-free (still quantised). Pure and jit-able
    with ``n_samples`` static; batch over starts with :func:`jax.vmap`.
    ``remat=True`` checkpoints each sample and, inside it, each plant sub-step
    (``jax.checkpoint`` nested): reverse-mode gradients then store one carry per
    sample, so memory stays bounded for long horizons, and recompute a sample's
    sub-steps one at a time, so no sub-step's intermediates are stacked. The
    ETDRK4 stages are written out (``unroll``). Measured (BENCHMARKS.md, "Gradient
    cost"): the gradient costs about 5x the forward rollout, with the memory of
    the forward carries only.

    Gradients: differentiate ``experiment.differentiable()`` (ideal encoders), or
    ``experiment.differentiable(dither=True)`` with a ``key``. Through the default rounding
    encoders ``jax.grad`` gives the straight-through derivative of :func:`quantize`, not the
    derivative of the sampled cost (finite differences disagree at every step size), and warns
    once (:class:`RoundingGradientWarning`).
    """
    measure = encoder_model(experiment, key, n_samples, x0.dtype)
    periods = sample_periods(experiment, key, n_samples, x0.dtype)
    step = sampled_loop_step(system, experiment, measure, unroll=True, periods=periods, remat=remat)
    if remat:
        step = jax.checkpoint(step)
    (y_f, _, _, zhat_f), (xs, us, qms, vs) = jax.lax.scan(step, sampled_loop_carry(x0), jnp.arange(n_samples))
    t = jnp.arange(n_samples, dtype=x0.dtype) * experiment.sample_period
    return SampledRollout(t=t, x=xs, u=us, q_meas=qms, dq_est=vs, x_final=jnp.concatenate([y_f, zhat_f[None]]))


def rollout_open_loop(
    system: System, experiment: Experiment, y0: Array, torque: Array, key: Array | None = None
) -> tuple[Array, Array]:
    """The rig driven by a recorded torque profile (ZOH, saturated if the experiment says so).

    With a motor (``system.motor``) the profile is the torque command g·V of the recorded voltage
    V (:attr:`Motor.torque_per_volt`), saturated at the motor's limit; the plant feels the back-EMF.

    y0: plant state (q1, q2, p1, p2, z), shape (5,); torque: (N,) [N m], one value per sample.
    Returns (states (N, 5) at the sample instants, encoder readings (N, 2)) — what a data logger
    on the rig would record, with the experiment's quantisation and (with ``key``) noise. The
    states are differentiable; the readings through rounding encoders have the straight-through
    derivative of :func:`quantize`, not that of the rounded values.
    """
    n = torque.shape[0]
    measure = encoder_model(experiment, key, n, y0.dtype)
    periods = sample_periods(experiment, key, n, y0.dtype)
    if experiment.saturate:
        limit = system.torque_limit(experiment)
        torque = jnp.clip(torque, -limit, limit)

    def step(y, k):
        period = None if periods is None else periods[k]
        return plant_sample_step(system, experiment, y, torque[k], period=period), (y, measure(y[:2], k))

    _, (ys, qms) = jax.lax.scan(step, y0, jnp.arange(n))
    return ys, qms
