"""Parameter pytrees: the rig (Table I), Dahl friction, gains and experiment.

Every physical, friction and gain value is a differentiable array leaf; the
structural choices (which velocity estimator, which observer discretisation,
how many plant sub-steps, ...) are static metadata, so changing them
recompiles while changing a leaf does not.

Values are validated at construction whenever they are concrete numbers;
inside ``jit``/``grad``/``vmap`` the leaves are tracers and are passed through
unchecked (JAX rebuilds the pytrees with tracers on unflattening).
"""

from __future__ import annotations

import dataclasses
import math
from collections.abc import Callable
from typing import Any, dataclass_transform

import jax
import numpy as np

__all__ = [
    "Rig",
    "is_paper_rig",
    "Dahl",
    "Gains",
    "GAIN_NAMES",
    "Experiment",
    "System",
    "Motor",
    "ParameterError",
]


class ParameterError(ValueError):
    """A parameter value is out of its valid range (message names it)."""


def _concrete(x: Any) -> float | None:
    """Return x as a float if it is a concrete scalar number, else None."""
    if isinstance(x, jax.core.Tracer):
        return None
    if isinstance(x, (bool, np.bool_)):
        return None
    if isinstance(x, (int, float, np.integer, np.floating)):
        return float(x)
    if isinstance(x, (np.ndarray, jax.Array)) and np.ndim(x) == 0:
        try:
            return float(x)
        except Exception:  # noqa: BLE001 - abstract values
            return None
    return None


def _check(obj: Any, name: str, *, positive: bool = False, nonneg: bool = False) -> None:
    v = _concrete(getattr(obj, name))
    if v is None:
        return
    cls = type(obj).__name__
    if not math.isfinite(v):
        raise ParameterError(f"{cls}.{name} must be finite, got {v}")
    if positive and not v > 0:
        raise ParameterError(f"{cls}.{name} must be > 0, got {v}")
    if nonneg and not v >= 0:
        raise ParameterError(f"{cls}.{name} must be >= 0, got {v}")


@dataclass_transform(frozen_default=True)
def _pytree(cls: type, meta: tuple[str, ...] = ()) -> type:
    """Frozen dataclass registered as a pytree; ``meta`` fields are static.

    Unflattening bypasses ``__init__`` (and so the validation): JAX rebuilds
    these trees with tracers, placeholders and cotangents (a gradient of a
    positive parameter may well be negative).
    """
    cls = dataclasses.dataclass(frozen=True)(cls)
    _register_fields(cls, lambda f: f.name in meta)
    return cls


def _register_fields(cls: type, is_static: Callable[[dataclasses.Field], bool]) -> None:
    """Register ``cls`` as a pytree of its dataclass fields: those ``is_static`` accepts are
    static, the others its children (a class without fields has none). The fields are read when a
    tree is first flattened, so a class may register before its dataclass decorator has run (a
    base class's ``__init_subclass__``).

    Unflattening bypasses ``__init__`` (and so the validation): JAX rebuilds these trees with
    tracers, placeholders and cotangents.
    """
    split: list[tuple[tuple[str, ...], tuple[str, ...]]] = []  # (children, static), once read

    def names() -> tuple[tuple[str, ...], tuple[str, ...]]:
        if not split:
            fs = dataclasses.fields(cls) if dataclasses.is_dataclass(cls) else ()
            split.append((tuple(f.name for f in fs if not is_static(f)), tuple(f.name for f in fs if is_static(f))))
        return split[0]

    def flatten_with_keys(obj):
        data, meta = names()
        children = [(jax.tree_util.GetAttrKey(n), getattr(obj, n)) for n in data]
        return children, tuple(getattr(obj, m) for m in meta)

    def flatten(obj):
        data, meta = names()
        return [getattr(obj, n) for n in data], tuple(getattr(obj, m) for m in meta)

    def unflatten(aux, children):
        data, meta = names()
        obj = object.__new__(cls)
        for n, v in (*zip(data, children), *zip(meta, aux)):
            object.__setattr__(obj, n, v)
        return obj

    jax.tree_util.register_pytree_with_keys(cls, flatten_with_keys, unflatten, flatten)


