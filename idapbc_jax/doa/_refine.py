"""Adaptive boundary refinement of a grid sweep: fine resolution where the verdict changes.

A grid of n_i points per varied component is swept first. Then, ``levels`` times, every cell
of the current lattice (a box between 2^d neighbouring points, d the number of varied components)
whose corners disagree (or hold an uncertain start, :mod:`idapbc_jax.doa._certify`) is split in
two along every varied axis and its new points are swept; a cell whose corners agree passes their
verdict to its inner points without running them (settling times averaged from the corners). The
result lives on the full lattice of (n_i − 1)·2^levels + 1 points per axis, exactly the points
of :meth:`GridStarts.refined`, with ``evaluated`` marking the starts actually run. The cost grows
with the boundary's measure (about 2^levels × the boundary cells per level in 2-D), not with the
lattice: a 257×257 slice from a 17×17 start costs a small fraction of its 66 049 points.

Refinement assumes what every grid assumes, that no feature of the domain hides between
agreeing corners; its test checks it against the full grid.
"""

from __future__ import annotations

import itertools
import time
from collections.abc import Callable

import numpy as np

from idapbc_jax import Experiment, Loop, ParameterError, System

from ._certify import Certify, boundary_mask, uncertain_starts
from ._starts import GridStarts
from ._sweep import DoaResult, Tolerance, sweep

__all__ = ["MAX_REFINED_POINTS", "refined_lattice", "refine_grid"]

_REFINE_CHUNK = 2048
"""The chunk of every sweep of a refinement (padded; the queue makes the padding cheap)."""

MAX_REFINED_POINTS = 20_000_000
"""The largest refined lattice :func:`refine_grid` accepts (its arrays, not its rollouts)."""


def _cells(a: np.ndarray):
    """The corner views of the cells of lattice ``a``: one (m_i − 1, ...) view per corner offset."""
    for offset in itertools.product((0, 1), repeat=a.ndim):
        yield a[tuple(slice(o, o + m - 1) for o, m in zip(offset, a.shape))]


def _child_views(b: np.ndarray, m: tuple[int, ...]):
    """For a lattice b of 2m − 1 points per axis: views (m − 1, ...) of the cells' 3^d child points."""
    for offset in itertools.product((0, 1, 2), repeat=b.ndim):
        yield b[tuple(slice(o, o + 2 * (mi - 1), 2) for o, mi in zip(offset, m))]


def _dilate(mask: np.ndarray, margin: int) -> np.ndarray:
    """``mask`` grown by ``margin`` cells along every axis (and diagonally)."""
    out = mask.copy()
    for _ in range(margin):
        grown = out.copy()
        for axis in range(out.ndim):
            lo = [slice(None)] * out.ndim
            hi = [slice(None)] * out.ndim
            lo[axis], hi[axis] = slice(None, -1), slice(1, None)
            grown[tuple(lo)] |= out[tuple(hi)]
            grown[tuple(hi)] |= out[tuple(lo)]
        out = grown
    return out


def refined_lattice(starts: GridStarts, levels: int) -> GridStarts:
    """``starts.refined(levels)``, refused (a :class:`ParameterError`) beyond :data:`MAX_REFINED_POINTS`."""
    fine = starts.refined(levels)
    if fine.size > MAX_REFINED_POINTS:
        raise ParameterError(
            f"{levels} refinement levels make a lattice of {fine.size:,} points "
            f"(more than {MAX_REFINED_POINTS:,}); use fewer levels or a coarser grid"
        )
    return fine


