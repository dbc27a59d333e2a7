"""The models that are fitted, as small pytrees: parameters, initial state, window simulation.

(a) :class:`JointModel`, one actuated joint with Dahl friction (rotary: rad, N m, kg m²;
    prismatic: m, N, kg)::

        J q̈ = u − f − offset,   f = σ0 z + fv q̇,   ż = q̇ − (σ0/fc)|q̇| z     (eqs. 2-3)

    state (q, q̇, z);
(b) :class:`LuGreJointModel`, the same joint with LuGre friction (Canudas de Wit, Olsson, Åström
    and Lischinsky, IEEE TAC 40(3), 1995): a Stribeck curve g(q̇) = fc + (fs − fc) exp(−(q̇/vs)²)
    in place of the Coulomb level, and a bristle damping σ1::

        ż = q̇ − (σ0/g(q̇))|q̇| z,   f = σ0 z + σ1 ż + fv q̇

    (the paper's σ2 is ``fv`` here, so that the Dahl and LuGre results share their names);
    with σ1 = 0 and fs = fc it is the Dahl model;
(c) :class:`FurutaModel`, the full Furuta plant of the core (eq. 5), driven by u − offset, with J
    the arm's own inertia I1 of Table I; state (q1, q2, p1, p2, z).

The friction is the core's :class:`idapbc_jax.Dahl` with its :func:`~idapbc_jax.dahl_force` and
:func:`~idapbc_jax.dahl_rate` (LuGre: the Dahl equations with the level g(q̇) for fc, plus σ1 ż).
``asymmetric=True`` (both joint models) gives the Coulomb level its own value for negative
velocities, ``fc_neg`` (fc+ = ``fc``, fc− = ``fc_neg``): the bristle then saturates at fc/σ0 one
way and fc_neg/σ0 the other. In sliding alone, fc, fc_neg and a constant ``offset`` are
confounded (two levels, three unknowns): fit the offset beside them only from a log with
presliding, and read its standard error. Both models are integrated sample by sample with the input held
(ZOH) by the core's exponential integrator (the Dahl decay and its coupling into the momentum
integrated exactly).
"""

from __future__ import annotations

import math
from dataclasses import dataclass, field, fields, replace
from typing import Any, ClassVar

import jax
import jax.numpy as jnp
from jax import Array

from idapbc_jax import Dahl, Experiment, Motor, ParameterError, Rig, System, dahl_force, dahl_rate, momenta, velocities
from idapbc_jax.dynamics import dahl_decay_rate
from idapbc_jax.integrate import etdrk4_step
from idapbc_jax.twin import plant_sample_step

from ._logs import Log
from ._noise import MeasurementNoise
from ._start import initial_guess

__all__ = [
    "PARAMETERS",
    "LUGRE_PARAMETERS",
    "ASYMMETRIC_PARAMETERS",
    "PENDULUM_PARAMETERS",
    "RIG_PARAMETERS",
    "ALL_PARAMETERS",
    "POSITIVE",
    "NONNEGATIVE",
    "check_start_value",
    "UNITS",
    "UNITS_ROTARY",
    "UNITS_PRISMATIC",
    "Model",
    "JointModel",
    "LuGreJointModel",
    "FurutaModel",
    "MODELS",
    "FRICTION_MODELS",
    "JOINT_KINDS",
    "joint_model",
]

