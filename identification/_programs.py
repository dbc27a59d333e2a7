"""The fit's compiled programs: jitted once per shape at module level, and released in bulk.

Every program of a fit (:mod:`identification._problem`, the solvers, the σ0 comparison) is made by
:func:`program`, a ``jax.jit`` that also registers it. A program compiled for one log's shapes is
shared by every stage, restart and later fit of the same shapes; but a process that fits many logs
of other shapes (a study, the test suite) would hold all their programs, each with its own
machine code. :func:`release` frees them when more than :data:`PROGRAM_LIMIT` are held; ``fit``
calls it before it starts. Where the command line keeps traced programs between processes
(:func:`idapbc_jax.programs.use_program_cache`), a :class:`Program` reads its program back from
there for shapes it met in an earlier process, instead of tracing it again (about 6 s of a warm
EMPS fit).
"""

from __future__ import annotations

import functools
import inspect
import os
from collections.abc import Callable, Sequence
from concurrent.futures import ThreadPoolExecutor
from typing import Any

import jax
import jax.numpy as jnp
from jax.core import Tracer

from idapbc_jax.programs import cached_jit, program_cache_dir

__all__ = [
    "PROGRAM_LIMIT",
    "Program",
    "THREADS",
    "program",
    "held",
    "release",
    "strong_leaves",
    "mean_square",
    "threads",
    "side_by_side",
]

PROGRAM_LIMIT = 64
"""Compiled programs (one per function and shape) held before :func:`release` frees them: a fit
makes about 20 to 40, so two fits of the same shapes share theirs (the 13th different log of a
randomised study once ran the process out of memory maps, without a limit)."""

_PROGRAMS: list = []


class Program:
    """A fit's program: ``jax.jit(fun, **jit_kwargs)``, and, where the command line keeps traced
    programs between processes (:func:`idapbc_jax.programs.use_program_cache`), the same program
    read back from there instead of traced again (:func:`idapbc_jax.programs.cached_jit`, one per
    value of the static arguments; the arguments' structure, static fields included, is part of
    what it is kept under). Called inside another program's trace, it is the plain jitted
    function, traced into its caller."""

    def __init__(self, fun: Callable, jit_kwargs: dict):
        self.jitted = jax.jit(fun, **jit_kwargs)
        self._fun = fun
        self._signature = inspect.signature(fun)
        params = list(self._signature.parameters)
        nums = jit_kwargs.get("static_argnums", ())
        names = jit_kwargs.get("static_argnames", ())
        nums = (nums,) if isinstance(nums, int) else tuple(nums)
        names = (names,) if isinstance(names, str) else tuple(names)
        self._static = frozenset(names) | {params[i] for i in nums}
        self._name = f"{fun.__module__}.{fun.__qualname__}".replace("<", "").replace(">", "")
        self._kept: dict[tuple, Callable] = {}
        functools.update_wrapper(self, fun)

    def __call__(self, *args, **kwargs):
        if program_cache_dir() is None or any(isinstance(x, Tracer) for x in jax.tree.leaves((args, kwargs))):
            return self.jitted(*args, **kwargs)
        bound = self._signature.bind(*args, **kwargs)
        bound.apply_defaults()
        static = tuple((k, v) for k, v in bound.arguments.items() if k in self._static)
        dynamic = [k for k in bound.arguments if k not in self._static]
        run = self._kept.get(static)
        if run is None:
            fixed = dict(static)

            def of_dynamic(*values):
                return self._fun(**dict(zip(dynamic, values)), **fixed)

            run = self._kept[static] = cached_jit(self._name, of_dynamic, key=repr(static))
        return run(*(bound.arguments[k] for k in dynamic))

    def _cache_size(self) -> int:
        """The programs compiled by the jitted function (those read back are compiled by their own)."""
        return int(self.jitted._cache_size())  # type: ignore[attr-defined]


def program(fun: Callable | None = None, **jit_kwargs):
    """A :class:`Program` of ``fun`` (``jax.jit(fun, **jit_kwargs)``), registered for
    :func:`release` (a decorator, with or without keyword arguments)."""

    def make(f):
        p = Program(f, jit_kwargs)
        _PROGRAMS.append(p)
        return p

    return make(fun) if fun is not None else make


def held() -> int:
    """The compiled programs the registered functions hold."""
    return sum(f._cache_size() for f in _PROGRAMS)


def release(limit: int = PROGRAM_LIMIT) -> bool:
    """Free every compiled program (``jax.clear_caches``) when more than ``limit`` are held;
    whether it did."""
    if held() <= limit:
        return False
    jax.clear_caches()
    for p in _PROGRAMS:
        p._kept.clear()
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


THREADS: int | None = None
"""The threads on which a fit runs its independent pieces of work at once (the σ0 candidates, the
restarts); ``None``: the environment's ``IDAPBC_THREADS``, else the cores this process may use
(``os.sched_getaffinity``), at most 8. XLA's
CPU runtime runs each of the fit's programs on one core (measured: two window-state profiles in two
threads took 4.9 s against 9.4 s one after the other on two cores, and 9.7 s on one core), so a
second core halves the wall time of independent runs. The results do not depend on it: each run is
the same computation, and the runs are taken in the order a single thread makes them."""


def threads() -> int:
    """The threads :func:`side_by_side` uses: :data:`THREADS`, or the cores this process may use."""
    if THREADS is not None:
        return max(1, int(THREADS))
    given = os.environ.get("IDAPBC_THREADS", "").strip()
    if given:
        if not given.isdigit() or int(given) < 1:
            from idapbc_jax import ParameterError

            raise ParameterError(f"IDAPBC_THREADS must be a whole number of threads, at least 1; got {given!r}")
        return int(given)
    try:
        cores = len(os.sched_getaffinity(0))
    except AttributeError:  # not on Linux
        cores = os.cpu_count() or 1
    return max(1, min(cores, 8))


def side_by_side(tasks: Sequence[Callable[[], Any]], workers: int | None = None) -> list[Any]:
    """Each of ``tasks`` called, the results in order: the first on this thread, the others at once
    on up to ``workers`` − 1 more (:func:`threads` by default); one after the other with one worker.
    The tasks must not compile what another compiles at the same time (compile it first): two
    threads that miss the same program's cache both compile it."""
    workers = threads() if workers is None else workers
    if workers <= 1 or len(tasks) <= 1:
        return [t() for t in tasks]
    with ThreadPoolExecutor(max_workers=min(workers - 1, len(tasks) - 1)) as pool:
        futures = [pool.submit(t) for t in tasks[1:]]
        try:
            first = tasks[0]()
        finally:
            rest = [f.exception() for f in futures]  # wait for every task, whatever the first did
        for err in rest:
            if err is not None:
                raise err
        return [first, *(f.result() for f in futures)]
