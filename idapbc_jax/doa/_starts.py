"""Where rollouts start: one description for the domain of attraction and for tuning.

A start is s = (q1, q2, q̇1, q̇2, z) [rad, rad, rad/s, rad/s, rad] with the observer at ẑ = 0.
A set of starts varies some components over ranges, on a tensor grid (:class:`GridStarts`) or
drawn uniformly at random (:class:`RandomStarts`); the other components sit at ``fixed`` values
or at the equilibrium (qd1, π, 0, 0, 0). With ``relative=True`` the ranges and fixed values are
deviations from the equilibrium (q1 − qd1, q2 − π, ...), else absolute values. Everything is in
SI units; the command line converts.
"""

from __future__ import annotations

import math
from collections.abc import Mapping
from dataclasses import dataclass, field

import jax
import jax.numpy as jnp
import numpy as np
from jax import Array

from idapbc_jax import Experiment, ParameterError, System, momenta

__all__ = ["START_NAMES", "equilibrium_start", "GridStarts", "RandomStarts", "initial_states"]

START_NAMES = ("q1", "q2", "dq1", "dq2", "z")
"""The components of a start, in order: q1, q2 [rad], q̇1, q̇2 [rad/s], z [rad]."""


def equilibrium_start(experiment: Experiment) -> dict[str, float]:
    """The equilibrium as a start: q1 = qd1, q2 = π, at rest, z = 0."""
    return {"q1": float(experiment.qd1), "q2": math.pi, "dq1": 0.0, "dq2": 0.0, "z": 0.0}


def _check_name(name: str) -> None:
    if name not in START_NAMES:
        raise ParameterError(f"unknown start component {name!r}; choose from {', '.join(START_NAMES)}")


def _checked_ranges(ranges: Mapping[str, tuple], n_fields: int) -> dict[str, tuple]:
    if not ranges:
        raise ParameterError("give at least one start component to vary")
    out = {}
    for name, r in ranges.items():
        _check_name(name)
        if len(r) != n_fields:
            raise ParameterError(f"range of {name} needs {n_fields} values, got {len(r)}")
        lo, hi = float(r[0]), float(r[1])
        if not (math.isfinite(lo) and math.isfinite(hi)) or lo > hi:
            raise ParameterError(f"range of {name} must be finite with lo <= hi, got ({lo}, {hi})")
        if n_fields == 3 and (int(r[2]) != r[2] or int(r[2]) < 1):
            raise ParameterError(f"grid of {name} needs a positive whole number of points, got {r[2]!r}")
        out[name] = (lo, hi, int(r[2])) if n_fields == 3 else (lo, hi)
    return out


def _checked_fixed(fixed: Mapping[str, float], varied) -> dict[str, float]:
    out = {}
    for name, value in fixed.items():
        _check_name(name)
        if name in varied:
            raise ParameterError(f"start component {name} is both varied and fixed")
        if not math.isfinite(float(value)):
            raise ParameterError(f"start component {name} must be finite, got {value!r}")
        out[name] = float(value)
    return out


@dataclass(frozen=True, eq=False)
class _Starts:
    ranges: Mapping[str, tuple]
    fixed: Mapping[str, float] = field(default_factory=dict)
    relative: bool = False

    @property
    def varied(self) -> tuple[str, ...]:
        """The varied components, in the order of ``ranges``."""
        return tuple(self.ranges)

    def _offset(self, experiment: Experiment) -> dict[str, float]:
        eq = equilibrium_start(experiment)
        return eq if self.relative else dict.fromkeys(START_NAMES, 0.0)

    def _base(self, experiment: Experiment, n: int) -> np.ndarray:
        values = equilibrium_start(experiment)
        offset = self._offset(experiment)
        values.update({k: offset[k] + v for k, v in self.fixed.items()})
        return np.tile(np.array([values[k] for k in START_NAMES]), (n, 1))

    def describe(self) -> dict:
        """The description as plain values (for result files)."""
        return {
            "kind": type(self).__name__,
            "ranges": {k: list(v) for k, v in self.ranges.items()},
            "fixed": dict(self.fixed),
            "relative": self.relative,
        }


@dataclass(frozen=True, eq=False)
class GridStarts(_Starts):
    """A tensor grid: ``ranges`` = {name: (lo, hi, n)}, row-major (the last name varies fastest)."""

    def __post_init__(self) -> None:
        object.__setattr__(self, "ranges", _checked_ranges(self.ranges, 3))
        object.__setattr__(self, "fixed", _checked_fixed(self.fixed, self.ranges))

    @property
    def shape(self) -> tuple[int, ...]:
        return tuple(r[2] for r in self.ranges.values())

    @property
    def size(self) -> int:
        return math.prod(self.shape)

    def refined(self, levels: int) -> GridStarts:
        """The grid with every interval split in 2^levels: (n − 1)·2^levels + 1 points per varied axis."""
        if not isinstance(levels, int) or levels < 0:
            raise ParameterError(f"refinement levels must be a whole number >= 0, got {levels!r}")
        ranges = {k: (lo, hi, (n - 1) * 2**levels + 1) for k, (lo, hi, n) in self.ranges.items()}
        return GridStarts(ranges, fixed=dict(self.fixed), relative=self.relative)

    def axes(self, experiment: Experiment) -> dict[str, np.ndarray]:
        """{name: (n,) absolute values along that axis}."""
        offset = self._offset(experiment)
        return {k: offset[k] + np.linspace(lo, hi, n) for k, (lo, hi, n) in self.ranges.items()}

    def points(self, experiment: Experiment) -> np.ndarray:
        """The starts, shape (∏n, 5), absolute."""
        mesh = np.meshgrid(*self.axes(experiment).values(), indexing="ij")
        starts = self._base(experiment, mesh[0].size)
        for name, values in zip(self.ranges, mesh):
            starts[:, START_NAMES.index(name)] = values.reshape(-1)
        return starts


@dataclass(frozen=True, eq=False)
class RandomStarts(_Starts):
    """``n`` starts drawn uniformly from the box ``ranges`` = {name: (lo, hi)} with ``seed``."""

    n: int = 1
    seed: int = 0

    def __post_init__(self) -> None:
        object.__setattr__(self, "ranges", _checked_ranges(self.ranges, 2))
        object.__setattr__(self, "fixed", _checked_fixed(self.fixed, self.ranges))
        if int(self.n) != self.n or self.n < 1:
            raise ParameterError(f"the number of starts must be a positive whole number, got {self.n!r}")

    @property
    def size(self) -> int:
        return int(self.n)

    def points(self, experiment: Experiment) -> np.ndarray:
        """The starts, shape (n, 5), absolute; the same seed gives the same starts."""
        rng = np.random.default_rng(self.seed)
        offset = self._offset(experiment)
        starts = self._base(experiment, self.size)
        for name, (lo, hi) in self.ranges.items():
            starts[:, START_NAMES.index(name)] = offset[name] + rng.uniform(lo, hi, self.size)
        return starts

    def describe(self) -> dict:
        return {**super().describe(), "n": self.size, "seed": self.seed}


def initial_states(system: System, starts: np.ndarray | Array) -> Array:
    """Closed-loop states x0 = (q1, q2, p1, p2, z, ẑ = 0), shape (N, 6), from starts (N, 5).

    p = M(q) q̇ (eq. 5); in the starts' dtype.
    """
    s = jnp.asarray(starts)
    p = jax.vmap(lambda r: momenta(system.rig, r[:2], r[2:4]))(s)
    return jnp.concatenate([s[:, :2], p, s[:, 4:5], jnp.zeros_like(s[:, :1])], axis=1)
