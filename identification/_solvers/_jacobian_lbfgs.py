"""L-BFGS with a strong-Wolfe line search on the host, from the problem's own compiled residuals
and Jacobian: no program of its own but three small ones."""

from __future__ import annotations

import math
from collections.abc import Callable
from dataclasses import dataclass
from typing import Any, NamedTuple

import jax.numpy as jnp

from .._programs import mean_square, program
from ._solution import RESULTS

__all__ = ["JacobianLBFGS"]


class _State(NamedTuple):
    value: Any  # L(y)
    grad: Any  # ∇L(y) (P,)
    S: Any  # the last `memory` steps s = y_{k+1} − y_k (m, P), newest last
    Y: Any  # their gradient changes (m, P)
    pairs: int  # how many of the m rows hold a pair
    gmax: float  # ‖∇L(y)‖∞
    calm: int  # steps in a row with a relative change of L below rtol
    stalled: bool  # the last line search found no lower loss


@dataclass(frozen=True)
class JacobianLBFGS:
    """L-BFGS on the mean squared residual L(y) = mean(r²) of ``residuals(y, args)`` (M,), with
    ∇L = 2Jᵀr/M from ``jacobian(y, args)`` (M, P): the programs the Levenberg–Marquardt stages
    and the uncertainty use, so the stage compiles nothing of its own but three small programs
    (the gradient, the two-loop direction and the memory). Where the forward-mode Jacobian is
    cheap (few columns per window) this saves :class:`LBFGS`'s step program, whose reverse-mode
    line search is a fit's largest compilation; where it has many columns, each gradient costs
    more than a reverse pass (the fit chooses: :func:`~identification.fit`).

    **The step** (Nocedal & Wright, *Numerical Optimization*, Alg. 7.4, 3.5 and 3.6): the
    direction d = −H∇L from the last ``memory`` pairs (s, Δ∇L), H₀ = (sᵀΔ∇L / Δ∇Lᵀ Δ∇L)·I (the
    first step: d = −∇L·min(1, 1/‖∇L‖₂), a step of at most 1); then a line search for α with the strong Wolfe conditions

        L(y + αd) ≤ L(y) + c1·α·∇Lᵀd,   |∇L(y + αd)ᵀd| ≤ c2·|∇Lᵀd|,

    from α = 1, doubling while the loss falls and the slope is negative, and zooming by safeguarded
    quadratic interpolation once a bracket is found; at most ``max_evaluations`` losses. A trial
    point that fails the first condition costs ``residuals`` alone; ``jacobian`` runs only where it
    holds, and a trial whose gradient is not finite counts as a step too far. A pair with
    sᵀΔ∇L ≤ 0 is not kept. If no trial lowers the loss, the step keeps y.

    **Terminates** (:class:`RESULTS`): ``rtol`` when the loss changed by less than ``rtol``
    relatively in ``patience`` steps in a row; ``gtol`` when ‖∇L‖∞ < ``gtol``; ``no_decrease``
    when a line search found no lower loss.
    """

    residuals: Callable
    jacobian: Callable
    rtol: float = 1e-10
    gtol: float = 1e-12
    patience: int = 5
    memory: int = 10
    c1: float = 1e-4
    c2: float = 0.9
    max_evaluations: int = 20

    def init(self, y, args) -> _State:
        r = self.residuals(y, args)
        grad, gmax = _gradient(r, self.jacobian(y, args))
        empty = jnp.zeros((self.memory, y.size), dtype=y.dtype)
        return _State(float(mean_square(r)), grad, empty, empty, 0, float(gmax), 0, False)

    def step(self, y, args, state: _State):
        s = state
        d, slope = _direction(s.grad, s.S, s.Y, s.pairs)
        slope = float(slope)
        if not slope < 0.0:  # not a descent direction (a broken curvature pair): restart from −∇L
            s = s._replace(pairs=0)
            d, slope = _direction(s.grad, s.S, s.Y, 0)
            slope = float(slope)
        found = self._line_search(y, args, d, s.value, slope)
        if found is None:
            return y, s._replace(calm=0, stalled=True)
        alpha, value, grad, gmax = found
        y_new = y + alpha * d
        S, Y, pairs = _remember(s.S, s.Y, alpha * d, grad - s.grad, s.pairs)
        calm = s.calm + 1 if abs(s.value - value) <= self.rtol * max(abs(value), 1e-300) else 0
        return y_new, _State(value, grad, S, Y, int(pairs), gmax, calm, False)

    def _line_search(self, y, args, d, f0: float, slope0: float):
        """(α, L, ∇L, ‖∇L‖∞) at a step that satisfies the strong Wolfe conditions, or the lowest
        of those that satisfy the first; None when no trial lowered the loss."""

        def value(a):
            r = self.residuals(y + a * d, args)
            return float(mean_square(r)), r

        def armijo(a, f):
            return math.isfinite(f) and f <= f0 + self.c1 * a * slope0

        best = None  # (α, L, ∇L, ‖∇L‖∞): the lowest trial with a gradient, all of them Armijo
        lo, f_lo, g_lo = 0.0, f0, slope0
        hi, f_hi = None, None
        a = 1.0
        for _ in range(self.max_evaluations):
            f, r = value(a)
            if not armijo(a, f) or f >= f_lo:
                hi, f_hi = a, f
            else:
                grad, gmax = _gradient(r, self.jacobian(y + a * d, args))
                g = float(grad @ d)
                if not math.isfinite(g):  # a gradient that is not finite: treated as a step too far
                    hi, f_hi = a, math.inf
                else:
                    if best is None or f < best[1]:
                        best = (a, f, grad, float(gmax))
                    if abs(g) <= -self.c2 * slope0:
                        return a, f, grad, float(gmax)
                    if hi is not None and g * (hi - lo) >= 0:
                        hi, f_hi = lo, f_lo
                    elif hi is None and g >= 0:
                        hi, f_hi = lo, f_lo
                    lo, f_lo, g_lo = a, f, g
            if hi is None:
                a = 2.0 * a  # the loss still falls and the slope is negative: go further
                continue
            # zoom: the minimum of the quadratic through (lo, f_lo, g_lo) and (hi, f_hi), kept
            # inside the middle 80 % of the bracket; bisection where f_hi is not finite
            width = hi - lo
            a = lo + 0.5 * width
            if f_hi is not None and math.isfinite(f_hi):
                denom = 2.0 * (f_hi - f_lo - g_lo * width)
                if denom > 0:
                    a = lo - g_lo * width * width / denom
            low, high = sorted((lo + 0.1 * width, hi - 0.1 * width))
            a = min(max(a, low), high)
        return best

    def terminate(self, y, args, state: _State):
        if not math.isfinite(state.value):
            return True, RESULTS.nonfinite
        if state.stalled:
            return True, RESULTS.no_decrease
        if state.calm >= self.patience:
            return True, RESULTS.rtol
        if state.gmax < self.gtol:
            return True, RESULTS.gtol
        return False, None

    def loss(self, state: _State) -> float:
        return float(state.value)


