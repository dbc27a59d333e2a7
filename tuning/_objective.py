"""The batch objective of gain tuning.

For one start x0 rolled out over T = N·Ts (sampled-data twin by default, continuous time selectable)
the cost is

    J(x0) = ∫ [w_q1 (q1 − qd1)² + w_q2 (q2 − π)² + w_u u²] dt         integrated squared error, effort
          + w_sat ∫ s(|u|) dt                                            time in saturation [s]
          + w_fail (1 − exp(−(ē/tol²)²))                                  failure to converge

with s a smooth indicator of |u| at the torque limit (a logistic of width 1 % of the limit) and ē
the mean of (q1 − qd1)² + (q2 − π)² over the final ``final_fraction`` of the horizon, so a start that
has not converged to within ``tol`` rad pays about w_fail, while a small residual (a degree or two) pays
almost nothing: that term is for failures, the integral for accuracy. The batch cost is the mean of J over the
starts (and, for robust tuning, over draws of the plant: its friction and its rig's masses and
inertias, and of the sensors: the encoders' position noise and the sample-period jitter; the
controller keeps its nominal friction model and rig, and computes with the nominal Ts). Non-finite rollouts (a start that diverges) are reported, and the optimiser skips
any step whose gradient is not finite.
"""

from __future__ import annotations

import math
from typing import NamedTuple

import jax
import jax.numpy as jnp
import numpy as np
from jax import Array

from idapbc_jax import Experiment, Loop, System, momenta, rollout, velocities
from idapbc_jax.twin import check_mode

from ._plants import Aggregate, Mean, PlantEnsemble

__all__ = [
    "CostWeights",
    "TRAINING_RANGES",
    "rollout_costs",
    "REACH_RANGES",
    "ReachTolerance",
    "sampled_reach",
    "batch_cost",
    "cost_report",
]


class CostWeights(NamedTuple):
    """Weights of the cost terms (see the module docstring); units make each term J-like."""

    q1: float = 1.0
    q2: float = 4.0
    u: float = 0.01
    saturation: float = 1.0
    failure: float = 10.0
    tol: float = 0.1
    final_fraction: float = 0.1


TRAINING_RANGES = {"q1": (-0.5, 0.5), "q2": (-0.15, 0.15), "dq1": (-0.5, 0.5), "dq2": (-0.5, 0.5)}
"""The default box of training starts, as deviations from the equilibrium: q1 − qd1, q2 − π [rad],
q̇1, q̇2 [rad/s] (use with ``RandomStarts(..., relative=True)`` of :mod:`idapbc_jax.doa`)."""


def _over_starts(one, starts: Array, key: Array | None) -> Array:
    """``one(x0, k)`` vmapped over the starts (B, 6), k one sub-key of ``key`` per start (None without)."""
    if key is None:
        return jax.vmap(lambda x0: one(x0, None))(starts)
    return jax.vmap(one)(starts, jax.random.split(key, starts.shape[0]))


def _single_cost(system, experiment, x0, key, n, weights: CostWeights, mode: Loop, remat: bool):
    ts = experiment.sample_period
    ro = rollout(system, experiment, x0, n, mode, key=key, remat=remat)
    x, u = ro.x, ro.u
    e1 = x[:, 0] - experiment.qd1
    e2 = x[:, 1] - jnp.pi
    ise = ts * jnp.sum(weights.q1 * e1**2 + weights.q2 * e2**2 + weights.u * u**2)
    lim = system.torque_limit(experiment)
    sat_time = ts * jnp.sum(jax.nn.sigmoid((jnp.abs(u) - 0.99 * lim) / (0.01 * lim)))
    k = max(1, int(round(weights.final_fraction * n)))
    ebar = jnp.mean(e1[-k:] ** 2 + e2[-k:] ** 2)
    fail = 1.0 - jnp.exp(-((ebar / weights.tol**2) ** 2))
    total = ise + weights.saturation * sat_time + weights.failure * fail
    hard_sat = ts * jnp.sum((jnp.abs(u) >= lim * (1 - 1e-9)).astype(u.dtype))
    converged = ebar < weights.tol**2
    effort = ts * jnp.sum(u**2)
    metrics = {
        "ise": ise,
        "effort": effort,
        "saturation_s": hard_sat,
        "converged": converged,
        "final_error": jnp.sqrt(ebar),
    }
    return total, metrics


