"""The bristle-state observer of the compensation (eq. 31) and its sampling.

    dẑ/dt = q̇1 − [Md⁻¹p]_1 − (σ0/fc)|q̇1| ẑ

Over one sample of length Ts with q̇1 and [Md⁻¹p]_1 held, the equation is
linear in ẑ with rate λ = (σ0/fc)|q̇1| and has the exact solution

    ẑ⁺ = e^{−λTs} ẑ + Ts φ1(−λTs) (q̇1 − [Md⁻¹p]_1),   φ1(x) = (eˣ − 1)/x.

Forward Euler, ẑ⁺ = ẑ + Ts(q̇1 − [Md⁻¹p]_1 − λẑ), is unstable once λTs > 2,
i.e. |q̇1| > 2fc/(σ0Ts) ≈ 0.22 rad/s on the rig (SPEC).
"""

from __future__ import annotations

import dataclasses
from typing import ClassVar

import jax.numpy as jnp
from jax import Array

from ._dahl import dahl_decay_rate
from ._params import Dahl

__all__ = [
    "phi1",
    "observer_rate",
    "observer_step_exact",
    "observer_step_euler",
    "ObserverStep",
    "ExactObserver",
    "EulerObserver",
]


def phi1(x: Array) -> Array:
    """φ1(x) = (eˣ − 1)/x, with φ1(0) = 1, accurate and differentiable near 0."""
    small = jnp.abs(x) < 1e-3
    xs = jnp.where(small, 1.0, x)
    series = 1.0 + x / 2.0 + x**2 / 6.0 + x**3 / 24.0
    return jnp.where(small, series, jnp.expm1(xs) / xs)


def observer_rate(friction: Dahl, zhat: Array, dq1: Array, y: Array) -> Array:
    """dẑ/dt = q̇1 − y − (σ0/fc)|q̇1| ẑ (eq. 31), y = [Md⁻¹p]_1 the passive output."""
    return dq1 - y - dahl_decay_rate(friction, dq1) * zhat


def observer_step_exact(friction: Dahl, zhat: Array, dq1: Array, y: Array, ts: float) -> Array:
    """ẑ after one sample, exact for held inputs (see module docstring)."""
    x = -dahl_decay_rate(friction, dq1) * ts
    return jnp.exp(x) * zhat + ts * phi1(x) * (dq1 - y)


def observer_step_euler(friction: Dahl, zhat: Array, dq1: Array, y: Array, ts: float) -> Array:
    """ẑ after one sample by forward Euler (diverges on this rig; kept to show why)."""
    return zhat + ts * observer_rate(friction, zhat, dq1, y)


@dataclasses.dataclass(frozen=True)
class ObserverStep:
    """The sampled controller's update of its observer ẑ over one sample: the value of
    ``Experiment.observer`` (named ``name`` in configuration files and provenance).

    ``step(friction, zhat, dq1, y, ts)``: ẑ after one sample of ts [s] with the velocity
    estimate dq1 [rad/s] and the passive output y held (eq. 31).
    """

    name: ClassVar[str] = ""

    def step(self, friction: Dahl, zhat: Array, dq1: Array, y: Array, ts) -> Array:
        raise NotImplementedError

    def __str__(self) -> str:
        return self.name


@dataclasses.dataclass(frozen=True)
class ExactObserver(ObserverStep):
    """The exact update for held inputs (:func:`observer_step_exact`): the default."""

    name: ClassVar[str] = "exact"

    def step(self, friction: Dahl, zhat: Array, dq1: Array, y: Array, ts) -> Array:
        return observer_step_exact(friction, zhat, dq1, y, ts)


@dataclasses.dataclass(frozen=True)
class EulerObserver(ObserverStep):
    """Forward Euler (:func:`observer_step_euler`; diverges on the paper's rig, kept to show why)."""

    name: ClassVar[str] = "euler"

    def step(self, friction: Dahl, zhat: Array, dq1: Array, y: Array, ts) -> Array:
        return observer_step_euler(friction, zhat, dq1, y, ts)
