"""Damped Gauss–Newton on every window's start state, the global parameters held."""

from __future__ import annotations

from dataclasses import dataclass
from typing import Any, NamedTuple

import jax
import jax.numpy as jnp

from .._programs import program
from ._solution import RESULTS

__all__ = ["WindowStates"]


class _State(NamedTuple):
    mu: Any  # damping of each window (nwin,)
    k: Any  # steps made
    value: Any  # the loss at y


@dataclass(frozen=True)
class WindowStates:
    """The window-state profile: with θ's global parameters held, every window's start state
    (velocities, ζ) takes damped Gauss–Newton steps on its own residuals,

        (J_bᵀJ_b + μ_b diag(J_bᵀJ_b)) δ_b = −J_bᵀr_b,

    a window's step kept when it lowers that window's Σr² (μ_b ÷ 3), else dropped (μ_b × 4). The
    windows are independent, so one forward-mode product per state component gives every window's
    Jacobian at once.

    A solver of a fixed number of steps: ``terminate`` after ``steps`` (:attr:`RESULTS.steps`);
    :meth:`run` makes them in one program (a ``fori_loop``, so the step compiles once whatever
    ``steps`` is), for use inside other programs (the problem's ``profile_states``).
    """

    steps: int = 4

    def init(self, y, args) -> _State:
        from .._problem import loss

        return _State(jnp.full((args.nwin,), 1e-3), jnp.asarray(0), loss(y, args))

    def step(self, y, args, state: _State):
        return _profile_step(y, args, state)

    def terminate(self, y, args, state: _State):
        return (int(state.k) >= self.steps, RESULTS.steps)

    def loss(self, state: _State) -> float:
        return float(state.value)

    def run(self, y, args, steps: int | None = None):
        """θ after ``steps`` (default :attr:`steps`) steps, traceable."""
        ng, nw, ns = len(args.names), args.nwin, args.state_size

        def body(_, carry):
            w, mu = carry
            return _one_step(y[:ng], w, mu, args)

        w0 = y[ng:].reshape(nw, ns)
        w, _ = jax.lax.fori_loop(0, self.steps if steps is None else steps, body, (w0, jnp.full((nw,), 1e-3)))
        return jnp.concatenate([y[:ng], w.ravel()])


def _one_step(g, w, mu, args):
    from .._problem import _residuals

    nw, ns = args.nwin, args.state_size

    def res_w(s):
        return _residuals(jnp.concatenate([g, s.ravel()]), args, args.model.tangent_unroll).reshape(nw, -1)

    eye = jnp.eye(ns)
    cols = [jax.jvp(res_w, (w,), (jnp.zeros_like(w).at[:, j].set(1.0),)) for j in range(ns)]
    r = cols[0][0]
    J = jnp.stack([c[1] for c in cols], axis=-1)  # (nw, M, ns)
    A = jnp.einsum("bmi,bmj->bij", J, J)
    gr = jnp.einsum("bmi,bm->bi", J, r)
    damp = mu[:, None, None] * (A * eye[None, :, :] + 1e-30 * eye[None, :, :])
    delta = -jnp.linalg.solve(A + damp, gr[:, :, None])[:, :, 0]
    delta = jnp.where(jnp.isfinite(delta), delta, jnp.zeros_like(delta))
    r_new = res_w(w + delta)
    old, new = jnp.sum(r**2, axis=1), jnp.sum(r_new**2, axis=1)
    better = jnp.isfinite(new) & (new < old)
    return jnp.where(better[:, None], w + delta, w), jnp.where(better, mu / 3, mu * 4)


@program
def _profile_step(y, args, state: _State):
    from .._problem import _residuals

    ng, nw, ns = len(args.names), args.nwin, args.state_size
    w, mu = _one_step(y[:ng], y[ng:].reshape(nw, ns), state.mu, args)
    y_new = jnp.concatenate([y[:ng], w.ravel()])
    value = jnp.mean(_residuals(y_new, args) ** 2)
    return y_new, _State(mu, state.k + 1, value)