def rollout_costs(
    system: System,
    experiment: Experiment,
    starts: Array,
    n_samples: int,
    weights: CostWeights = CostWeights(),
    mode: Loop | str = Loop.SAMPLED,
    ensemble: PlantEnsemble | None = None,
    remat: bool = False,
    key: Array | None = None,
):
    """Per-start costs (and metrics), vmapped: shape (B,), or (K, B) over a plant ensemble.

    **Arguments:** ``starts`` (B, 6); ``n_samples`` N samples of Ts; ``ensemble`` K plant draws
    (:func:`tuning.draw_plants`: friction, rig and sensors paired; sensor draws need ``key``). The
    controller keeps ``system``'s friction model and rig. A start is a physical state: its
    velocities are kept, and its momenta are those of each drawn rig. ``key`` drives the
    measurement noise, jitter and dither of the twin (one sub-key per start, the same for every
    draw and every call: common random numbers).
    **Returns:** (costs, metrics), each (B,) or (K, B).
    """
    if ensemble is not None and ensemble.sensors is not None and key is None:
        raise ValueError("sensor draws (noise, jitter) need a PRNG key")
    loop = check_mode(mode)

    def over_starts(sys_, exp_, xs):
        return _over_starts(lambda x0, k: _single_cost(sys_, exp_, x0, k, n_samples, weights, loop, remat), xs, key)

    if ensemble is None:
        return over_starts(system, experiment, starts)
    q, p = starts[:, :2], starts[:, 2:4]
    dq = jax.vmap(lambda qq, pp: velocities(system.rig, qq, pp))(q, p)

    def one(fr, rg, sd):
        p_rig = jax.vmap(lambda qq, vv: momenta(rg, qq, vv))(q, dq)
        xs = jnp.concatenate([q, p_rig, starts[:, 4:]], axis=1)
        exp_ = experiment if sd is None else sd.apply(experiment)
        return over_starts(system.with_plant(rg, fr), exp_, xs)

    return jax.vmap(one)(ensemble.frictions, ensemble.rigs, ensemble.sensors)


def batch_cost(
    system: System,
    experiment: Experiment,
    starts: Array,
    n_samples: int,
    weights: CostWeights = CostWeights(),
    mode: Loop | str = Loop.SAMPLED,
    ensemble: PlantEnsemble | None = None,
    remat: bool = True,
    key: Array | None = None,
    aggregate: Aggregate = Mean(),
) -> Array:
    """The scalar that is minimised: the mean of J over the starts (B, 6) and, over the K plants of
    ``ensemble``, the ``aggregate`` (:class:`tuning.Mean`, :class:`tuning.Worst`,
    :class:`tuning.CVaR`) of the draws' means."""
    if not isinstance(aggregate, Aggregate):
        raise TypeError(f"aggregate must be a tuning.Mean(), Worst() or CVaR(alpha), got {aggregate!r}")
    costs, _ = rollout_costs(system, experiment, starts, n_samples, weights, mode, ensemble, remat, key)
    if ensemble is None:
        return jnp.mean(costs)
    return aggregate(jnp.mean(costs, axis=1))


REACH_RANGES = {"q1": (-1.0, 1.0), "q2": (-0.6, 0.6), "dq1": (-2.0, 2.0), "dq2": (-4.0, 4.0)}
"""The default wide box of the sampled-reach term (deviations from the equilibrium, as
:data:`TRAINING_RANGES`): about half of its starts converge with the paper's gains. Its q2 range
reaches past the interval where Md ≻ 0 (|q2 − π| < 0.467 rad for Table I) on purpose: the law is
still a formula there, and which of those starts the loop recovers is what a domain-of-attraction
sweep measures."""


class ReachTolerance(NamedTuple):
    """What the sampled-reach surrogate calls converged (the defaults of the DoA sweep's
    :class:`idapbc_jax.doa.Tolerance`): ``angle`` [rad], ``velocity`` [rad/s] over the final
    ``window`` [s]; ``fail_angle`` [rad]: a start whose pendulum passes it (below the horizontal)
    has failed, and its term is held constant (see :func:`sampled_reach`); ``width``: the
    surrogate's softness in decades of the distance."""

    angle: float = math.radians(3.0)
    velocity: float = 0.5
    window: float = 1.0
    fail_angle: float = math.pi / 2
    width: float = 1.0