@program
def _gradient(r, J):
    """(∇L = 2Jᵀr/M of L = mean(r²), ‖∇L‖∞)."""
    grad = 2.0 * (J.T @ r) / r.size
    return grad, jnp.max(jnp.abs(grad))


@program
def _direction(g, S, Y, pairs):
    """(d = −H∇L by the two-loop recursion over the rows of S and Y that hold pairs, ∇Lᵀd); with
    no pair, the first step −∇L·min(1, 1/‖∇L‖₂)."""
    m = S.shape[0]
    held = jnp.arange(m) >= m - pairs  # the newest pairs are the last rows
    sy = jnp.sum(S * Y, axis=1)
    rho = jnp.where(held, 1.0 / jnp.where(held, sy, 1.0), 0.0)
    q = g
    alphas = []
    for i in range(m - 1, -1, -1):  # newest first
        a = rho[i] * (S[i] @ q)
        alphas.append(a)
        q = q - a * Y[i]
    gamma = jnp.where(
        pairs > 0,
        sy[-1] / jnp.maximum(Y[-1] @ Y[-1], 1e-300),
        jnp.minimum(1.0, 1.0 / jnp.maximum(jnp.linalg.norm(g), 1e-300)),
    )
    z = gamma * q
    for i, a in zip(range(m), reversed(alphas), strict=True):  # oldest first
        b = rho[i] * (Y[i] @ z)
        z = z + S[i] * (a - b)
    d = -z
    return d, g @ d


@program
def _remember(S, Y, s, y, pairs):
    """The memory with the pair (s, y) appended (the oldest dropped), unless sᵀy ≤ 0."""
    keep = (s @ y) > 1e-12 * jnp.linalg.norm(s) * jnp.linalg.norm(y)
    S_new = jnp.where(keep, jnp.concatenate([S[1:], s[None]]), S)
    Y_new = jnp.where(keep, jnp.concatenate([Y[1:], y[None]]), Y)
    return S_new, Y_new, jnp.where(keep, jnp.minimum(pairs + 1, S.shape[0]), pairs)
