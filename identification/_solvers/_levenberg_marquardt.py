"""Levenberg–Marquardt on weighted residuals, on the device."""

from __future__ import annotations

from collections.abc import Callable
from dataclasses import dataclass
from typing import Any, NamedTuple

import jax
import jax.numpy as jnp
import numpy as np

from .._programs import program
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
    ``no_decrease`` when no trial lowered it. A step calls ``residuals`` and ``jacobian`` (the
    problem's own compiled programs, which the other solvers and the uncertainty share) and two
    small compiled programs for the damped solve and the normal equations; ``terminate`` reads
    four scalars.
    """

    residuals: Callable
    jacobian: Callable
    rtol: float = 1e-10
    predicted_fraction: float = 0.1
    trials: int = 12
    mu0: float = 1e-3

    def init(self, y, args) -> _State:
        r = self.residuals(y, args)
        A, g, predicted = _normal(self.jacobian(y, args), r)
        return _State(r, r @ r, jnp.asarray(self.mu0, dtype=r.dtype), A, g, predicted, jnp.inf, True)

    def step(self, y, args, state: _State):
        # the residuals and the Jacobian are the module's own compiled programs (shared with the
        # other solvers, the restarts and the uncertainty); the damped solves are a small program
        s = state
        mu = s.mu
        for _ in range(self.trials):
            cand, ok = _damped(s.A, s.g, mu, y)
            rc = self.residuals(cand, args)
            sc, accepted = _accept(rc, ok, s.ssr)
            if bool(accepted):
                A, g, predicted = _normal(self.jacobian(cand, args), rc)
                change = (s.ssr - sc) / s.ssr
                return cand, _State(rc, sc, jnp.maximum(mu / 3, 1e-12), A, g, predicted, change, True)
            mu = mu * 4
        return y, s._replace(mu=mu, change=0.0, improved=False)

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


@program
def _normal(J, r):
    """(JᵀJ, Jᵀr, gᵀ(JᵀJ)⁻¹g)."""
    A, g = J.T @ J, J.T @ r
    x, *_ = jnp.linalg.lstsq(A, g, rcond=1e-14)
    predicted = jnp.where(jnp.all(jnp.isfinite(x)), g @ x, jnp.inf)
    return A, g, predicted


@program
def _damped(A, g, mu, y):
    """y + δ, (JᵀJ + μ diag(JᵀJ)) δ = −Jᵀr, and whether δ is finite."""
    delta = jnp.linalg.solve(A + mu * jnp.diag(jnp.diag(A) + 1e-30), -g)
    ok = jnp.all(jnp.isfinite(delta))
    return y + jnp.where(ok, delta, 0.0), ok


@program
def _accept(rc, ok, ssr):
    sc = rc @ rc
    return sc, ok & jnp.isfinite(sc) & (sc < ssr)