def refine_grid(
    system: System,
    experiment: Experiment,
    starts: GridStarts,
    levels: int,
    duration: float,
    tolerance: Tolerance = Tolerance(),
    mode: Loop | str = Loop.SAMPLED,
    dtype=None,
    chunk_size: int = 16384,
    certify: Certify | None = Certify(),
    margin: int = 1,
    progress: Callable[[str], None] | None = None,
) -> tuple[DoaResult, dict]:
    """Sweep ``starts`` and refine its boundary ``levels`` times (see the module docstring).

    **Returns:** (result on ``starts.refined(levels)``'s points, with ``evaluated`` and
    ``uncertain``; info: {"levels", "shape", "evaluated", "full_grid", "cost_fraction",
    "evaluated_per_level", "flips"}). ``progress(line)`` gets a line per level.
    """
    fine = refined_lattice(starts, levels)
    full_shape = fine.shape
    points = fine.points(experiment)
    n = points.shape[0]
    shape = tuple(k for k in full_shape if k > 1) or (1,)  # the refined axes only (same flat order)
    flat = np.arange(n).reshape(shape)
    verdict = np.full(shape, -1, np.int8)
    settle = np.full(shape, np.nan)
    uncertain = np.zeros(shape, bool)
    evaluated = np.zeros(shape, bool)
    finite = np.ones(n, bool)
    final_error = np.full((n, 4), np.nan)
    decided = np.full(n, np.nan)
    seconds, simulated_runs = 0.0, []
    flips: dict[str, int] = {}
    per_level: list[int] = []
    t_start = time.perf_counter()
    chunk = min(chunk_size, _REFINE_CHUNK)  # one shape for every level: one compilation per program

    def run(idx: np.ndarray, lattice: tuple[slice, ...]) -> None:
        nonlocal seconds
        per_level.append(int(idx.size))
        if idx.size == 0:
            return
        res = sweep(system, experiment, points[idx], duration, tolerance, mode, chunk, dtype, fixed_chunk=True)
        seconds += res.seconds
        simulated_runs.append((idx.size, res.simulated))
        verdict.reshape(-1)[idx] = res.converged.astype(np.int8)
        settle.reshape(-1)[idx] = res.settling_time
        evaluated.reshape(-1)[idx] = True
        finite[idx], final_error[idx], decided[idx] = res.finite, res.final_error, res.decided_at
        if certify is not None:
            new = np.zeros(n, bool)
            new[idx] = True
            sub = verdict[lattice]
            candidates = (new.reshape(shape)[lattice] & boundary_mask(sub)).reshape(-1)
            sub_idx = flat[lattice].reshape(-1)
            picked = np.zeros(n, bool)
            picked[sub_idx[candidates]] = True
            unc, fl, secs = uncertain_starts(
                system,
                experiment,
                res._replace(starts=points, converged=verdict.reshape(-1) == 1),
                picked,
                duration,
                tolerance,
                certify,
                mode,
                dtype,
                chunk_size,
            )
            seconds += secs
            uncertain.reshape(-1)[unc] = True
            for k, v in fl.items():
                flips[k] = flips.get(k, 0) + v

    stride = 2**levels
    lattice = tuple(slice(None, None, stride) for _ in shape)
    run(flat[lattice].reshape(-1), lattice)
    if progress is not None:
        progress(f"  refine: level 0, {per_level[-1]} starts on the {verdict[lattice].shape} grid")
    for level in range(1, levels + 1):
        a_v, a_u, a_s = verdict[lattice], uncertain[lattice], settle[lattice]
        m = a_v.shape
        corners = list(_cells(a_v))
        lo, hi = np.minimum.reduce(corners), np.maximum.reduce(corners)
        mixed = _dilate((lo != hi) | np.logical_or.reduce(list(_cells(a_u))), margin)
        mean_settle = sum(_cells(a_s)) / 2 ** len(shape)
        stride //= 2
        lattice = tuple(slice(None, None, stride) for _ in shape)
        b_v, b_s, b_e = verdict[lattice], settle[lattice], evaluated[lattice]
        need = np.zeros(b_v.shape, bool)
        for view in _child_views(need, m):
            view |= mixed
        for v_view, s_view, e_view in zip(_child_views(b_v, m), _child_views(b_s, m), _child_views(b_e, m)):
            fill = ~mixed & ~e_view
            v_view[fill] = lo[fill]
            s_view[fill] = np.where(lo[fill] == 1, mean_settle[fill], np.nan)
        todo = need & ~b_e
        run(flat[lattice][todo], lattice)
        if progress is not None:
            progress(
                f"  refine: level {level}, {int(mixed.sum())} of {mixed.size} cells disagree, {per_level[-1]} new starts"
            )
    n_eval = int(evaluated.sum())
    elapsed = time.perf_counter() - t_start
    result = DoaResult(
        starts=points,
        converged=verdict.reshape(-1) == 1,
        settling_time=settle.reshape(-1),
        finite=finite,
        final_error=final_error,
        decided_at=decided,
        seconds=seconds,
        starts_per_second=n_eval / seconds if seconds > 0 else float("nan"),
        simulated=sum(k * s for k, s in simulated_runs) / max(1, sum(k for k, _ in simulated_runs)),
        uncertain=uncertain.reshape(-1),
        evaluated=evaluated.reshape(-1),
    )
    info = {
        "levels": levels,
        "shape": list(full_shape),
        "evaluated": n_eval,
        "full_grid": n,
        "cost_fraction": n_eval / n,
        "evaluated_per_level": per_level,
        "flips": flips,
        "wall_seconds": elapsed,
    }
    return result, info
