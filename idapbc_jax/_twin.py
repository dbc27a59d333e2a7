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

import dataclasses
import functools
import warnings
from typing import Any, ClassVar, NamedTuple

import jax
import jax.numpy as jnp
from jax import Array

from ._closed_loop import control_torque
from ._furuta_design import passive_output
from ._params import Experiment, System, _check, _register_fields, _Replace
from ._plant import momenta, velocities

__all__ = [
    "quantize",
    "Quantiser",
    "Rounding",
    "Dither",
    "VelocityEstimator",
    "BackwardDifference",
    "FilteredDifference",
    "ExactVelocity",
    "RoundingGradientWarning",
    "encoder_model",
    "sample_periods",
    "SampledCarry",
    "sampled_loop_carry",
    "ControllerState",
    "controller_update",
    "ControllerReplay",
    "replay_controller",
    "sampled_loop_step",
    "plant_sample_step",
]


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


@dataclasses.dataclass(frozen=True)
class Quantiser:
    """How the encoders turn angles into readings: the value of ``Experiment.quantization``
    (named ``name`` in configuration files and provenance).

    ``added_noise(key, experiment, n, dtype)``: noise (n, 2) [rad] the quantiser adds to the n
    samples' angles before ``read``, or None; ``read(q, experiment)``: the readings (2,) [rad] of
    the angles q (2,). ``needs_key``: every rollout needs a PRNG key.
    """

    name: ClassVar[str] = ""
    needs_key: ClassVar[bool] = False

    def added_noise(self, key: Array, experiment: Experiment, n: int, dtype) -> Array | None:
        return None

    def read(self, q: Array, experiment: Experiment) -> Array:
        raise NotImplementedError

    def __str__(self) -> str:
        return self.name


@dataclasses.dataclass(frozen=True)
class Rounding(Quantiser):
    """The encoders' exact rounding to ``counts_arm``/``counts_pendulum`` steps per revolution
    (:func:`quantize`; its derivative is the straight-through one): the default."""

    name: ClassVar[str] = "round"

    def read(self, q: Array, experiment: Experiment) -> Array:
        return jnp.stack([quantize(q[0], experiment.counts_arm), quantize(q[1], experiment.counts_pendulum)])


@dataclasses.dataclass(frozen=True)
class Dither(Quantiser):
    """A differentiable surrogate of the rounding: uniform noise of one count per sample instead
    (needs a PRNG key; the gradient is that of the cost for the key's draw)."""

    name: ClassVar[str] = "dither"
    needs_key: ClassVar[bool] = True

    def added_noise(self, key: Array, experiment: Experiment, n: int, dtype) -> Array | None:
        steps = jnp.asarray(
            [0.0 if c is None else 2 * jnp.pi / c for c in (experiment.counts_arm, experiment.counts_pendulum)],
            dtype=dtype,
        )
        return jax.random.uniform(key, (n, 2), dtype=dtype, minval=-0.5, maxval=0.5) * steps[None, :]

    def read(self, q: Array, experiment: Experiment) -> Array:
        return q


@dataclasses.dataclass(frozen=True)
class VelocityEstimator(_Replace):
    """How the sampled controller estimates the velocities: the value of
    ``Experiment.velocity_estimator`` (named ``name`` in configuration files and provenance).

    ``estimate(experiment, v_raw, v_prev, k, v_true)``: the estimate (2,) [rad/s] at sample k from
    the backward difference v_raw = (q_k − q_{k−1})/Ts, the previous estimate v_prev and, where
    ``needs_true_velocity``, the true velocities v_true (such an estimator cannot be replayed
    from a log's readings); ``uses_cutoff``: it has a corner ``cutoff`` [rad/s] (the
    configuration's ``velocity_cutoff``).

    Every subclass is a pytree (its dataclass fields are leaves, differentiable, and a change of
    them does not recompile; mark a field ``metadata={"static": True}`` to make it static).
    """

    name: ClassVar[str] = ""
    needs_true_velocity: ClassVar[bool] = False
    uses_cutoff: ClassVar[bool] = False

    def __init_subclass__(cls, **kwargs) -> None:
        super().__init_subclass__(**kwargs)
        # a setting such as a filter's corner is then differentiable, and changing it does not recompile
        _register_fields(cls, lambda f: bool(f.metadata.get("static")))

    def estimate(self, experiment: Experiment, v_raw: Array, v_prev: Array, k: Array, v_true: Array | None) -> Array:
        raise NotImplementedError

    def __str__(self) -> str:
        return self.name


@dataclasses.dataclass(frozen=True)
class BackwardDifference(VelocityEstimator):
    """The paper's backward difference (q_k − q_{k−1})/Ts: the default."""

    name: ClassVar[str] = "backward"

    def estimate(self, experiment: Experiment, v_raw: Array, v_prev: Array, k: Array, v_true: Array | None) -> Array:
        return v_raw


