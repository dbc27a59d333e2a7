"""L-BFGS (optax's, zoom line search) on a scalar loss, on the device."""

from __future__ import annotations

from collections.abc import Callable
from dataclasses import dataclass
from typing import Any, NamedTuple

import jax
import jax.numpy as jnp
import numpy as np
import optax

from .._programs import program, strong_leaves
from ._solution import RESULTS

__all__ = ["LBFGS"]

_LBFGS = optax.lbfgs()


class _State(NamedTuple):
    opt: Any  # optax's state (the line search's value and gradient at y)
    value: Any  # L(y)
    previous: Any  # L before the last step
    gmax: Any  # ‖∇L(y)‖∞
    calm: Any  # steps in a row with a relative change of L below rtol


@dataclass(frozen=True)
class LBFGS:
    """optax's L-BFGS (zoom line search) on ``loss(y, args)``, the mean squared residual.

    The loss and gradient at the start come from ``residuals`` and ``jacobian`` (L = mean(r²),
    ∇L = 2Jᵀr/M), the programs the Levenberg–Marquardt stages and the uncertainty use anyway.

    **Terminates** (:class:`RESULTS`): ``rtol`` when the loss changed by less than ``rtol``
    relatively in ``patience`` steps in a row; ``gtol`` when ‖∇L‖∞ < ``gtol``.
    """

    loss_fn: Callable
    residuals: Callable
    jacobian: Callable
    rtol: float = 1e-10
    gtol: float = 1e-12
    patience: int = 5

    def init(self, y, args) -> _State:
        # from the problem's own compiled residuals and Jacobian, not a new program holding them
        return strong_leaves(_lbfgs_init(y, self.residuals(y, args), self.jacobian(y, args)))

    def step(self, y, args, state: _State):
        return _lbfgs_step(self, y, args, state)

    def terminate(self, y, args, state: _State):
        value, gmax, calm = (float(v) for v in jax.device_get((state.value, state.gmax, state.calm)))
        if not np.isfinite(value):
            return True, RESULTS.nonfinite
        if calm >= self.patience:
            return True, RESULTS.rtol
        if gmax < self.gtol:
            return True, RESULTS.gtol
        return False, None

    def loss(self, state: _State) -> float:
        return float(state.value)


@program
def _lbfgs_init(y, r, J) -> _State:
    with jax.numpy_dtype_promotion("standard"):  # optax mixes int32 counters and floats
        opt = _LBFGS.init(y)
    value, grad = jnp.mean(r**2), 2.0 * (J.T @ r) / r.size
    opt = optax.tree_utils.tree_set(opt, value=value, grad=grad)
    return _State(opt, value, value * jnp.inf, jnp.max(jnp.abs(grad)), jnp.asarray(0))


@program(static_argnums=0)
def _lbfgs_step(solver: LBFGS, y, args, s: _State):
    # the loss and its gradient at y are the ones the line search stored when it accepted y
    value = optax.tree_utils.tree_get(s.opt, "value")
    grad = optax.tree_utils.tree_get(s.opt, "grad")
    with jax.numpy_dtype_promotion("standard"):
        updates, opt = _LBFGS.update(
            grad, s.opt, y, value=value, grad=grad, value_fn=lambda th: solver.loss_fn(th, args)
        )
        y_new = optax.apply_updates(y, updates)
    new_value = optax.tree_utils.tree_get(opt, "value")
    new_grad = optax.tree_utils.tree_get(opt, "grad")
    calm_now = jnp.abs(value - new_value) <= solver.rtol * jnp.maximum(jnp.abs(new_value), 1e-300)
    calm = jnp.where(calm_now, s.calm + 1, 0)
    return y_new, strong_leaves(_State(opt, new_value, value, jnp.max(jnp.abs(new_grad)), calm))