PARAMETERS = ("sigma0", "fc", "fv", "inertia", "offset")
"""The parameters a fit of the Dahl models can free: σ0, fc, fv, the inertia J and the input offset."""
LUGRE_PARAMETERS = ("sigma1", "fs", "vs")
"""What LuGre adds: the bristle damping σ1, the static level fs and the Stribeck velocity vs."""
ASYMMETRIC_PARAMETERS = ("fc_neg",)
"""What an asymmetric Coulomb level adds: fc− (``fc`` is then fc+)."""
PENDULUM_PARAMETERS = ("b2",)
"""What the Furuta model adds: the pendulum joint's viscous friction b2 (:class:`idapbc_jax.Rig`)."""
RIG_PARAMETERS = ("I2", "lc2", "l1")
"""The rest of the Furuta rig the model can fit beside the arm's inertia I1 (``inertia``): the
pendulum's inertia I2 [kg m²] and centre of mass lc2 [m], the arm's length l1 [m] (the masses
stay the config's). With I1 they set a1..a4 (eq. 28): a2 = I2 + m2 lc2², a3 = m2 l1 lc2,
a4 = m2 g lc2, and a1 = I1 + m1 lc1² + m2 l1²; the four a's are all the dynamics sees, so these four
are the physical parameters that give any a1..a4 (l1 and lc2 fix a3/a4 = l1/g: free l1 to fit a3
apart)."""
ALL_PARAMETERS = PARAMETERS + LUGRE_PARAMETERS + ASYMMETRIC_PARAMETERS + PENDULUM_PARAMETERS + RIG_PARAMETERS
"""Every parameter name any model has (the command line's ``--fit`` and ``--set``)."""
POSITIVE = ("sigma0", "fc", "fv", "inertia", "sigma1", "fs", "vs", "fc_neg", *RIG_PARAMETERS)
"""The parameters that must stay positive (fitted as logarithms)."""
NONNEGATIVE = ("b2",)
"""The parameters that may be 0 but not below (fitted linearly, from 0 too)."""


def check_start_value(name: str, value: float) -> None:
    """Raise ``ParameterError`` when ``value`` cannot start or fix the parameter ``name``
    (:data:`POSITIVE` ones > 0, :data:`NONNEGATIVE` ones >= 0)."""
    if name in POSITIVE and not value > 0:
        raise ParameterError(f"{name} must be > 0, got {value}")
    if name in NONNEGATIVE and not value >= 0:
        raise ParameterError(f"{name} (the pendulum joint's viscous friction) must be >= 0, got {value}")


UNITS = {
    "sigma0": "N m/rad or N/m",
    "fc": "N m or N",
    "fv": "N m s/rad or N s/m",
    "inertia": "kg m^2 or kg",
    "offset": "N m or N",
    "sigma1": "N m s/rad or N s/m",
    "fs": "N m or N",
    "vs": "rad/s or m/s",
    "fc_neg": "N m or N",
    "b2": "N m s/rad",
    "I2": "kg m^2",
    "lc2": "m",
    "l1": "m",
}
"""The unit of each parameter, rotary or prismatic (a joint model, which does not know which)."""
UNITS_ROTARY = {
    "sigma0": "N m/rad",
    "fc": "N m",
    "fv": "N m s/rad",
    "inertia": "kg m^2",
    "offset": "N m",
    "sigma1": "N m s/rad",
    "fs": "N m",
    "vs": "rad/s",
    "fc_neg": "N m",
    "b2": "N m s/rad",
    "I2": "kg m^2",
    "lc2": "m",
    "l1": "m",
}
"""The unit of each parameter of a rotary joint (the Furuta plant's arm)."""
UNITS_PRISMATIC = {
    "sigma0": "N/m",
    "fc": "N",
    "fv": "N s/m",
    "inertia": "kg",
    "offset": "N",
    "sigma1": "N s/m",
    "fs": "N",
    "vs": "m/s",
    "fc_neg": "N",
}
"""The unit of each parameter of a prismatic joint."""
JOINT_KINDS = ("rotary", "prismatic", "rotary or prismatic")
"""The kinds of actuated joint a model can have; the last where it is not known."""
_QUANTITY_UNITS = {
    "rotary": {"position": "rad", "velocity": "rad/s", "force": "N m", **UNITS_ROTARY},
    "prismatic": {"position": "m", "velocity": "m/s", "force": "N", **UNITS_PRISMATIC},
    "rotary or prismatic": {"position": "rad or m", "velocity": "rad/s or m/s", "force": "N m or N", **UNITS},
}