@dataclasses.dataclass(frozen=True)
class FilteredDifference(VelocityEstimator):
    """The backward difference through a first-order low-pass of corner ``cutoff`` [rad/s] (a
    differentiable leaf; 200 by default): v̂_k = α v̂_{k−1} + (1 − α) v_raw, α = exp(−cutoff·Ts),
    started at the raw difference.

    **Raises:** :class:`~idapbc_jax.ParameterError` when ``cutoff`` is not a positive finite number.
    """

    name: ClassVar[str] = "filtered"
    uses_cutoff: ClassVar[bool] = True
    cutoff: Any = 200.0

    def __post_init__(self) -> None:
        _check(self, "cutoff", positive=True)

    def estimate(self, experiment: Experiment, v_raw: Array, v_prev: Array, k: Array, v_true: Array | None) -> Array:
        alpha = jnp.exp(-self.cutoff * experiment.sample_period)
        return jnp.where(k == 0, v_raw, alpha * v_prev + (1.0 - alpha) * v_raw)


@dataclasses.dataclass(frozen=True)
class ExactVelocity(VelocityEstimator):
    """The true velocities (an idealisation; cannot be replayed from a log's readings)."""

    name: ClassVar[str] = "exact"
    needs_true_velocity: ClassVar[bool] = True

    def estimate(self, experiment: Experiment, v_raw: Array, v_prev: Array, k: Array, v_true: Array | None) -> Array:
        if v_true is None:
            raise ValueError("velocity_estimator='exact' needs the true velocities (v_true)")
        return v_true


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
    sub-step, not the stages' intermediates (see :func:`idapbc_jax.rollout`).
    """
    h = (experiment.sample_period if period is None else period) / experiment.substeps
    integrator = experiment.integrator

    def sub(yy, _):
        return integrator.plant_step(system, yy, u, h, unroll), None

    if remat:
        sub = jax.checkpoint(sub)
    y_new, _ = jax.lax.scan(sub, y, None, length=experiment.substeps)
    return y_new


def encoder_model(experiment: Experiment, key: Array | None, n: int, dtype):
    """The encoders as a function measure(q, k): the readings of positions q (2,) at sample k < n.

    Gaussian noise of the experiment's size when a PRNG key is given, then the encoders'
    rounding, or with ``quantization="dither"`` one count of uniform noise instead.
    """
    quantiser = experiment.quantization
    if key is None:
        if quantiser.needs_key:
            raise ValueError(f"Experiment(quantization={quantiser.name!r}) needs a PRNG key")
        noise = jnp.zeros((n, 2), dtype=dtype)
    else:
        k_noise, k_quantiser = jax.random.split(key)
        std = jnp.stack([jnp.asarray(experiment.noise_arm), jnp.asarray(experiment.noise_pendulum)])
        noise = jax.random.normal(k_noise, (n, 2), dtype=dtype) * std[None, :]
        added = quantiser.added_noise(k_quantiser, experiment, n, dtype)
        if added is not None:
            noise = noise + added

    def measure(q, k):
        return quantiser.read(q + noise[k], experiment)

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


class SampledCarry(NamedTuple):
    """What the sampled loop carries from one sample to the next: the true ``plant`` state
    y = (q1, q2, p1, p2, z) (5,) and the ``controller``'s :class:`ControllerState`."""

    plant: Array
    controller: ControllerState

    def state(self) -> Array:
        """The full state (q1, q2, p1, p2, z, ẑ) (6,), ẑ the controller's estimate."""
        return jnp.concatenate([self.plant, self.controller.zhat[None]])


def sampled_loop_carry(x0: Array) -> SampledCarry:
    """The twin's scan carry at t = 0 from x0 = (q1, q2, p1, p2, z, ẑ): the plant x0[:5], and a
    controller whose previous reading is x0[:2], velocity filter zero and observer ẑ = x0[5]."""
    return SampledCarry(x0[:5], ControllerState(x0[:2], jnp.zeros(2, dtype=x0.dtype), x0[5]))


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
    v_est = experiment.velocity_estimator.estimate(experiment, v_raw, state.v_filt, k, v_true)
    p_est = momenta(model, q_m, v_est)
    zhat = state.zhat
    u = control_torque(system, experiment, q_m, p_est, zhat, compensate)
    w = passive_output(model, gains, q_m, p_est)
    zhat_new = experiment.observer.step(system.controller_friction, zhat, v_est[0], w, ts)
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
    if experiment.velocity_estimator.needs_true_velocity:
        raise ValueError(
            f"the {experiment.velocity_estimator.name!r} velocity estimator cannot be replayed from readings"
        )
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
    the controller computes with Ts). Shared by :func:`idapbc_jax.rollout` and the
    domain-of-attraction sweep (which passes ``unroll=True``, see :func:`plant_sample_step`);
    ``remat`` checkpoints each plant sub-step (:func:`plant_sample_step`).
    """
    rig = system.rig

    def step(carry: SampledCarry, k):
        y = carry.plant
        q_m = measure(y[:2], k)
        v_true = velocities(rig, y[:2], y[2:4]) if experiment.velocity_estimator.needs_true_velocity else None
        u, new, v_est = controller_update(system, experiment, carry.controller, q_m, k, v_true)
        y_new = plant_sample_step(system, experiment, y, u, unroll, None if periods is None else periods[k], remat)
        out = (carry.state(), u, q_m, v_est)
        return SampledCarry(y_new, new), out

    return step
