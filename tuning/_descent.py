"""The one optimiser of tuning: Adam (optax) on N stacked parameter vectors, every step kept admissible.

Single-objective tuning runs it with N = 1, a Pareto front with one row per weight vector. Each row
has its own Adam moments (``jax.vmap`` of the optax update), skips any step whose gradient is not
finite (``optax.apply_if_finite``) and has its step halved on the host until it stays admissible.
"""

from __future__ import annotations

import math
import time
from collections.abc import Callable
from dataclasses import dataclass, field

import jax
import jax.numpy as jnp
import numpy as np
import optax

from idapbc_jax import ParameterError

__all__ = ["OptimiserSettings", "Descent", "admissible_step", "descend"]


@dataclass(frozen=True)
class OptimiserSettings:
    """How the gains are searched: ``steps`` Adam iterations (the initial iterate is evaluated too,
    so steps + 1 evaluations), ``learning_rate`` Adam's step on θ (log-gains, logits),
    ``max_backtracks`` halvings of a step that would leave the admissible set (needed when k3 is
    fixed)."""

    steps: int = 15
    learning_rate: float = 0.05
    max_backtracks: int = 30

    def __post_init__(self) -> None:
        if isinstance(self.steps, bool) or int(self.steps) != self.steps or self.steps < 1:
            raise ParameterError(f"steps must be a whole number >= 1, got {self.steps!r}")
        if not (math.isfinite(self.learning_rate) and self.learning_rate > 0):
            raise ParameterError(f"the learning rate must be > 0, got {self.learning_rate}")
        if int(self.max_backtracks) != self.max_backtracks or self.max_backtracks < 0:
            raise ParameterError(f"max_backtracks must be a whole number >= 0, got {self.max_backtracks!r}")

    def describe(self) -> dict:
        return {"steps": self.steps, "learning_rate": self.learning_rate, "max_backtracks": self.max_backtracks}


def admissible_step(theta, updates, admissible: Callable[..., bool], max_backtracks: int):
    """theta + updates, the step halved until ``admissible`` holds (at most ``max_backtracks`` times);
    theta itself if no shortened step is admissible."""
    for _ in range(max_backtracks):
        new = theta + updates
        if admissible(new):
            return new
        updates = 0.5 * updates
    return theta


@dataclass
class Descent:
    """What :func:`descend` found: per row the lowest finite ``cost`` (N,), its iterate ``theta``
    (N, P) and its ``step`` (N,); ``history`` the cost of every row at every iteration (steps + 1, N)."""

    theta: np.ndarray
    cost: np.ndarray
    step: np.ndarray
    history: list[list[float]] = field(default_factory=list)


def descend(
    value_and_grad: Callable,
    theta0,
    admissible: Callable[[np.ndarray], bool],
    settings: OptimiserSettings,
    report: Callable[[int, np.ndarray, np.ndarray, object, float], None] | None = None,
) -> Descent:
    """Minimise each row of ``theta0`` (N, P) with Adam, every iterate admissible.

    **Arguments:** ``value_and_grad(theta)`` → ((cost (N,), aux), grad (N, P)) at the stacked
    iterates; ``admissible(theta_row)`` whether one row's parameters are admissible (the initial
    ones must be); ``settings``; ``report(iteration, theta (N, P), cost (N,), aux, seconds)``
    called after every evaluation (the iterate evaluated, the seconds of that iteration).
    **Returns:** a :class:`Descent`.
    """
    opt = optax.apply_if_finite(optax.adam(settings.learning_rate), max_consecutive_errors=1000)
    theta = jnp.asarray(theta0)
    if theta.ndim != 2:
        raise ValueError(f"theta0 must be (N, P), got shape {theta.shape}")
    with jax.numpy_dtype_promotion("standard"):  # optax mixes int32 counters and floats
        state = jax.vmap(opt.init)(theta)
    update = jax.vmap(opt.update)
    n = theta.shape[0]
    best = np.full(n, np.inf)
    best_theta = np.asarray(theta).copy()
    best_step = np.zeros(n, dtype=int)
    history: list[list[float]] = []
    for it in range(settings.steps + 1):
        t0 = time.perf_counter()
        (cost, aux), grad = value_and_grad(theta)
        c = np.asarray(cost, dtype=float).reshape(n)
        history.append(c.tolist())
        better = np.isfinite(c) & (c < best)
        best[better], best_theta[better], best_step[better] = c[better], np.asarray(theta)[better], it
        evaluated = theta
        if it < settings.steps:
            with jax.numpy_dtype_promotion("standard"):
                updates, state = update(grad, state, theta)
            th = [theta[i] for i in range(n)]
            theta = jnp.stack(
                [admissible_step(th[i], updates[i], admissible, settings.max_backtracks) for i in range(n)]
            )
        if report is not None:
            report(it, np.asarray(evaluated), c, aux, time.perf_counter() - t0)
    return Descent(theta=best_theta, cost=best, step=best_step, history=history)
