"""The models that are fitted, as small pytrees: parameters, initial state, window simulation.

(a) :class:`JointModel`, one actuated joint with Dahl friction (rotary: rad, N m, kg m²;
    prismatic: m, N, kg)::

        J q̈ = u − f − offset,   f = σ0 z + fv q̇,   ż = q̇ − (σ0/fc)|q̇| z     (eqs. 2-3)

    state (q, q̇, z);
(b) :class:`FurutaModel`, the full Furuta plant of the core (eq. 5), driven by u − offset, with J
    the arm's own inertia I1 of Table I; state (q1, q2, p1, p2, z).

The friction is the core's :class:`idapbc_jax.Dahl` with its :func:`~idapbc_jax.dahl_force` and
:func:`~idapbc_jax.dahl_rate`. Both models are integrated sample by sample with the input held
(ZOH) by the core's exponential integrator (the Dahl decay and its coupling into the momentum
integrated exactly).
"""

from __future__ import annotations

from dataclasses import dataclass, field, fields, replace
from typing import Any, ClassVar

import jax
import jax.numpy as jnp
from jax import Array

from idapbc_jax import Dahl, Experiment, Rig, System, dahl_force, dahl_rate, momenta, velocities
from idapbc_jax.dynamics import dahl_decay_rate
from idapbc_jax.integrate import etdrk4_step
from idapbc_jax.twin import plant_sample_step

from ._logs import Log
from ._noise import MeasurementNoise
from ._start import initial_guess

__all__ = ["PARAMETERS", "POSITIVE", "Model", "JointModel", "FurutaModel", "MODELS"]

PARAMETERS = ("sigma0", "fc", "fv", "inertia", "offset")
"""The parameters a fit can free: σ0, fc, fv, the inertia J and the input offset."""
POSITIVE = ("sigma0", "fc", "fv", "inertia")
"""The parameters that must stay positive (fitted as logarithms)."""


def _pytree(cls):
    """Register a frozen dataclass as a pytree whose children are its fields."""
    names = tuple(f.name for f in fields(cls))

    def flatten(m):
        return tuple(getattr(m, k) for k in names), None

    def unflatten(_, children):
        obj = object.__new__(cls)
        for k, v in zip(names, children):
            object.__setattr__(obj, k, v)
        return obj

    jax.tree_util.register_pytree_node(cls, flatten, unflatten)
    return cls


@dataclass(frozen=True)
class Model:
    """The fitted parameters (leaves) of a model; subclasses add the dynamics."""

    name: ClassVar[str]
    n_joints: ClassVar[int]
    open_loop_stable: ClassVar[bool] = True
    """Whether a simulation of a whole log, open loop, stays near it (False: fit on windows only)."""
    sigma0: Any = Dahl().sigma0
    fc: Any = Dahl().fc
    fv: Any = Dahl().fv
    inertia: Any = Rig().I1
    offset: Any = 0.0

    @property
    def friction(self) -> Dahl:
        return Dahl(sigma0=self.sigma0, fc=self.fc, fv=self.fv)

    def parameters(self) -> dict[str, Any]:
        """{name: value} of :data:`PARAMETERS`."""
        return {k: getattr(self, k) for k in PARAMETERS}

    def with_parameters(self, **values) -> Model:
        """A copy with some parameters replaced (traced values allowed)."""
        return replace(self, **values)

    def start_values(self, log: Log) -> dict[str, float]:
        """Starting values of every parameter for a fit on ``log``: the model's own values."""
        return {k: float(v) for k, v in self.parameters().items()}

    def start_info(self, log: Log, noise: MeasurementNoise | None = None) -> dict[str, Any]:
        """{"values": :meth:`start_values`, "sigma0_from": how σ0 was found}."""
        return {"values": self.start_values(log), "sigma0_from": "model"}

    def initial_state(self, q0: Array, v0: Array, z0: Array) -> Array:
        """Model state from positions q0, velocities v0 (each (n_joints,)) and the bristle z0."""
        raise NotImplementedError

    def sample_step(self, x: Array, u: Array, dt: float, substeps: int) -> Array:
        """The state after one sample dt [s] of held input u, in ``substeps`` steps."""
        raise NotImplementedError

    def velocity_and_bristle(self, x: Array) -> tuple[Array, Array]:
        """(actuated-joint velocity, bristle state z) of a state x (..., n_state)."""
        raise NotImplementedError

    def simulate_window(self, x0: Array, u: Array, dt: float, substeps: int) -> tuple[Array, Array]:
        """Positions (W, n_joints) at the W samples after x0 under the inputs u (W,), and the states."""

        def step(x, uk):
            x_new = self.sample_step(x, uk, dt, substeps)
            return x_new, x_new

        _, xs = jax.lax.scan(step, x0, u)
        return xs[:, : self.n_joints], xs

    def friction_force(self, x: Array) -> Array:
        """f = σ0 z + fv q̇ along states x (..., n_state) [N m or N] (eq. 3)."""
        v, z = self.velocity_and_bristle(x)
        return dahl_force(self.friction, z, v)


