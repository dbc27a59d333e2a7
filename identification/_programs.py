"""The fit's compiled programs: jitted once per shape at module level, and released in bulk.

Every program of a fit (:mod:`identification._problem`, the solvers, the σ0 comparison) is made by
:func:`program`, a ``jax.jit`` that also registers it. A program compiled for one log's shapes is
shared by every stage, restart and later fit of the same shapes; but a process that fits many logs
of other shapes (a study, the test suite) would hold all their programs, each with its own
machine code. :func:`release` frees them when more than :data:`PROGRAM_LIMIT` are held; ``fit``
calls it before it starts.
"""

from __future__ import annotations

from collections.abc import Callable

import jax
import jax.numpy as jnp

__all__ = ["PROGRAM_LIMIT", "program", "held", "release", "strong_leaves", "mean_square"]

PROGRAM_LIMIT = 64
"""Compiled programs (one per function and shape) held before :func:`release` frees them: a fit
makes about 20 to 40, so two fits of the same shapes share theirs (the 13th different log of a
randomised study once ran the process out of memory maps, without a limit)."""

_PROGRAMS: list = []


def program(fun: Callable | None = None, **jit_kwargs):
    """``jax.jit(fun, **jit_kwargs)``, registered for :func:`release` (a decorator, with or
    without keyword arguments)."""

    def make(f):
        jitted = jax.jit(f, **jit_kwargs)
        _PROGRAMS.append(jitted)
        return jitted

    return make(fun) if fun is not None else make


def held() -> int:
    """The compiled programs the registered functions hold."""
    return sum(int(f._cache_size()) for f in _PROGRAMS)


def release(limit: int = PROGRAM_LIMIT) -> bool:
    """Free every compiled program (``jax.clear_caches``) when more than ``limit`` are held;
    whether it did."""
    if held() <= limit:
        return False
    jax.clear_caches()
    return True


def strong_leaves(tree):
    """The same pytree with every leaf an array of its own dtype, not weakly typed: a program
    compiled for one call's leaves is then the one for the next call's of the same shapes (optax's
    weakly typed initial line-search state once made the whole L-BFGS step compile twice)."""
    return jax.tree.map(lambda x: jnp.asarray(x, dtype=jnp.result_type(x)), tree)


@program
def mean_square(r):
    """mean(r²): a loss from residuals that a compiled program already computed (a loss program
    of its own would compile the whole simulation again)."""
    return jnp.mean(r**2)
