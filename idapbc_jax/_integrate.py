"""Fixed-step integration of the closed loop in ``lax.scan``.

The bristle states z and ẑ are stiff: their rate λ = (σ0/fc)|q̇1| reaches
~1.9·10⁵ s⁻¹ at 50 rad/s. Each step is the fourth-order exponential
Runge-Kutta method of Cox and Matthews (ETDRK4, J. Comput. Phys. 176, 2002)
with the diagonal linear part L = diag(0, 0, 0, 0, −λ, −λ̂) frozen at the
start of the step: the bristle relaxation is integrated exactly, whatever λh,
and the rest (the mechanics and the slowly varying forcing) at fourth order.
For the components with L = 0 the step *is* classical RK4.

    a  = e^{Lh/2} x + (h/2) φ1(Lh/2) N(x)
    b  = e^{Lh/2} x + (h/2) φ1(Lh/2) N(a)
    c  = e^{Lh/2} a + (h/2) φ1(Lh/2) (2N(b) − N(x))
    x⁺ = e^{Lh} x + h[(φ1 − 3φ2 + 4φ3) N(x) + (2φ2 − 4φ3)(N(a) + N(b)) + (4φ3 − φ2) N(c)]

with N(x) = f(x) − Lx and φk the usual φ-functions evaluated at Lh.

The cheaper **semi-implicit** step (:func:`semi_implicit_plant_step`, ``Experiment(integrator=
"semi-implicit")``) keeps the bristle exact and treats the mechanics at first order: with q̇ and
the torque u held over the step h,

    z⁺ = z + h φ1(−λh) ż,   z̄ = z + h φ2(−λh) ż          (eq. 2 solved, z̄ its mean)
    p⁺ = p + h (−∇qH(q, p) + e1 (u − σ0 z̄ − fv q̇1))      (eq. 5, the exact mean friction)
    q⁺ = q + h M(q2)⁻¹ p⁺                                 (the new momenta: semi-implicit Euler)

One evaluation of the vector field per step instead of ETDRK4's four, and no φ-functions beyond
φ1, φ2 of one scalar. The **midpoint** step (:func:`midpoint_plant_step`) takes such a step over
h/2 to the midpoint and then the whole step with the midpoint's rates and velocity: second order
for two evaluations. The domain-of-attraction sweep uses it (its default is chosen by measuring
verdicts against a fine ETDRK4 reference, BENCHMARKS.md); simulation keeps ETDRK4.
"""

from __future__ import annotations

import dataclasses
import math
from collections.abc import Callable
from typing import ClassVar, NamedTuple

import jax
import jax.numpy as jnp
from jax import Array

from ._closed_loop import closed_loop_rate, closed_loop_torque, controller_passive_output, plant_rate
from ._dahl import dahl_bristle_update, dahl_decay_rate
from ._observer import observer_step_exact
from ._params import Dahl, Experiment, Rig, System
from ._plant import hamiltonian_rates, velocities, velocity_components

__all__ = [
    "phi_functions",
    "etdrk4_step",
    "closed_loop_step",
    "semi_implicit_plant_step",
    "midpoint_plant_step",
    "PlantStep",
    "ETDRK4",
    "Midpoint",
    "SemiImplicit",
    "ContinuousRollout",
    "rollout_continuous",
    "DEFAULT_DT",
    "DEFAULT_OUTPUT_DT",
]

DEFAULT_DT = 1e-4
"""Default integrator step of continuous-time simulation [s]."""
DEFAULT_OUTPUT_DT = 1e-3
"""Default spacing of continuous-time output samples [s]."""

_SERIES_TERMS = 16
_SERIES_RADIUS = 0.5