@_pytree
@dataclass(frozen=True)
class JointModel(Model):
    """One actuated joint with Dahl friction; state (q, q̇, z)."""

    name: ClassVar[str] = "joint"
    n_joints: ClassVar[int] = 1

    def start_values(self, log: Log) -> dict[str, float]:
        """IDIM-LS and the presliding from the log (:func:`initial_guess`)."""
        return initial_guess(log).values

    def start_info(self, log: Log, noise: MeasurementNoise | None = None) -> dict[str, Any]:
        s = initial_guess(log, noise)
        return {
            "values": s.values,
            "sigma0_from": s.sigma0_from,
            "presliding_runs": s.presliding_runs,
            "derivative_half_width": s.half_width,
        }

    def _rate(self, x: Array, u: Array) -> Array:
        v, z = x[1], x[2]
        acc = (u - dahl_force(self.friction, z, v) - self.offset) / self.inertia
        return jnp.stack([v, acc, dahl_rate(self.friction, z, v)])

    def initial_state(self, q0: Array, v0: Array, z0: Array) -> Array:
        return jnp.stack([q0[0], v0[0], z0])

    def sample_step(self, x: Array, u: Array, dt: float, substeps: int) -> Array:
        h = dt / substeps
        coupling = ((1, 2, -self.sigma0 / self.inertia),)

        def sub(xx, _):
            decay = ((2, dahl_decay_rate(self.friction, xx[1])),)
            # the stages written out: 3.5x faster forward, 4x faster Jacobians, 1.8x faster
            # gradients than the stages' scan on the EMPS windows (measured, BENCHMARKS.md)
            return etdrk4_step(lambda v: self._rate(v, u), xx, decay, h, coupling, unroll=True), None

        x_new, _ = jax.lax.scan(sub, x, None, length=substeps)
        return x_new

    def velocity_and_bristle(self, x: Array) -> tuple[Array, Array]:
        return x[..., 1], x[..., 2]


@_pytree
@dataclass(frozen=True)
class FurutaModel(Model):
    """The Furuta plant of the core with the arm's inertia I1 = ``inertia``; state (q1, q2, p1, p2, z)."""

    name: ClassVar[str] = "furuta"
    n_joints: ClassVar[int] = 2
    open_loop_stable: ClassVar[bool] = False
    rig: Rig = field(default_factory=Rig)

    @property
    def system(self) -> System:
        return System(rig=self.rig.replace(I1=self.inertia), friction=self.friction)

    def initial_state(self, q0: Array, v0: Array, z0: Array) -> Array:
        return jnp.concatenate([q0, momenta(self.system.rig, q0, v0), z0[None]])

    def sample_step(self, x: Array, u: Array, dt: float, substeps: int) -> Array:
        experiment = Experiment(sample_period=dt, substeps=substeps)
        return plant_sample_step(self.system, experiment, x, u - self.offset, unroll=True)

    def velocity_and_bristle(self, x: Array) -> tuple[Array, Array]:
        rig = self.system.rig
        flat = x.reshape(-1, x.shape[-1])
        v = jax.vmap(lambda y: velocities(rig, y[:2], y[2:4])[0])(flat)
        return v.reshape(x.shape[:-1]), x[..., 4]


MODELS: dict[str, type[Model]] = {m.name: m for m in (JointModel, FurutaModel)}
"""The models by name (the command line's ``--model``)."""
