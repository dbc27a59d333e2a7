"""Honest verdicts: which starts are uncertain, and the confidence interval of a fraction.

A verdict near the boundary of the domain of attraction is fragile: the encoders' quantisation
makes the boundary ragged at the scale of one count, and a change of integrator or step moves it
by as much. A start is **uncertain** when its verdict changes under a tiny perturbation
(:class:`Certify`): its angles shifted by one encoder count, or the plant integrated by another
integrator at the same sub-steps (ETDRK4, or the midpoint step where the sweep runs ETDRK4; in
continuous time, the same integrator at twice the sub-steps). On a grid only the starts that have a
neighbour with the other verdict (:func:`boundary_mask`) can be uncertain at the grid's
resolution, and only they are re-run; random starts have no neighbours, and all are re-run.

The converged fraction of N starts is a binomial proportion; :func:`wilson_interval` is its
95 % Wilson score interval (Wilson, J. Am. Stat. Assoc. 22, 1927), which stays inside [0, 1] and
is sound for fractions near 0 or 1, where the normal approximation is not.
"""

from __future__ import annotations

import math
from collections.abc import Callable
from dataclasses import dataclass

import numpy as np

from idapbc_jax import Experiment, Loop, ParameterError, System
from idapbc_jax.integrate import ETDRK4, Midpoint
from idapbc_jax.twin import check_mode

from ._starts import START_NAMES
from ._sweep import DoaResult, Tolerance, sweep

__all__ = ["wilson_interval", "Certify", "boundary_mask", "perturbations", "uncertain_starts"]


def wilson_interval(k: int, n: int, z: float = 1.959963984540054) -> tuple[float, float]:
    """The Wilson score interval of a proportion k/n (95 % for the default z):

    (p̂ + z²/2n ± z √(p̂(1 − p̂)/n + z²/4n²)) / (1 + z²/n),   p̂ = k/n.
    """
    if n <= 0 or not 0 <= k <= n:
        raise ParameterError(f"need 0 <= k <= n and n > 0, got k={k}, n={n}")
    p = k / n
    denom = 1.0 + z * z / n
    centre = (p + z * z / (2 * n)) / denom
    half = z * math.sqrt(p * (1 - p) / n + z * z / (4 * n * n)) / denom
    return max(0.0, centre - half), min(1.0, centre + half)


@dataclass(frozen=True)
class Certify:
    """The perturbations under which a verdict must hold for the start to count as certain.

    counts: shift both start angles by this many encoder counts (of the experiment's encoders;
    1e-4 rad where an encoder is ideal), 0 to skip; other_integrator: re-run with ETDRK4 at the
    same sub-steps (the midpoint step where the sweep runs ETDRK4).
    """

    counts: int = 1
    other_integrator: bool = True

    def __post_init__(self) -> None:
        if not isinstance(self.counts, int) or self.counts < 0:
            raise ParameterError(f"Certify.counts must be a whole number >= 0, got {self.counts!r}")
        if self.counts == 0 and not self.other_integrator:
            raise ParameterError("Certify needs at least one perturbation")


def perturbations(
    experiment: Experiment, certify: Certify, mode: Loop | str = Loop.SAMPLED
) -> list[tuple[str, Experiment, np.ndarray]]:
    """[(label, experiment, shift (5,) added to every start)] of ``certify``.

    In continuous mode the cheap steps hold the torque over each step (first order) and are no
    peer of ETDRK4 there, so the integrator's perturbation is the same integrator at twice the
    sub-steps."""
    out = []
    if certify.counts:
        step = [1e-4 if c is None else 2 * math.pi / c for c in (experiment.counts_arm, experiment.counts_pendulum)]
        shift = np.zeros(len(START_NAMES))
        shift[:2] = np.array(step) * certify.counts
        out.append((f"angles + {certify.counts} count(s)", experiment, shift))
    if certify.other_integrator and check_mode(mode) is Loop.CONTINUOUS:
        finer = experiment.replace(substeps=2 * experiment.substeps)
        out.append((f"{finer.substeps} sub-steps", finer, np.zeros(len(START_NAMES))))
    elif certify.other_integrator:
        other = Midpoint() if isinstance(experiment.integrator, ETDRK4) else ETDRK4()
        out.append((f"{other} integrator", experiment.replace(integrator=other), np.zeros(len(START_NAMES))))
    return out


def boundary_mask(verdict: np.ndarray) -> np.ndarray:
    """True where a grid point (array of any dimension) has a neighbour along an axis with another verdict."""
    v = np.asarray(verdict)
    out = np.zeros(v.shape, bool)
    for axis in range(v.ndim):
        if v.shape[axis] < 2:
            continue
        lo = [slice(None)] * v.ndim
        hi = [slice(None)] * v.ndim
        lo[axis], hi[axis] = slice(None, -1), slice(1, None)
        diff = v[tuple(lo)] != v[tuple(hi)]
        out[tuple(lo)] |= diff
        out[tuple(hi)] |= diff
    return out


def uncertain_starts(
    system: System,
    experiment: Experiment,
    result: DoaResult,
    candidates: np.ndarray,
    duration: float,
    tolerance: Tolerance,
    certify: Certify = Certify(),
    mode: Loop | str = Loop.SAMPLED,
    dtype=None,
    chunk_size: int = 16384,
    progress: Callable[[int, int, float, float], None] | None = None,
    fixed_chunk: bool = False,
) -> tuple[np.ndarray, dict[str, int], float]:
    """Which of ``result``'s starts are uncertain, re-running those flagged in ``candidates`` (N,).

    ``fixed_chunk``: see :func:`sweep` (the refinement's repeated calls share their programs).

    **Returns:** (uncertain (N,) bool, {perturbation: how many verdicts it flipped}, seconds).
    """
    idx = np.flatnonzero(candidates)
    uncertain = np.zeros(result.converged.shape, bool)
    flips: dict[str, int] = {}
    seconds = 0.0
    if idx.size == 0:
        return uncertain, {label: 0 for label, _, _ in perturbations(experiment, certify, mode)}, seconds
    base = result.starts[idx]
    for label, exp, shift in perturbations(experiment, certify, mode):
        res = sweep(
            system, exp, base + shift, duration, tolerance, mode, chunk_size, dtype, progress, fixed_chunk=fixed_chunk
        )
        seconds += res.seconds
        flipped = res.converged != result.converged[idx]
        flips[label] = int(flipped.sum())
        uncertain[idx[flipped]] = True
    return uncertain, flips, seconds