def phi_functions(z: Array) -> tuple[Array, Array, Array, Array, Array]:
    """(eᶻ, φ1(z), φ2(z), φ3(z), φ4(z)), φk(z) = Σ_j zʲ/(j+k)!, elementwise.

    Near 0 (|z| < 0.5) φ4 by its Taylor series (16 terms, Horner) and the others by
    the backward recurrence φk = 1/k! + z φ_{k+1} (stable there, |z| < 1); elsewhere by
    the forward recurrence φ1 = (eᶻ − 1)/z, φ_{k+1} = (φk − 1/k!)/z. Differentiable
    everywhere (the two branches never see each other's singular inputs).
    """
    small = jnp.abs(z) < _SERIES_RADIUS
    zl = jnp.where(small, -1.0, z)
    em1 = jnp.expm1(zl)
    p1_l = em1 / zl
    p2_l = (p1_l - 1.0) / zl
    p3_l = (p2_l - 0.5) / zl
    p4_l = (p3_l - 1.0 / 6.0) / zl
    zs = jnp.where(small, z, 0.0)
    p4_s = jnp.full_like(zs, 1.0 / math.factorial(_SERIES_TERMS + 3))
    for j in range(_SERIES_TERMS - 2, -1, -1):
        p4_s = p4_s * zs + 1.0 / math.factorial(j + 4)
    p3_s = 1.0 / 6.0 + zs * p4_s
    p2_s = 0.5 + zs * p3_s
    p1_s = 1.0 + zs * p2_s
    e_s = 1.0 + zs * p1_s
    pick = lambda a, b: jnp.where(small, a, b)  # noqa: E731
    return pick(e_s, jnp.exp(zl)), pick(p1_s, p1_l), pick(p2_s, p2_l), pick(p3_s, p3_l), pick(p4_s, p4_l)


def phi_doubling(e, p1, p2, p3, p4):
    """(e^{2y}, φ1(2y), .., φ4(2y)) from (e^y, φ1(y), .., φ4(y)), elementwise:

        φk(2y) = 2^{−k} [e^y φk(y) + Σ_{j=1..k} φj(y)/(k − j)!]

    (from φk(a + b) = e^b φk(a)… for a = b = y); every term is positive for real y, so it
    loses no accuracy. Saves a second φ-evaluation per ETDRK4 step.
    """
    return (
        e * e,
        0.5 * (e * p1 + p1),
        0.25 * (e * p2 + p1 + p2),
        0.125 * (e * p3 + p1 / 2.0 + p2 + p3),
        0.0625 * (e * p4 + p1 / 6.0 + p2 / 2.0 + p3 + p4),
    )


Coupling = tuple[tuple[int, int, Array], ...]
"""Sparse coupling C of the linear part: entries (row, column, value); see :func:`etdrk4_step`."""


def _couple(coupling, v: Array) -> Array:
    """C v for a dense (n, n) C or a sparse :data:`Coupling` (written out elementwise)."""
    if not isinstance(coupling, tuple):
        return coupling @ v
    rows = []
    for i in range(v.shape[0]):
        terms = [val * v[j] for (r, j, val) in coupling if r == i]
        rows.append(sum(terms[1:], terms[0]) if terms else 0.0 * v[i])
    return jnp.stack(rows)


class _PhiOperators:
    """φk(hL) applied to vectors, for L = −diag(decay) + C.

    C couples stiff components j into non-stiff rows i (decay_i = 0), e.g. the
    friction torque −σ0 z in ṗ1. For such an upper-triangular L the matrix
    functions are exact in closed form: φk(hL)v = φk(x)⊙v + hC(φ_{k+1}(x)⊙v)
    with x = −h·decay (divided differences, φk(x) = 1/k! + xφ_{k+1}(x));
    e^{hL}v = eˣ⊙v + hC(φ1(x)⊙v).
    """

    def __init__(self, decay, coupling, h: float, n: int):
        self.h = h
        self.c = coupling
        if isinstance(decay, tuple):  # sparse: ((index, rate), ...), the rest 0
            stiff = dict(decay)
            computed = {i: phi_functions(-lam * h) for i, lam in stiff.items()}
            zero = 0.0 * next(iter(stiff.values()))
            self.phi = tuple(
                jnp.stack([computed[i][k] if i in stiff else zero + 1.0 / math.factorial(k) for i in range(n)])
                for k in range(5)
            )
        else:
            self.phi = phi_functions(-decay * h)

    def apply(self, k: int, v: Array) -> Array:
        out = self.phi[k] * v
        if self.c is not None:
            out = out + self.h * _couple(self.c, self.phi[k + 1] * v)
        return out