class _Replace:
    def replace(self, **changes: Any):
        """Return a copy with the named fields replaced (validated again)."""
        return dataclasses.replace(self, **changes)  # type: ignore[type-var]  # every subclass is a dataclass


# ---------------------------------------------------------------------------
@_pytree
class Rig(_Replace):
    """Furuta pendulum of Table I (SI units) and gravity.

    Link i: length ``l_i`` [m], mass ``m_i`` [kg], distance to the centre of
    mass ``lc_i`` [m], moment of inertia ``I_i`` [kg m^2]; ``g`` [m/s^2].
    The inertia constants of eq. (28) are the properties ``a1`` .. ``a4``.
    ``b2`` [N m s/rad] is the pendulum joint's viscous friction, a torque −b2 q̇2 on the
    pendulum (0 in the paper; a desktop rig's free swings decay with a damping ratio
    ζ = b2 / (2 √(a2 a4)) of a few hundredths, :attr:`pendulum_damping_ratio`). It acts on the
    plant alone: the controller's model is the paper's, which has none.
    """

    l1: Any = 0.252
    m1: Any = 1.636
    lc1: Any = 0.019
    I1: Any = 0.0075
    l2: Any = 0.366
    m2: Any = 0.336
    lc2: Any = 0.177
    I2: Any = 0.004
    g: Any = 9.81
    b2: Any = 0.0

    def __post_init__(self) -> None:
        for name in ("l1", "m1", "l2", "m2", "lc2", "g"):
            _check(self, name, positive=True)
        for name in ("lc1", "I1", "I2", "b2"):
            _check(self, name, nonneg=True)

    @property
    def pendulum_damping_ratio(self):
        """ζ = b2 / (2 √(a2 a4)): the damping ratio of the pendulum's small swings about the
        downward position with the arm held."""
        return self.b2 / (2.0 * (self.a2 * self.a4) ** 0.5)

    @property
    def a1(self):
        """a1 = I1 + m1 lc1^2 + m2 l1^2 [kg m^2] (eq. 28)."""
        return self.I1 + self.m1 * self.lc1**2 + self.m2 * self.l1**2

    @property
    def a2(self):
        """a2 = I2 + m2 lc2^2 [kg m^2] (eq. 28)."""
        return self.I2 + self.m2 * self.lc2**2

    @property
    def a3(self):
        """a3 = m2 l1 lc2 [kg m^2] (eq. 28)."""
        return self.m2 * self.l1 * self.lc2

    @property
    def a4(self):
        """a4 = m2 g lc2 [N m] (eq. 28)."""
        return self.m2 * self.g * self.lc2


def is_paper_rig(rig: Rig) -> bool:
    """Whether ``rig`` is the paper's Furuta pendulum, every dimension that of Table I (``Rig()``);
    what labels use to name the rig they describe. False for traced (abstract) values."""
    try:
        return all(float(getattr(rig, f.name)) == float(getattr(Rig(), f.name)) for f in dataclasses.fields(Rig))
    except (TypeError, jax.errors.ConcretizationTypeError):
        return False


@_pytree
class Dahl(_Replace):
    """Dahl friction of the actuated joint (eqs. 2-3).

    ``sigma0`` (σ0) bristle stiffness [N m/rad], ``fc`` Coulomb level [N m],
    ``fv`` viscous coefficient [N m s/rad]. Defaults: the rig's identified
    values (Section 3.1). For a prismatic joint read N/m, N, N s/m.
    """

    sigma0: Any = 2764.0
    fc: Any = 0.745
    fv: Any = 0.144

    def __post_init__(self) -> None:
        _check(self, "sigma0", positive=True)
        _check(self, "fc", positive=True)
        _check(self, "fv", nonneg=True)


GAIN_NAMES = ("k1", "k2", "k3", "kp", "kv")
"""The IDA-PBC gains, in the order every table and file uses."""


@_pytree
class Gains(_Replace):
    """IDA-PBC gains k1, k2, k3, kp, kv (Table I defaults).

    Positivity is checked here; the admissibility conditions (A1)/(A3) depend
    on the rig and are checked by :func:`idapbc_jax.admissibility`.
    """

    k1: Any = 0.7
    k2: Any = 0.7
    k3: Any = 0.2
    kp: Any = 0.2
    kv: Any = 15.0

    def __post_init__(self) -> None:
        for name in GAIN_NAMES:
            _check(self, name, positive=True)

    def as_dict(self) -> dict[str, float]:
        """{name: value} in the order of :data:`GAIN_NAMES`, as Python floats."""
        return {k: float(getattr(self, k)) for k in GAIN_NAMES}


