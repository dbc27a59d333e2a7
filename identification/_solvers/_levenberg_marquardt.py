"""Levenberg–Marquardt on weighted residuals, on the device."""

from __future__ import annotations

import functools
from collections.abc import Callable
from dataclasses import dataclass
from typing import Any, NamedTuple

import jax
import jax.numpy as jnp
import numpy as np

from ._solution import RESULTS

__all__ = ["LevenbergMarquardt"]


class _State(NamedTuple):
    r: Any  # residuals at y (M,)
    ssr: Any  # Σ r²
    mu: Any  # damping
    A: Any  # JᵀJ at y (P, P)
    g: Any  # Jᵀr at y (P,)
    predicted: Any  # gᵀ(JᵀJ)⁻¹g, the decrease a full Gauss-Newton step predicts
    change: Any  # relative decrease of Σ r² by the last step
    improved: Any  # whether the last step lowered Σ r²


@dataclass(frozen=True)
class LevenbergMarquardt:
    """Levenberg–Marquardt with Marquardt's scaling, on residuals ``residuals(y, args)`` (M,) and
    their Jacobian ``jacobian(y, args)`` (M, P)::

        (JᵀJ + μ diag(JᵀJ)) δ = −Jᵀr,

    a step accepted when it lowers Σr² (μ ÷ 3), otherwise μ × 4 and tried again, at most
    ``trials`` times.

    **Terminates** (:class:`RESULTS`): ``predicted`` when gᵀ(JᵀJ)⁻¹g, the decrease a full
    Gauss–Newton step predicts, is below ``predicted_fraction`` of one residual's variance
    s² = Σr²/(M − P); ``rtol`` when a step lowered Σr² by less than ``rtol`` relatively;
    ``no_decrease`` when no trial lowered it. Each step is one compiled program (the Jacobian,
    the damped solves, the residuals of each trial); ``terminate`` reads four scalars.
    """

    residuals: Callable
    jacobian: Callable
    rtol: float = 1e-10
    predicted_fraction: float = 0.1
    trials: int = 12
    mu0: float = 1e-3

    def init(self, y, args) -> _State:
        return _lm_init(self, y, args)

    def step(self, y, args, state: _State):
        return _lm_step(self, y, args, state)

    def terminate(self, y, args, state: _State):
        ssr, predicted, change, improved = (
            float(v) for v in jax.device_get((state.ssr, state.predicted, state.change, state.improved))
        )
        if not np.isfinite(ssr):
            return True, RESULTS.nonfinite
        m, p = state.r.size, y.size
        if predicted < self.predicted_fraction * ssr / max(m - p, 1):
            return True, RESULTS.predicted
        if not improved:
            return True, RESULTS.no_decrease
        if change < self.rtol:
            return True, RESULTS.rtol
        return False, None

    def loss(self, state: _State) -> float:
        return float(state.ssr) / state.r.size


def _normal(solver: LevenbergMarquardt, y, args, r):
    J = solver.jacobian(y, args)
    A, g = J.T @ J, J.T @ r
    x, *_ = jnp.linalg.lstsq(A, g, rcond=1e-14)
    predicted = jnp.where(jnp.all(jnp.isfinite(x)), g @ x, jnp.inf)
    return A, g, predicted


@functools.partial(jax.jit, static_argnums=0)
def _lm_init(solver: LevenbergMarquardt, y, args) -> _State:
    r = solver.residuals(y, args)
    A, g, predicted = _normal(solver, y, args, r)
    f = jnp.asarray(1.0, dtype=r.dtype)
    return _State(r, r @ r, f * solver.mu0, A, g, predicted, f * jnp.inf, jnp.asarray(True))


@functools.partial(jax.jit, static_argnums=0)
def _lm_step(solver: LevenbergMarquardt, y, args, s: _State):
    D = jnp.diag(jnp.diag(s.A) + 1e-30)

    def trial(carry):
        k, mu, _, cand, rc, sc = carry
        delta = jnp.linalg.solve(s.A + mu * D, -s.g)
        ok = jnp.all(jnp.isfinite(delta))
        cand = y + jnp.where(ok, delta, 0.0)
        rc = solver.residuals(cand, args)
        sc = rc @ rc
        accepted = ok & jnp.isfinite(sc) & (sc < s.ssr)
        return k + 1, jnp.where(accepted, mu, mu * 4), accepted, cand, rc, sc

    def more(carry):
        k, _, accepted, *_ = carry
        return (k < solver.trials) & ~accepted

    _, mu, accepted, cand, rc, sc = jax.lax.while_loop(more, trial, (0, s.mu, False, y, s.r, s.ssr))
    y_new = jnp.where(accepted, cand, y)
    r_new = jnp.where(accepted, rc, s.r)
    ssr_new = jnp.where(accepted, sc, s.ssr)
    A, g, predicted = _normal(solver, y_new, args, r_new)
    change = jnp.where(accepted, (s.ssr - ssr_new) / s.ssr, 0.0)
    mu_new = jnp.where(accepted, jnp.maximum(mu / 3, 1e-12), mu)
    return y_new, _State(r_new, ssr_new, mu_new, A, g, predicted, change, accepted)