def etdrk4_step(
    rate: Callable[[Array], Array],
    x: Array,
    decay: Array | tuple[tuple[int, Array], ...],
    h: float,
    coupling: Array | Coupling | None = None,
    unroll: bool = False,
) -> Array:
    """One ETDRK4 step of ẋ = rate(x) with linear part L = −diag(decay) + coupling.

    ``decay`` (n,) ≥ 0 is frozen over the step, or sparse, ((index, rate), ...) with
    the other components 0 (their φ-functions are constants, not computed); ``coupling``, optional, a dense (n, n)
    matrix or a sparse :data:`Coupling` (faster when batched), may only have entries
    in rows whose decay is 0 (see :class:`_PhiOperators`).
    With decay = 0 and no coupling this is classical RK4.

    ``unroll=False`` runs the four stages in a ``lax.scan``: the vector field appears
    once in the compiled graph (forward-mode Jacobians, as identification takes them, are
    faster so). ``unroll=True`` writes the stages out: the same numbers (to rounding),
    about twice as fast batched forward, and in reverse mode too when each sub-step is
    checkpointed, as :func:`idapbc_jax.rollout` does (BENCHMARKS.md, "Gradient cost").
    """
    n = x.shape[0]
    if isinstance(decay, tuple):
        stiff = dict(decay)
        zero = 0.0 * x[0]
        decay_vec = jnp.stack([stiff[i] if i in stiff else zero for i in range(n)])
    else:
        decay_vec = decay
    full = _PhiOperators(decay, coupling, h, n)
    half = _PhiOperators(decay, coupling, 0.5 * h, n)

    def nonlinear(v):
        r = rate(v) + decay_vec * v
        if coupling is not None:
            r = r - _couple(coupling, v)
        return r

    if unroll:
        return _etdrk4_unrolled(rate, x, decay, h, coupling)

    weights = jnp.array([[1.0, -3.0, 4.0], [0.0, 2.0, -4.0], [0.0, 2.0, -4.0], [0.0, -1.0, 4.0]], dtype=x.dtype)
    ex_half = half.apply(0, x)

    def stage(carry, k):
        s, n0, a, incr = carry
        nk = nonlinear(s)
        n0 = jnp.where(k == 0, nk, n0)
        w = weights[k]
        incr = incr + w[0] * full.apply(1, nk) + w[1] * full.apply(2, nk) + w[2] * full.apply(3, nk)
        # next stage input: a (k=0), b (k=1), c (k=2); unused after k=3
        base = jnp.where(k == 2, half.apply(0, a), ex_half)
        forcing = jnp.where(k == 2, 2.0 * nk - n0, nk)
        s_next = base + 0.5 * h * half.apply(1, forcing)
        a = jnp.where(k == 0, s_next, a)
        return (s_next, n0, a, incr), None

    zeros = jnp.zeros_like(x)
    (_, _, _, incr), _ = jax.lax.scan(stage, (x, zeros, zeros, zeros), jnp.arange(4))
    return full.apply(0, x) + h * incr