def _reach_single(system, experiment, x0, key, n, tol: ReachTolerance, mode: Loop, remat: bool):
    ro = rollout(system, experiment, x0, n, mode, key=key, remat=remat)
    k = max(1, min(n, int(round(tol.window / experiment.sample_period))))
    x = ro.x[-k:]
    dq = jax.vmap(lambda xx: velocities(system.rig, xx[:2], xx[2:4]))(x)
    e2 = x[:, 1] - jnp.pi
    e2 = jnp.arctan2(jnp.sin(e2), jnp.cos(e2))  # a pendulum that went round counts, as in the sweep
    d2 = jnp.mean(
        ((x[:, 0] - experiment.qd1) / tol.angle) ** 2
        + (e2 / tol.angle) ** 2
        + (dq[:, 0] / tol.velocity) ** 2
        + (dq[:, 1] / tol.velocity) ** 2
    )
    s = jax.nn.sigmoid(-jnp.log(d2) / (tol.width * math.log(10.0)))
    fell = jax.lax.stop_gradient(jnp.any(jnp.cos(ro.x[:, 1] - jnp.pi) < math.cos(tol.fail_angle)))
    return jnp.where(fell, jax.lax.stop_gradient(s), s)


def sampled_reach(
    system: System,
    experiment: Experiment,
    starts: Array,
    n_samples: int,
    tolerance: ReachTolerance = ReachTolerance(),
    mode: Loop | str = Loop.SAMPLED,
    key: Array | None = None,
    remat: bool = False,
) -> tuple[Array, Array]:
    """A smooth converged fraction of ``starts`` (B, 6): (its mean S, the per-start values (B,)).

    For each start, d² is the mean over the final ``window`` of the squared distance to the
    equilibrium in tolerances, ((q1 − qd1)/a)² + (wrap(q2 − π)/a)² + (q̇1/v)² + (q̇2/v)², and

        s = σ(−log₁₀(d²)/width) = 1 / (1 + (d²)^(1/(width·ln 10)))

    is 1/2 on the tolerance, → 1 well inside it, → 0 far outside: a logistic of the log distance,
    whose gradient reaches starts a few decades from the boundary. A start whose pendulum fell past
    ``fail_angle`` keeps its value but passes no gradient: after a fall the trajectory is chaotic
    and its sensitivity to the gains (10⁴ and more) says nothing about catching it. The real
    (non-smooth) fraction is the DoA sweep's (:func:`idapbc_jax.doa.sweep`).
    """
    loop = check_mode(mode)
    s = _over_starts(
        lambda x0, k: _reach_single(system, experiment, x0, k, n_samples, tolerance, loop, remat), starts, key
    )
    return jnp.mean(s), s


def cost_report(
    system: System,
    experiment: Experiment,
    starts: Array,
    n_samples: int,
    weights: CostWeights = CostWeights(),
    mode: Loop | str = Loop.SAMPLED,
    ensemble: PlantEnsemble | None = None,
    key: Array | None = None,
) -> dict:
    """Plain numbers: mean cost over finite rollouts, the per-start costs, converged fraction, ...
    (over the K plants of ``ensemble`` too, the costs then in draw-major order, K·B of them)."""
    costs, m = jax.jit(rollout_costs, static_argnums=(3, 4, 5, 7))(
        system, experiment, starts, n_samples, weights, mode, ensemble, False, key
    )
    c = np.asarray(costs).ravel()
    finite = np.isfinite(c)
    penal = np.where(finite, c, weights.failure + np.nanmax(np.where(finite, c, np.nan), initial=0.0))
    return {
        "mean_cost": float(np.mean(penal)),
        "costs": penal.tolist(),
        "non_finite": int((~finite).sum()),
        "converged_fraction": float(np.mean(np.asarray(m["converged"]).ravel() & finite)),
        "mean_saturation_s": float(np.nanmean(np.asarray(m["saturation_s"]).ravel())),
        "mean_ise": float(np.nanmean(np.asarray(m["ise"]).ravel())),
    }
