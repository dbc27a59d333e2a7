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
starts (and, for robust tuning, over friction draws of the plant; the controller keeps its nominal
friction model). Non-finite rollouts (a start that diverges) are reported, and the optimiser skips
any step whose gradient is not finite.
"""

from __future__ import annotations

from typing import NamedTuple

import jax
import jax.numpy as jnp
import numpy as np
from jax import Array

from idapbc_jax import Dahl, Experiment, System, rollout

__all__ = [
    "CostWeights",
    "TRAINING_RANGES",
    "friction_draws",
    "rollout_costs",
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


def friction_draws(nominal: Dahl, spread: tuple[float, float, float], n: int, seed: int = 0) -> Dahl:
    """n plant frictions around ``nominal`` (a Dahl of (n,) leaves).

    The first three are the nominal values and all three parameters scaled by (1 − spread) and by
    (1 + spread) (the corners that matter most); further draws are uniform in nominal·(1 ± spread).
    """
    if n < 1:
        raise ValueError(f"the number of friction draws must be >= 1, got {n}")
    rng = np.random.default_rng(seed)
    s = np.asarray(spread, dtype=float)
    if s.shape != (3,) or np.any(s < 0) or np.any(s >= 1):
        raise ValueError(f"spread must be three numbers in [0, 1), got {spread}")
    scale = np.concatenate([np.ones((1, 3)), 1 - s[None], 1 + s[None], 1 + s * rng.uniform(-1, 1, (max(0, n - 3), 3))])[
        :n
    ]
    nom = np.array([float(nominal.sigma0), float(nominal.fc), float(nominal.fv)])
    f = nom * scale
    return Dahl(sigma0=jnp.asarray(f[:, 0]), fc=jnp.asarray(f[:, 1]), fv=jnp.asarray(f[:, 2]))


def _single_cost(system, experiment, x0, key, n, weights: CostWeights, mode: str, remat: bool):
    ts = experiment.sample_period
    ro = rollout(system, experiment, x0, n, mode, key=key, remat=remat)
    x, u = ro.x, ro.u
    e1 = x[:, 0] - experiment.qd1
    e2 = x[:, 1] - jnp.pi
    ise = ts * jnp.sum(weights.q1 * e1**2 + weights.q2 * e2**2 + weights.u * u**2)
    lim = experiment.torque_limit
    sat_time = ts * jnp.sum(jax.nn.sigmoid((jnp.abs(u) - 0.99 * lim) / (0.01 * lim)))
    k = max(1, int(round(weights.final_fraction * n)))
    ebar = jnp.mean(e1[-k:] ** 2 + e2[-k:] ** 2)
    fail = 1.0 - jnp.exp(-((ebar / weights.tol**2) ** 2))
    total = ise + weights.saturation * sat_time + weights.failure * fail
    hard_sat = ts * jnp.sum((jnp.abs(u) >= lim * (1 - 1e-9)).astype(u.dtype))
    converged = ebar < weights.tol**2
    return total, {"ise": ise, "saturation_s": hard_sat, "converged": converged, "final_error": jnp.sqrt(ebar)}


def rollout_costs(
    system: System,
    experiment: Experiment,
    starts: Array,
    n_samples: int,
    weights: CostWeights = CostWeights(),
    mode: str = "sampled",
    frictions: Dahl | None = None,
    remat: bool = False,
    key: Array | None = None,
):
    """Per-start costs (and metrics), vmapped; with ``frictions`` (a Dahl of (K,) leaves) shape (K, B).

    ``key`` drives the measurement noise / dither of the twin (one sub-key per start, the same
    for every friction draw and every call: common random numbers).
    """
    keys = None if key is None else jax.random.split(key, starts.shape[0])

    def over_starts(sys_):
        if keys is None:
            return jax.vmap(lambda x0: _single_cost(sys_, experiment, x0, None, n_samples, weights, mode, remat))(
                starts
            )
        return jax.vmap(lambda x0, k: _single_cost(sys_, experiment, x0, k, n_samples, weights, mode, remat))(
            starts, keys
        )

    if frictions is None:
        return over_starts(system)
    nominal = system.controller_friction

    def one(fr):
        return over_starts(System(rig=system.rig, friction=fr, gains=system.gains, model_friction=nominal))

    return jax.vmap(one)(frictions)


def batch_cost(
    system,
    experiment,
    starts,
    n_samples,
    weights=CostWeights(),
    mode="sampled",
    frictions=None,
    remat=True,
    key=None,
    aggregate="mean",
):
    """The scalar that is minimised: the mean of J over the starts, and over the friction draws
    either their mean (``aggregate="mean"``) or the worst draw's mean (``"max"``)."""
    costs, _ = rollout_costs(system, experiment, starts, n_samples, weights, mode, frictions, remat, key)
    if frictions is None or aggregate == "mean":
        return jnp.mean(costs)
    if aggregate == "max":
        return jnp.max(jnp.mean(costs, axis=1))
    raise ValueError(f"aggregate must be 'mean' or 'max', got {aggregate!r}")


def cost_report(
    system, experiment, starts, n_samples, weights=CostWeights(), mode="sampled", frictions=None, key=None
) -> dict:
    """Plain numbers: mean cost over finite rollouts, the per-start costs, converged fraction, ..."""
    costs, m = jax.jit(rollout_costs, static_argnums=(3, 4, 5, 7))(
        system, experiment, starts, n_samples, weights, mode, frictions, False, key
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