def _etdrk4_unrolled(rate, x: Array, decay, h: float, coupling) -> Array:
    """:func:`etdrk4_step` with the stages written out on the components as scalars.

    Components without decay get the constant φk = 1/k! as Python numbers, so XLA
    folds them away; batched, this runs about twice as fast as the vector form.
    """
    n = x.shape[0]
    if isinstance(decay, tuple):
        rates = dict(decay)
    else:
        rates = {i: decay[i] for i in range(n)}
    entries = () if coupling is None else coupling
    if not isinstance(entries, tuple):  # dense matrix: every entry
        entries = tuple((i, j, coupling[i, j]) for i in range(n) for j in range(n))

    const = tuple(1.0 / math.factorial(k) for k in range(5))
    half_table = {i: phi_functions(-lam * (0.5 * h)) for i, lam in rates.items()}
    full_table = {i: phi_doubling(*ph) for i, ph in half_table.items()}
    ph_half = [half_table.get(i, const) for i in range(n)]
    ph_full = [full_table.get(i, const) for i in range(n)]

    def apply(ph, hh, k, v):
        out = [ph[i][k] * v[i] for i in range(n)]
        for i, j, val in entries:
            out[i] = out[i] + hh * val * (ph[j][k + 1] * v[j])
        return out

    def nonlinear(v):
        r = rate(jnp.stack(v))
        out = [r[i] + rates[i] * v[i] if i in rates else r[i] for i in range(n)]
        for i, j, val in entries:
            out[i] = out[i] - val * v[j]
        return out

    xs = [x[i] for i in range(n)]
    half = lambda k, v: apply(ph_half, 0.5 * h, k, v)  # noqa: E731
    full = lambda k, v: apply(ph_full, h, k, v)  # noqa: E731
    n0 = nonlinear(xs)
    ex_half = half(0, xs)
    a = [e + 0.5 * h * f for e, f in zip(ex_half, half(1, n0))]
    na = nonlinear(a)
    b = [e + 0.5 * h * f for e, f in zip(ex_half, half(1, na))]
    nb = nonlinear(b)
    c = [e + 0.5 * h * f for e, f in zip(half(0, a), half(1, [2.0 * u - v for u, v in zip(nb, n0)]))]
    nc = nonlinear(c)
    nab = [u + v for u, v in zip(na, nb)]
    w2 = [-3.0 * u + 2.0 * v - w for u, v, w in zip(n0, nab, nc)]
    w3 = [4.0 * u - 4.0 * v + 4.0 * w for u, v, w in zip(n0, nab, nc)]
    terms = zip(full(0, xs), full(1, n0), full(2, w2), full(3, w3))
    return jnp.stack([e + h * (t1 + t2 + t3) for e, t1, t2, t3 in terms])


def friction_coupling(system: System, n: int, observer_gain: Array | None = None) -> Coupling:
    """C with C[p1, z] = −σ0 (and C[p1, ẑ] = observer_gain), as a sparse :data:`Coupling`."""
    entries: Coupling = ((2, 4, -jnp.asarray(system.friction.sigma0)),)
    if observer_gain is not None:
        entries = entries + ((2, 5, observer_gain),)
    return entries


def midpoint_plant_step(rig: Rig, friction: Dahl, y: Array, u: Array, h: float) -> Array:
    """One exponential-midpoint step h [s] of the plant y = (q1, q2, p1, p2, z) under the held torque u.

    A half step as in :func:`semi_implicit_plant_step` gives the midpoint state; the full step then
    moves q and p with the midpoint's rates and the bristle exactly at the midpoint's velocity
    (its mean friction over h): explicit midpoint for the mechanics, second order in h, with the
    stiff bristle still exact whatever λh. Two evaluations of the mechanics per step.
    """
    q1, q2, p1, p2, z = y[0], y[1], y[2], y[3], y[4]
    dq1, dq2, dh2 = hamiltonian_rates(rig, q2, p1, p2)
    _, z_half = dahl_bristle_update(friction, z, dq1, 0.5 * h)
    p1m = p1 + 0.5 * h * (u - friction.sigma0 * z_half - friction.fv * dq1)
    p2m = p2 - 0.5 * h * (dh2 + rig.b2 * dq2)
    dq1m, dq2m, dh2m = hamiltonian_rates(rig, q2 + 0.5 * h * dq2, p1m, p2m)
    z_new, z_mean = dahl_bristle_update(friction, z, dq1m, h)
    p1_new = p1 + h * (u - friction.sigma0 * z_mean - friction.fv * dq1m)
    return jnp.stack([q1 + h * dq1m, q2 + h * dq2m, p1_new, p2 - h * (dh2m + rig.b2 * dq2m), z_new])