@dataclass_transform(frozen_default=True)
def _meta_motor(cls):
    return _pytree(cls, meta=("compensate_back_emf",))


@_meta_motor
class Motor(_Replace):
    """A voltage-driven DC motor at the arm, with its driver: the plant's input is a voltage.

    ``kt`` torque constant [N m/A]; ``km`` back-EMF constant [V s/rad]; ``R`` armature resistance
    [Ω]; ``gear`` the ratio n between motor and arm [-] (1: direct drive); ``voltage_limit`` the
    driver's limit [V]. The armature's inductance is neglected (its time constant L/R is far
    below a sample), so the torque on the arm at the voltage V is

        τ = n kt (V − n km q̇1) / R = g V − b q̇1,   g = n kt / R [N m/V],   b = n² kt km / R [N m s/rad].

    The controller computes a torque command τ_c (the law, its friction compensation) and the driver
    applies V = τ_c / g, plus, with ``compensate_back_emf`` (static, default True), the back-EMF
    of the estimated speed n km v̂1: in torque units the command is τ_c + b v̂1. The voltage
    saturates at ±``voltage_limit``, so the command at ±g·voltage_limit (:attr:`torque_limit`,
    which replaces :attr:`Experiment.torque_limit`), and the plant feels the back-EMF as a viscous
    friction b at the arm, added to the Dahl friction's fv (:attr:`System.plant_friction`).
    """

    kt: Any = 0.042
    km: Any = 0.042
    R: Any = 8.4
    gear: Any = 1.0
    voltage_limit: Any = 10.0
    compensate_back_emf: bool = True

    def __post_init__(self) -> None:
        for name in ("kt", "km", "R", "gear", "voltage_limit"):
            _check(self, name, positive=True)
        if not isinstance(self.compensate_back_emf, bool):
            raise ParameterError(f"Motor.compensate_back_emf must be True or False, got {self.compensate_back_emf!r}")

    @property
    def torque_per_volt(self):
        """g = n kt / R [N m/V]: the arm's stall torque per volt."""
        return self.gear * self.kt / self.R

    @property
    def back_emf_damping(self):
        """b = n² kt km / R [N m s/rad]: the viscous friction the back-EMF puts on the arm."""
        return self.gear**2 * self.kt * self.km / self.R

    @property
    def torque_limit(self):
        """g · voltage_limit [N m]: the torque command at the driver's voltage limit."""
        return self.torque_per_volt * self.voltage_limit


@_pytree
class System(_Replace):
    """What the closed loop needs: the rig, the plant's friction, the gains.

    ``model_friction`` is the friction the controller *believes* (used by the
    compensation term and the observer); ``model_rig`` the rig it believes (used by
    the control law, the passive output and its conversion of velocities to
    momenta, p̂ = M̂(q) q̇). ``None`` means the controller knows the plant exactly
    (the paper's assumption). The plant always moves by ``rig`` and ``friction`` (plus, with a
    ``motor``, its back-EMF: :attr:`plant_friction`). ``motor`` (:class:`Motor`, optional): the
    arm is driven by a voltage through a DC motor; ``None`` (the paper's rig): by a torque.
    """

    rig: Rig = dataclasses.field(default_factory=Rig)
    friction: Dahl = dataclasses.field(default_factory=Dahl)
    gains: Gains = dataclasses.field(default_factory=Gains)
    model_friction: Dahl | None = None
    model_rig: Rig | None = None
    motor: Motor | None = None

    @property
    def controller_friction(self) -> Dahl:
        return self.friction if self.model_friction is None else self.model_friction

    @property
    def controller_rig(self) -> Rig:
        return self.rig if self.model_rig is None else self.model_rig

    @property
    def plant_friction(self) -> Dahl:
        """The friction the plant moves by: ``friction``, plus the motor's back-EMF damping b in
        fv where a :class:`Motor` drives the arm (``friction`` is the joint's own)."""
        if self.motor is None:
            return self.friction
        return self.friction.replace(fv=self.friction.fv + self.motor.back_emf_damping)

    @property
    def back_emf_command(self):
        """The damping [N m s/rad] whose torque b v̂1 the driver adds to the command (the motor's
        back-EMF compensation); 0 without a motor or without that compensation."""
        if self.motor is None or not self.motor.compensate_back_emf:
            return 0.0
        return self.motor.back_emf_damping

    def with_plant(self, rig: Rig, friction: Dahl) -> System:
        """The same controller (its gains, the rig and friction it believes, the motor's driver)
        on another plant, which moves by ``rig`` and ``friction``: the controller's models are
        pinned to this system's, so they do not follow the new plant."""
        return System(
            rig=rig,
            friction=friction,
            gains=self.gains,
            model_friction=self.controller_friction,
            model_rig=self.controller_rig,
            motor=self.motor,
        )

    def torque_limit(self, experiment: Experiment):
        """The saturation of the torque command [N m]: the motor's g·voltage_limit where there is a
        :class:`Motor`, else ``experiment.torque_limit``."""
        return experiment.torque_limit if self.motor is None else self.motor.torque_limit