def _pytree(cls):
    """Register a frozen dataclass as a pytree whose children are its fields; fields with
    ``metadata={"static": True}`` are structure (the pytree's auxiliary data), not leaves."""
    names = tuple(f.name for f in fields(cls) if not f.metadata.get("static"))
    static = tuple(f.name for f in fields(cls) if f.metadata.get("static"))

    def flatten(m):
        return tuple(getattr(m, k) for k in names), tuple(getattr(m, k) for k in static)

    def unflatten(aux, children):
        obj = object.__new__(cls)
        for k, v in zip(names, children):
            object.__setattr__(obj, k, v)
        for k, v in zip(static, aux):
            object.__setattr__(obj, k, v)
        return obj

    jax.tree_util.register_pytree_node(cls, flatten, unflatten)
    return cls


@dataclass(frozen=True)
class Model:
    """The fitted parameters (leaves) of a model; subclasses add the dynamics."""

    name: ClassVar[str]
    n_joints: ClassVar[int]
    friction_model: ClassVar[str] = "dahl"
    """The friction model's name, as ``--friction-model`` and result.json give it: 'dahl' or 'lugre'."""
    friction_name: ClassVar[str] = "Dahl"
    """The friction model in words."""
    stribeck: ClassVar[bool] = False
    """Whether the bristle saturates on a Stribeck curve and is damped by σ1 (LuGre)."""
    open_loop_stable: ClassVar[bool] = True
    """Whether a simulation of a whole log, open loop, stays near it (False: fit on windows only)."""
    tangent_unroll: ClassVar[bool] = True
    """``unroll`` of :meth:`sample_step` in forward-mode products (the fit's Jacobians): chosen
    per model by measurement (BENCHMARKS.md, "Identification on logs it never saw")."""
    joint: ClassVar[str] = "rotary or prismatic"
    """The kind of the actuated joint a model of this class has, which sets the units: 'rotary',
    'prismatic', or 'rotary or prismatic' where the class cannot know (a joint model, unless its
    ``kind`` says: :attr:`joint_kind`)."""
    sigma0: Any = Dahl().sigma0
    fc: Any = Dahl().fc
    fv: Any = Dahl().fv
    inertia: Any = Rig().I1
    offset: Any = 0.0

    @property
    def friction(self) -> Dahl:
        return Dahl(sigma0=self.sigma0, fc=self.fc, fv=self.fv)

    @property
    def asymmetric_coulomb(self) -> bool:
        """Whether the Coulomb level has its own value ``fc_neg`` for negative velocities."""
        return False

    @property
    def symmetric_dahl(self) -> bool:
        """Whether the friction is the core's symmetric Dahl model (that of idapbc's plant and
        controller), so that :attr:`friction` is all of it."""
        return not self.stribeck and not self.asymmetric_coulomb

    @property
    def parameter_names(self) -> tuple[str, ...]:
        """The names of this model's parameters (:data:`PARAMETERS`, and the LuGre and asymmetric ones it has)."""
        return PARAMETERS

    @property
    def friction_label(self) -> str:
        """The friction model in words: 'Dahl', 'LuGre', 'asymmetric Dahl', 'asymmetric LuGre'."""
        return ("asymmetric " if self.asymmetric_coulomb else "") + self.friction_name

    @property
    def joint_kind(self) -> str:
        """This model's actuated joint: one of :data:`JOINT_KINDS`."""
        return self.joint

    @property
    def units(self) -> dict[str, str]:
        """The unit of the position, velocity and force (torque) of the actuated joint, and of each
        of :attr:`parameter_names`, by :attr:`joint_kind` (rotary: rad, rad/s, N m, N m/rad, ...;
        prismatic: m, m/s, N, N/m, ...)."""
        table = _QUANTITY_UNITS[self.joint_kind]
        return {k: table[k] for k in ("position", "velocity", "force", *self.parameter_names)}

    def parameters(self) -> dict[str, Any]:
        """{name: value} of :attr:`parameter_names`."""
        return {k: getattr(self, k) for k in self.parameter_names}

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

    def sample_step(self, x: Array, u: Array, dt: float, substeps: int, unroll: bool = True) -> Array:
        """The state after one sample dt [s] of held input u, in ``substeps`` steps; ``unroll``:
        the ETDRK4 stages written out (faster values and gradients) or in a scan (see
        :attr:`tangent_unroll`)."""
        raise NotImplementedError

    def velocity_and_bristle(self, x: Array) -> tuple[Array, Array]:
        """(actuated-joint velocity, bristle state z) of a state x (..., n_state)."""
        raise NotImplementedError

    def simulate_window(
        self, x0: Array, u: Array, dt: float, substeps: int, unroll: bool = True
    ) -> tuple[Array, Array]:
        """Positions (W, n_joints) at the W samples after x0 under the inputs u (W,), and the states."""

        def step(x, uk):
            x_new = self.sample_step(x, uk, dt, substeps, unroll)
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
    """One actuated joint with Dahl friction; state (q, q̇, z).

    ``asymmetric`` (static): the Coulomb level is ``fc`` for q̇ ≥ 0 and ``fc_neg`` for q̇ < 0.
    ``kind`` (static): 'rotary' (rad, N m), 'prismatic' (m, N), or 'rotary or prismatic' (the
    default: the log's units, which the model does not know); it sets the units of the results
    and figures, not the dynamics.
    """

    name: ClassVar[str] = "joint"
    n_joints: ClassVar[int] = 1
    fc_neg: Any = Dahl().fc
    asymmetric: bool = field(default=False, metadata={"static": True})
    kind: str = field(default="rotary or prismatic", metadata={"static": True})

    def __post_init__(self):
        if self.kind not in JOINT_KINDS:
            raise ParameterError(f"a joint is one of {', '.join(map(repr, JOINT_KINDS))}, got {self.kind!r}")

    @property
    def joint_kind(self) -> str:
        return self.kind

    @property
    def asymmetric_coulomb(self) -> bool:
        return self.asymmetric

    @property
    def parameter_names(self) -> tuple[str, ...]:
        return PARAMETERS + (ASYMMETRIC_PARAMETERS if self.asymmetric else ())

    def start_values(self, log: Log) -> dict[str, float]:
        """IDIM-LS and the presliding from the log (:func:`initial_guess`)."""
        return self.start_info(log)["values"]

    def start_info(self, log: Log, noise: MeasurementNoise | None = None) -> dict[str, Any]:
        s = initial_guess(log, noise, asymmetric=self.asymmetric, stribeck=self.stribeck)
        return {
            "values": {k: v for k, v in s.values.items() if k in self.parameter_names},
            "sigma0_from": s.sigma0_from,
            "presliding_runs": s.presliding_runs,
            "derivative_half_width": s.half_width,
        }

    def coulomb(self, v: Array) -> Array:
        """The Coulomb level at velocity v: fc, or fc_neg where v < 0 for an asymmetric model."""
        return jnp.where(v < 0, self.fc_neg, self.fc) if self.asymmetric else self.fc + 0.0 * v

    def level(self, v: Array) -> Array:
        """The level the bristle saturates at (fc for Dahl; LuGre: its Stribeck curve)."""
        return self.coulomb(v)

    def friction_at(self, v: Array) -> Dahl:
        """The Dahl friction whose Coulomb level is :meth:`level` at v (the bristle equation at v)."""
        return Dahl(sigma0=self.sigma0, fc=self.level(v), fv=self.fv)

    def bristle_damping(self) -> Any:
        """σ1 (0 for Dahl)."""
        return 0.0

    @property
    def _plain_dahl(self) -> bool:
        """Symmetric Dahl: the core's friction as it is (the same arithmetic, bit for bit, as
        before the other models existed, so that earlier fits and their measurements stand)."""
        return self.symmetric_dahl

    def _rate(self, x: Array, u: Array) -> Array:
        v, z = x[1], x[2]
        if self._plain_dahl:
            acc = (u - dahl_force(self.friction, z, v) - self.offset) / self.inertia
            return jnp.stack([v, acc, dahl_rate(self.friction, z, v)])
        fr = self.friction_at(v)
        zdot = dahl_rate(fr, z, v)
        acc = (u - dahl_force(fr, z, v) - self.bristle_damping() * zdot - self.offset) / self.inertia
        return jnp.stack([v, acc, zdot])

    def initial_state(self, q0: Array, v0: Array, z0: Array) -> Array:
        return jnp.stack([q0[0], v0[0], z0])

    def sample_step(self, x: Array, u: Array, dt: float, substeps: int, unroll: bool = True) -> Array:
        h = dt / substeps

        def sub(xx, _):
            if self._plain_dahl:
                decay = ((2, dahl_decay_rate(self.friction, xx[1])),)
                coupling = ((1, 2, -self.sigma0 / self.inertia),)
            else:
                lam = dahl_decay_rate(self.friction_at(xx[1]), xx[1])
                decay = ((2, lam),)
                # z enters the acceleration as −(σ0 − σ1 λ) z / J (σ1 ż = σ1 (q̇ − λ z))
                coupling = ((1, 2, -(self.sigma0 - self.bristle_damping() * lam) / self.inertia),)
            # the stages written out: 3.5x faster forward, 4x faster Jacobians, 1.8x faster
            # gradients than the stages' scan on the EMPS windows (measured, BENCHMARKS.md)
            return etdrk4_step(lambda v: self._rate(v, u), xx, decay, h, coupling, unroll=unroll), None

        x_new, _ = jax.lax.scan(sub, x, None, length=substeps)
        return x_new

    def velocity_and_bristle(self, x: Array) -> tuple[Array, Array]:
        return x[..., 1], x[..., 2]

    def friction_force(self, x: Array) -> Array:
        """f = σ0 z + σ1 ż + fv q̇ along states x (..., 3) [N m or N]."""
        v, z = self.velocity_and_bristle(x)
        if self._plain_dahl:
            return dahl_force(self.friction, z, v)
        fr = self.friction_at(v)
        return dahl_force(fr, z, v) + self.bristle_damping() * dahl_rate(fr, z, v)