def semi_implicit_plant_step(rig: Rig, friction: Dahl, y: Array, u: Array, h: float) -> Array:
    """One semi-implicit step h [s] of the plant y = (q1, q2, p1, p2, z) under the held torque u.

    The bristle exact at constant q̇1, the friction its exact mean, the momenta by explicit Euler
    and the angles from the new momenta (see the module docstring); first order in h.
    """
    q1, q2, p1, p2, z = y[0], y[1], y[2], y[3], y[4]
    dq1, dq2, dh2 = hamiltonian_rates(rig, q2, p1, p2)
    z_new, z_mean = dahl_bristle_update(friction, z, dq1, h)
    p1_new = p1 + h * (u - friction.sigma0 * z_mean - friction.fv * dq1)
    p2_new = p2 - h * (dh2 + rig.b2 * dq2)
    dq1_new, dq2_new = velocity_components(rig, q2, p1_new, p2_new)
    return jnp.stack([q1 + h * dq1_new, q2 + h * dq2_new, p1_new, p2_new, z_new])


@dataclasses.dataclass(frozen=True)
class PlantStep:
    """A plant integrator: the value of ``Experiment.integrator`` (named ``name`` in configuration
    files and provenance; see :data:`idapbc_jax.twin.METHODS`).

    ``plant_step(system, y, u, h)``: the plant y = (q1, q2, p1, p2, z) after one step h [s] under
    the held torque u; ``closed_loop_step(system, experiment, x, h)``: the continuous-time closed
    loop x = (q1, q2, p1, p2, z, ẑ) (eq. 30) after one step h. ``order`` is the order in h and
    ``evaluations`` the evaluations of the mechanics per step. Instances are immutable and compare
    equal by type, so an :class:`Experiment` holding one stays a static, hashable setting.
    """

    name: ClassVar[str] = ""
    order: ClassVar[int] = 0
    evaluations: ClassVar[int] = 0

    def plant_step(self, system: System, y: Array, u: Array, h, unroll: bool = False) -> Array:
        raise NotImplementedError

    def closed_loop_step(self, system: System, experiment: Experiment, x: Array, h, unroll: bool = False) -> Array:
        raise NotImplementedError

    def __str__(self) -> str:
        return self.name


@dataclasses.dataclass(frozen=True)
class ETDRK4(PlantStep):
    """Cox and Matthews' fourth-order exponential Runge–Kutta step (:func:`etdrk4_step`), the
    bristle decay and its coupling into ṗ1 treated exactly: the default of simulation.

    ``unroll`` writes the stages out (faster forward, see :func:`etdrk4_step`).
    """

    name: ClassVar[str] = "etdrk4"
    order: ClassVar[int] = 4
    evaluations: ClassVar[int] = 4

    def plant_step(self, system: System, y: Array, u: Array, h, unroll: bool = False) -> Array:
        coupling = friction_coupling(system, 5)
        dq1, _ = velocity_components(system.rig, y[1], y[2], y[3])
        decay = ((4, dahl_decay_rate(system.plant_friction, dq1)),)
        return etdrk4_step(lambda v: plant_rate(system.rig, system.plant_friction, v, u), y, decay, h, coupling, unroll)

    def closed_loop_step(self, system: System, experiment: Experiment, x: Array, h, unroll: bool = False) -> Array:
        dq1 = velocities(system.rig, x[:2], x[2:4])[0]
        lam = dahl_decay_rate(system.plant_friction, dq1)
        lam_hat = dahl_decay_rate(system.controller_friction, dq1)
        zero = 0.0 * lam
        decay = ((4, lam), (5, lam_hat))
        gain = None
        if experiment.compensation:
            # u_fric = ... + σ0 ẑ enters ṗ1 linearly unless the torque saturates
            gain = jnp.asarray(system.controller_friction.sigma0) + zero
            if experiment.saturate:
                u = closed_loop_torque(system, experiment.replace(saturate=False), x)
                gain = jnp.where(jnp.abs(u) < system.torque_limit(experiment), gain, zero)
        coupling = friction_coupling(system, 6, gain)
        return etdrk4_step(lambda v: closed_loop_rate(system, experiment, v), x, decay, h, coupling, unroll)