@dataclass_transform(frozen_default=True)
def _meta_experiment(cls):
    return _pytree(
        cls,
        meta=(
            "sample_period",
            "substeps",
            "integrator",
            "counts_arm",
            "counts_pendulum",
            "observer",
            "compensation",
            "saturate",
            "quantization",
        ),
    )


@_meta_experiment
class Experiment(_Replace):
    """Settings of the experiment (Section 3.1) and of its sampled twin.

    Leaves (differentiable): ``qd1`` desired arm angle [rad] (default −90°);
    ``torque_limit`` [N m] (4, the DM1004-C motor);
    ``noise_arm`` / ``noise_pendulum`` [rad] standard deviation of additive
    Gaussian position noise (used only when a PRNG key is given); ``sample_jitter`` the
    amplitude of the sample-period jitter as a fraction of Ts: each hold of the torque lasts
    Ts·(1 + sample_jitter·ε_k), ε_k uniform in [−1, 1] and independent per sample, while the
    controller still computes with the nominal Ts (its differences, its observer); like the noise,
    used only when a PRNG key is given (see :func:`idapbc_jax.twin.sample_periods`).

    Static: ``sample_period`` Ts [s] (2.5 ms); ``substeps`` plant integrator
    steps per sample (25: a 0.1 ms step, as in continuous time); ``counts_arm`` /
    ``counts_pendulum`` encoder counts per revolution (``None`` = no quantisation). The paper
    gives no resolutions; the defaults are our choice and documented in the README: 655 360
    counts/rev on the arm (the DM1004-C direct-drive's built-in encoder) and
    4 096 counts/rev (a 1024-line quadrature encoder) on the pendulum.
    ``compensation`` switches the friction compensation u_fric on/off.
    ``saturate`` clips the torque at ±torque_limit.

    Numerical methods (static, but for the velocity estimator; each an object, or its name, resolved on construction by the
    registry :data:`idapbc_jax.twin.METHODS`, and recorded by name in provenance):
    ``integrator`` the plant step, a :class:`idapbc_jax.integrate.PlantStep`: ``ETDRK4()``
    (``"etdrk4"``, fourth order, the bristle exact; the default of simulation), ``Midpoint()``
    (``"midpoint"``, second order, two evaluations per step) or ``SemiImplicit()``
    (``"semi-implicit"``, first order, one evaluation), the bristle exact in both: the cheap steps
    of the domain-of-attraction sweep, see :mod:`idapbc_jax._integrate`;
    ``velocity_estimator`` a :class:`idapbc_jax.twin.VelocityEstimator` (not static: a pytree
    whose settings are leaves): ``BackwardDifference()`` (``"backward"``, the paper's backward
    difference), ``FilteredDifference(cutoff=200.0)`` (``"filtered"``, the backward difference
    through a first-order low-pass whose corner ``cutoff`` [rad/s] is a differentiable leaf; the
    configuration's ``velocity_cutoff``) or ``ExactVelocity()`` (``"exact"``, the true velocity, an
    idealisation);
    ``observer`` an :class:`idapbc_jax.twin.ObserverStep`: ``ExactObserver()`` (``"exact"``,
    exponential update over a sample) or ``EulerObserver()`` (``"euler"``);
    ``quantization`` a :class:`idapbc_jax.twin.Quantiser`: ``Rounding()`` (``"round"``, the
    encoders' exact rounding) or ``Dither()`` (``"dither"``), a differentiable surrogate that adds
    uniform noise of one count instead (needs a PRNG key; used to train gains, whose cost must see
    the quantisation noise that the derivative of rounding cannot).

    Gradients: with ``"round"`` and encoder counts set (the default), ``jax.grad`` of a cost
    of the sampled twin is *not* its derivative. The sampled cost is piecewise constant between
    roundings, and the gradient through the rounding is the straight-through one (that of the
    ideal-sensor loop along the quantised trajectory, :func:`idapbc_jax.twin.quantize`), which
    central differences do not confirm at any step (in kv, steps of 1e-6 to 1e-2 miss it by 5 %
    to orders of magnitude, ``tests/test_gradients.py``); tracing it warns once
    (:class:`idapbc_jax.twin.RoundingGradientWarning`). Differentiate :meth:`differentiable`
    instead, where gradient and differences agree to 1e-5.
    """

    qd1: Any = -math.pi / 2
    torque_limit: Any = 4.0
    noise_arm: Any = 0.0
    noise_pendulum: Any = 0.0
    sample_jitter: Any = 0.0
    sample_period: float = 2.5e-3
    substeps: int = 25
    integrator: Any = "etdrk4"
    counts_arm: int | None = 655360
    counts_pendulum: int | None = 4096
    velocity_estimator: Any = "backward"
    observer: Any = "exact"
    compensation: bool = True
    saturate: bool = True
    quantization: Any = "round"

    def __post_init__(self) -> None:
        _check(self, "qd1")
        _check(self, "torque_limit", positive=True)
        _check(self, "noise_arm", nonneg=True)
        _check(self, "noise_pendulum", nonneg=True)
        _check(self, "sample_jitter", nonneg=True)
        jitter = _concrete(self.sample_jitter)
        if jitter is not None and not jitter < 1:
            raise ParameterError(f"Experiment.sample_jitter must be < 1 (a fraction of Ts), got {jitter}")
        name = "Experiment"
        ts = self.sample_period
        if not isinstance(ts, (int, float)) or not math.isfinite(ts) or ts <= 0:
            raise ParameterError(f"{name}.sample_period must be a positive number, got {ts!r}")
        if not isinstance(self.substeps, int) or self.substeps < 1:
            raise ParameterError(f"{name}.substeps must be an integer >= 1, got {self.substeps!r}")
        from ._methods import METHOD_KINDS, method  # the registry sits above the methods, which use these pytrees

        for kind in METHOD_KINDS:
            object.__setattr__(self, kind, method(kind, getattr(self, kind)))
        for c in ("counts_arm", "counts_pendulum"):
            v = getattr(self, c)
            if v is not None and (not isinstance(v, int) or v < 2):
                raise ParameterError(f"{name}.{c} must be None or an integer >= 2, got {v!r}")

    def differentiable(self, dither: bool = False) -> Experiment:
        """This experiment as a twin whose sampled costs ``jax.grad`` differentiates exactly.

        **Arguments:** ``dither``: False (default) for ideal encoders (``counts_arm`` and
        ``counts_pendulum`` None: the readings are the angles, plus the experiment's noise where a
        PRNG key is given); True to keep the encoders' resolution as one count of uniform noise
        (``quantization="dither"``): then every rollout of it needs a PRNG key (``key=``), and the
        gradient is that of the cost for that draw of the noise.

        **Returns:** the experiment with only these fields changed (everything else, saturation
        included, as it was). Its rollouts are smooth functions of every leaf between the kinks
        of saturation and friction, so ``jax.grad`` agrees with central differences, which it
        does not through the rounding of ``quantization="round"`` (see the class docstring).
        """
        if dither:
            return self.replace(quantization="dither")
        return self.replace(counts_arm=None, counts_pendulum=None, quantization="round")