@_pytree
@dataclass(frozen=True)
class LuGreJointModel(JointModel):
    """One actuated joint with LuGre friction; state (q, q̇, z). Defaults: the paper's Dahl values,
    fs 10 % above fc, vs 0.05 rad/s and σ1 = 0.1 √(σ0 J)."""

    name: ClassVar[str] = "joint"
    friction_model: ClassVar[str] = "lugre"
    friction_name: ClassVar[str] = "LuGre"
    stribeck: ClassVar[bool] = True
    sigma1: Any = 0.1 * math.sqrt(Dahl().sigma0 * Rig().I1)
    fs: Any = 1.1 * Dahl().fc
    vs: Any = 0.05

    @property
    def parameter_names(self) -> tuple[str, ...]:
        return PARAMETERS + LUGRE_PARAMETERS + (ASYMMETRIC_PARAMETERS if self.asymmetric else ())

    def level(self, v: Array) -> Array:
        """g(q̇) = fc± + (fs − fc±) exp(−(q̇/vs)²), the Stribeck curve."""
        fc = self.coulomb(v)
        return fc + (self.fs - fc) * jnp.exp(-((v / self.vs) ** 2))

    def bristle_damping(self) -> Any:
        return self.sigma1


@_pytree
@dataclass(frozen=True)
class FurutaModel(Model):
    """The Furuta plant of the core with the arm's inertia I1 = ``inertia``, the pendulum
    joint's viscous friction ``b2`` [N m s/rad] (``Rig.b2``, 0 by default), and the rig's ``I2``,
    ``lc2`` and ``l1`` (:data:`RIG_PARAMETERS`; with I1 they give a1..a4 of eq. 28), each a parameter
    of the fit that overrides ``rig``'s; state (q1, q2, p1, p2, z)."""

    name: ClassVar[str] = "furuta"
    n_joints: ClassVar[int] = 2
    open_loop_stable: ClassVar[bool] = False
    joint: ClassVar[str] = "rotary"
    tangent_unroll: ClassVar[bool] = False  # the scan's stages: Jacobians 7x faster here (measured)
    rig: Rig = field(default_factory=Rig)
    b2: Any = 0.0
    I2: Any = Rig().I2
    lc2: Any = Rig().lc2
    l1: Any = Rig().l1
    motor: Motor | None = field(default=None, metadata={"static": True})
    """The rig's voltage drive (:class:`idapbc_jax.Motor`), known, not fitted: the plant feels its
    back-EMF damping on top of the fitted fv (the joint's own), and the input u is the torque
    command g·V of the logged voltage (None: a torque drive)."""

    @classmethod
    def of(cls, system: System) -> FurutaModel:
        """The model of ``system``'s rig, at its arm inertia I1, its pendulum's b2 and its plant
        friction (σ0, fc, fv), with its motor: the starting values of a fit of a user's rig, not
        the paper's (which ``FurutaModel()`` has)."""
        f, rig = system.friction, system.rig
        return cls(
            rig=rig,
            inertia=rig.I1,
            sigma0=f.sigma0,
            fc=f.fc,
            fv=f.fv,
            b2=rig.b2,
            I2=rig.I2,
            lc2=rig.lc2,
            l1=rig.l1,
            motor=system.motor,
        )

    @property
    def parameter_names(self) -> tuple[str, ...]:
        return PARAMETERS + PENDULUM_PARAMETERS + RIG_PARAMETERS

    @property
    def system(self) -> System:
        # unflattened, not replaced: a fitted b2 may come out just below 0 (its estimate, said in
        # the warnings), which Rig's own check would refuse
        leaves, tree = jax.tree_util.tree_flatten(self.rig)
        names = [f.name for f in fields(Rig)]
        for name, value in (("I1", self.inertia), ("b2", self.b2), *((k, getattr(self, k)) for k in RIG_PARAMETERS)):
            leaves[names.index(name)] = value
        return System(rig=jax.tree_util.tree_unflatten(tree, leaves), friction=self.friction, motor=self.motor)

    def initial_state(self, q0: Array, v0: Array, z0: Array) -> Array:
        return jnp.concatenate([q0, momenta(self.system.rig, q0, v0), z0[None]])

    def sample_step(self, x: Array, u: Array, dt: float, substeps: int, unroll: bool = True) -> Array:
        experiment = Experiment(sample_period=dt, substeps=substeps)
        return plant_sample_step(self.system, experiment, x, u - self.offset, unroll=unroll)

    def velocity_and_bristle(self, x: Array) -> tuple[Array, Array]:
        rig = self.system.rig
        flat = x.reshape(-1, x.shape[-1])
        v = jax.vmap(lambda y: velocities(rig, y[:2], y[2:4])[0])(flat)
        return v.reshape(x.shape[:-1]), x[..., 4]


MODELS: dict[str, type[Model]] = {m.name: m for m in (JointModel, FurutaModel)}
"""The models by name (the command line's ``--model``)."""
FRICTION_MODELS = ("dahl", "lugre")
"""The friction models of the joint (the command line's ``--friction-model``); the Furuta plant's is Dahl."""


def joint_model(
    friction_model: str = "dahl", asymmetric: bool = False, kind: str = "rotary or prismatic"
) -> JointModel:
    """The joint model with the named friction model (one of :data:`FRICTION_MODELS`) and joint
    ``kind`` (one of :data:`JOINT_KINDS`)."""
    classes = {"dahl": JointModel, "lugre": LuGreJointModel}
    if friction_model not in classes:
        raise ParameterError(f"friction model must be one of {', '.join(FRICTION_MODELS)}, got {friction_model!r}")
    return classes[friction_model](asymmetric=asymmetric, kind=kind)