@dataclasses.dataclass(frozen=True)
class _HeldRatesStep(PlantStep):
    """A cheap step of the plant with the bristle exact (``plant_function`` below); in continuous
    time the torque, q̇1 and the passive output are held over the step (first order in u)."""

    @staticmethod
    def plant_function(rig: Rig, friction: Dahl, y: Array, u: Array, h) -> Array:
        raise NotImplementedError

    def plant_step(self, system: System, y: Array, u: Array, h, unroll: bool = False) -> Array:
        return self.plant_function(system.rig, system.plant_friction, y, u, h)

    def closed_loop_step(self, system: System, experiment: Experiment, x: Array, h, unroll: bool = False) -> Array:
        u = closed_loop_torque(system, experiment, x)
        dq1 = velocities(system.rig, x[:2], x[2:4])[0]
        w = controller_passive_output(system, x)
        y = self.plant_function(system.rig, system.plant_friction, x[:5], u, h)
        zhat = observer_step_exact(system.controller_friction, x[5], dq1, w, h)
        return jnp.concatenate([y, zhat[None]])


@dataclasses.dataclass(frozen=True)
class Midpoint(_HeldRatesStep):
    """The exponential-midpoint step (:func:`midpoint_plant_step`): second order, two evaluations,
    the bristle exact; the domain-of-attraction sweep's default."""

    name: ClassVar[str] = "midpoint"
    order: ClassVar[int] = 2
    evaluations: ClassVar[int] = 2
    plant_function = staticmethod(midpoint_plant_step)


@dataclasses.dataclass(frozen=True)
class SemiImplicit(_HeldRatesStep):
    """The semi-implicit step (:func:`semi_implicit_plant_step`): first order, one evaluation,
    the bristle exact."""

    name: ClassVar[str] = "semi-implicit"
    order: ClassVar[int] = 1
    evaluations: ClassVar[int] = 1
    plant_function = staticmethod(semi_implicit_plant_step)


def closed_loop_step(system: System, experiment: Experiment, x: Array, h: float, unroll: bool = False) -> Array:
    """One step of the continuous-time closed loop, state shape (6,), by ``experiment.integrator``
    (a :class:`PlantStep`).

    ``unroll``: the ETDRK4 stages written out (faster forward, see :func:`etdrk4_step`).
    """
    return experiment.integrator.closed_loop_step(system, experiment, x, h, unroll)


class ContinuousRollout(NamedTuple):
    """Output of :func:`rollout_continuous` (one initial condition).

    t (N+1,) [s]; x (N+1, 6) states (q1, q2, p1, p2, z, ẑ); u (N+1,) torque [N m].
    """

    t: Array
    x: Array
    u: Array


def rollout_continuous(
    system: System,
    experiment: Experiment,
    x0: Array,
    n_outputs: int,
    output_dt: float = DEFAULT_OUTPUT_DT,
    steps_per_output: int = 10,
) -> ContinuousRollout:
    """Integrate the continuous-time closed loop for n_outputs × output_dt seconds.

    Pure and jit-able with ``n_outputs`` and ``steps_per_output`` static; the
    integrator step is output_dt/steps_per_output (default 0.1 ms). Returns the
    state and torque at every output time, starting with x0.
    """
    h = output_dt / steps_per_output

    def inner(x, _):
        return closed_loop_step(system, experiment, x, h), None

    def outer(x, _):
        x_new, _ = jax.lax.scan(inner, x, None, length=steps_per_output)
        return x_new, x_new

    _, xs = jax.lax.scan(outer, x0, None, length=n_outputs)
    xs = jnp.concatenate([x0[None], xs], axis=0)
    us = jax.vmap(lambda v: closed_loop_torque(system, experiment, v))(xs)
    t = jnp.arange(n_outputs + 1, dtype=xs.dtype) * output_dt
    return ContinuousRollout(t=t, x=xs, u=us)
