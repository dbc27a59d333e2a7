"""The sampled estimate of the domain of attraction: rollouts from many starts.

A start is s = (q1, q2, q̇1, q̇2, z) [rad, rad, rad/s, rad/s, rad] with the observer
at ẑ = 0. From each start the closed loop runs for at most ``duration`` seconds, either
as the sampled twin (encoders, velocity estimate, saturation, ZOH, the exact
observer update; :func:`idapbc_jax.rollout_sampled`) or in continuous time
(the experiment's saturation setting honoured; both through
:func:`idapbc_jax.twin.closed_loop_stepper`). Every sample period Ts the true state is compared with the
equilibrium (qd1, π, 0, 0):

    inside(t) = |q1 − qd1| ≤ tol_angle, |wrap(q2 − π)| ≤ tol_angle,
                |q̇1| ≤ tol_velocity, |q̇2| ≤ tol_velocity

(q2 wrapped to (−π, π]: the controller is 2π-periodic in q2; q1 is not wrapped:
φ is not periodic in q1). The verdict is reached at the first check where one of these holds:

- **converged**: the state has been inside at every check of the last ``window`` seconds; its
  settling time is the last check time at which it was outside (0 if never);
- **failed**: the state left the divergence bound, |wrap(q2 − π)| > fail_angle (the pendulum
  fell below it), |q1 − qd1| > fail_arm or a rate beyond fail_velocity, or it is not finite.

A start with no verdict after ``duration`` failed too (it did not settle in time). Settling
times are NaN where failed; non-finite rollouts are failed, never an error. From the verdict on,
a start's state is frozen: the result does not depend on how long the others run. With
**early exit** (the default) each device works through its share of a chunk as a queue: 256
starts side by side, and every 0.1 s of simulated time each decided start hands its lane to the
next one, so the work is each start's own time to its verdict. The verdicts and settling times are
those of running every start for the whole duration (``early_exit=False``, tested). The states at
the verdict can differ at rounding level (XLA may vectorise the queue's lanes differently from a
full chunk), which the quantised loop can amplify; a verdict at the boundary could then flip.

The rollout carries only these statistics through ``lax.scan`` (no trajectory
is stored), so a chunk of starts costs O(chunk) memory whatever the duration.
:func:`sweep` runs the starts in fixed-size chunks (one compilation), each
sharded over all JAX devices of all processes (``jax.shard_map``, each device working through
its own queue; under ``jax.distributed`` every process runs the same command and
computes its devices' share), and reports progress with an estimate of the time left.
"""

from __future__ import annotations

import math
import time
from collections.abc import Callable
from dataclasses import dataclass
from functools import partial
from typing import Any, NamedTuple

import jax
import jax.numpy as jnp
import numpy as np
from jax import Array
from jax.sharding import Mesh, NamedSharding, PartitionSpec

from idapbc_jax import Experiment, Loop, ParameterError, System, momenta, sample_count, velocities
from idapbc_jax.twin import check_mode, closed_loop_stepper

from ._starts import START_NAMES, equilibrium_start

__all__ = [
    "SweepFidelity",
    "Tolerance",
    "DoaResult",
    "classify_start",
    "sweep",
    "cast_parameters",
    "UNDECIDED",
    "CONVERGED",
    "FAILED",
]

UNDECIDED = 0
"""A start's status while it has no verdict."""
CONVERGED = 1
"""A start's status once it has stayed inside the tolerances for a whole window."""
FAILED = 2
"""A start's status once it has left the divergence bound, or is not finite."""

_BLOCK = 40
"""Samples between the early-exit checks of a chunk (0.1 s at Ts = 2.5 ms; a shorter sweep runs its own length)."""
_LANES = 256
"""Starts a device integrates side by side; a decided start's lane takes the next start of its queue."""


@dataclass(frozen=True)
class SweepFidelity:
    """How finely a sweep integrates the plant: ``integrator`` (a :class:`idapbc_jax.integrate.PlantStep`, or
    its name, one of ``INTEGRATORS``) and ``substeps`` per sample.

    The default is the cheapest setting whose verdicts agree with a 100-sub-step ETDRK4 reference
    on at least 98.5 % of the starts, with the converged fraction inside its statistical error
    (``benchmarks/doa_convergence.py``, BENCHMARKS.md); simulation keeps ETDRK4 at 25.
    """

    integrator: Any = "midpoint"
    substeps: int = 3

    def __post_init__(self) -> None:
        # the experiment's own checks, and the name resolved to its method
        object.__setattr__(
            self, "integrator", Experiment(integrator=self.integrator, substeps=self.substeps).integrator
        )

    def as_dict(self) -> dict[str, Any]:
        """``{"integrator": its name, "substeps": n}``, as result files record it."""
        return {"integrator": self.integrator.name, "substeps": self.substeps}

    def apply(self, experiment: Experiment) -> Experiment:
        """``experiment`` with this integrator and sub-step count."""
        return experiment.replace(integrator=self.integrator, substeps=self.substeps)


@dataclass(frozen=True)
class Tolerance:
    """When a state counts as at the equilibrium, for how long it must stay there, and when it has failed.

    angle [rad] on |q1 − qd1| and |wrap(q2 − π)|; velocity [rad/s] on |q̇1|, |q̇2|;
    window [s]: how long the state must stay inside to converge. The divergence bound (a verdict
    of failed as soon as it is left): fail_angle [rad] on |wrap(q2 − π)| (default π/2: the
    pendulum fell below the horizontal), fail_arm [rad] on |q1 − qd1| (2π), fail_velocity [rad/s]
    on |q̇1|, |q̇2| (50); ``math.inf`` switches a bound off. The defaults are measured
    (BENCHMARKS.md): no start beyond them converged later.
    """

    angle: float = math.radians(3.0)
    velocity: float = 0.5
    window: float = 1.0
    fail_angle: float = math.pi / 2
    fail_arm: float = 2 * math.pi
    fail_velocity: float = 50.0

    def __post_init__(self) -> None:
        for name in ("angle", "velocity", "window"):
            v = getattr(self, name)
            if not (isinstance(v, int | float) and math.isfinite(v) and v > 0):
                raise ParameterError(f"Tolerance.{name} must be a positive finite number, got {v!r}")
        for name, inner in (("fail_angle", "angle"), ("fail_arm", "angle"), ("fail_velocity", "velocity")):
            v = getattr(self, name)
            if not (isinstance(v, int | float) and not math.isnan(v) and v > getattr(self, inner)):
                raise ParameterError(f"Tolerance.{name} must exceed Tolerance.{inner} (or be inf), got {v!r}")

    def limits(self, dtype) -> Array:
        """(tol_angle, tol_velocity, fail_angle, fail_arm, fail_velocity) as one array (traced: no recompilation)."""
        return jnp.asarray([self.angle, self.velocity, self.fail_angle, self.fail_arm, self.fail_velocity], dtype=dtype)

    def window_samples(self, sample_period: float) -> int:
        """The window in whole sample periods (at least 1)."""
        return max(1, int(math.ceil(self.window / sample_period - 1e-9)))


class DoaResult(NamedTuple):
    """Outcome of a sweep over N starts.

    starts (N, 5) as given; converged (N,) bool; settling_time (N,) [s], NaN where
    failed; finite (N,) bool, whether the rollout stayed finite; final_error (N, 4)
    (q1 − qd1, wrap(q2 − π), q̇1, q̇2) when the verdict was reached (at the end if none);
    decided_at (N,) [s] the time of the verdict (the duration where none); seconds: wall time
    of the rollouts; starts_per_second; simulated: the fraction of the sample periods of
    N × duration that were actually run (below 1 by early exit); uncertain (N,) bool or None,
    the starts whose verdict a tiny perturbation flips (:mod:`idapbc_jax.doa._certify`);
    evaluated (N,) bool or None, the starts actually run on a refined grid (the others take the
    verdict of their cell, :mod:`idapbc_jax.doa._refine`).
    """

    starts: np.ndarray
    converged: np.ndarray
    settling_time: np.ndarray
    finite: np.ndarray
    final_error: np.ndarray
    decided_at: np.ndarray
    seconds: float
    starts_per_second: float
    simulated: float = 1.0
    uncertain: np.ndarray | None = None
    evaluated: np.ndarray | None = None

    @property
    def fraction_converged(self) -> float:
        return float(np.mean(self.converged)) if self.converged.size else float("nan")


def cast_parameters(tree, dtype):
    """Every floating leaf of a parameter pytree (System, Experiment) as a ``dtype`` array."""
    return jax.tree_util.tree_map(lambda a: jnp.asarray(a, dtype=dtype), tree)


def _error(experiment: Experiment, system: System, y: Array) -> Array:
    """(q1 − qd1, wrap(q2 − π), q̇1, q̇2) of a plant state y = (q1, q2, p1, p2, ...)."""
    q, p = y[:2], y[2:4]
    dq = velocities(system.rig, q, p)
    e2 = jnp.remainder(q[1], 2 * jnp.pi) - jnp.pi
    return jnp.stack([q[0] - experiment.qd1, e2, dq[0], dq[1]])


class StartCarry(NamedTuple):
    """What a sweep carries for one start from one check to the next: the ``loop``'s own carry
    (a :class:`idapbc_jax.twin.SampledCarry`, or the state in continuous mode), the check
    ``last_outside`` at which the error last left the tolerance, the verdict ``status`` (UNDECIDED,
    CONVERGED or FAILED), the check ``decided`` at which it was reached (n_checks until then),
    whether every state so far was ``finite``, and the ``error`` (4,) at the last active check."""

    loop: Any
    last_outside: Array
    status: Array
    decided: Array
    finite: Array
    error: Array


class StartVerdict(NamedTuple):
    """A start's verdict: ``converged``, the ``settling_time`` [s] (NaN where it did not converge),
    whether the run stayed ``finite``, the ``error`` (4,) (q1 − qd1, wrap(q2 − π) [rad], q̇1, q̇2
    [rad/s]) at the verdict, and ``decided_at`` [s], the time of the verdict."""

    converged: Array
    settling_time: Array
    finite: Array
    error: Array
    decided_at: Array


class _Verdicts(NamedTuple):
    """The per-start pieces of a sweep: init(start) -> carry, step(carry, k) -> carry, finish."""

    init: Callable
    step: Callable
    finish: Callable


def _verdicts(system, experiment, limits: Array, n_window, n_checks: int, mode: Loop) -> _Verdicts:
    ts = experiment.sample_period
    loop = closed_loop_stepper(system, experiment, mode, unroll=True)
    inner = jnp.stack([limits[0], limits[0], limits[1], limits[1]])
    outer = jnp.stack([limits[3], limits[2], limits[4], limits[4]])

    def init(start):
        dtype = start.dtype
        # x0 = (q, M(q)q̇, z, ẑ = 0) in the start's dtype (initial_state would promote to float64)
        x0 = jnp.concatenate([start[:2], momenta(system.rig, start[:2], start[2:4]), start[4:5], jnp.zeros(1, dtype)])
        c = loop.init(x0)
        zero = jnp.zeros((), jnp.int32)
        err = _error(experiment, system, loop.plant(c))
        return StartCarry(c, zero, zero, jnp.full((), n_checks, jnp.int32), jnp.ones((), bool), err)

    def step(carry: StartCarry, k) -> StartCarry:
        c, last_out, status, decided, finite, err = carry
        active = (status == UNDECIDED) & (k < n_checks)
        c_new, _ = loop.step(c, k)
        y = loop.plant(c_new)
        e = _error(experiment, system, y)
        ok = jnp.all(jnp.isfinite(y))
        inside = ok & jnp.all(jnp.abs(e) <= inner)
        out = ~ok | jnp.any(jnp.abs(e) > outer)
        now = k + 1
        last = jnp.where(inside, last_out, now)
        verdict = jnp.where(out, FAILED, jnp.where(inside & (now - last >= n_window), CONVERGED, UNDECIDED))
        keep = lambda new, old: jnp.where(active, new, old)  # noqa: E731
        c = c_new  # the verdict fields below are frozen; the state itself need not be
        return StartCarry(
            c,
            keep(last, last_out),
            keep(verdict.astype(jnp.int32), status),
            jnp.where(active & (verdict != UNDECIDED), now, decided),
            keep(finite & ok, finite),
            keep(e, err),
        )

    def finish(carry: StartCarry) -> StartVerdict:
        converged = carry.status == CONVERGED
        dtype = carry.error.dtype
        settle = jnp.where(converged, carry.last_outside.astype(dtype) * ts, jnp.nan)
        return StartVerdict(converged, settle, carry.finite, carry.error, carry.decided.astype(dtype) * ts)

    return _Verdicts(init, step, finish)


def classify_start(
    system: System,
    experiment: Experiment,
    start: Array,
    n_checks: int,
    tolerance: Tolerance = Tolerance(),
    mode: Loop | str = Loop.SAMPLED,
) -> tuple[Array, Array, Array, Array]:
    """Classify one start s (shape (5,)) as converged or failed within ``n_checks`` sample periods.

    The rule of the module docstring, run for all ``n_checks`` samples (no early exit; the state
    frozen at the verdict). ``n_checks`` and ``mode`` are static.

    **Returns:** (converged, settling_time [s] (NaN where failed), finite, error (4,) at the
    verdict). Batch with :func:`jax.vmap`.
    """
    mode = check_mode(mode)
    limits = tolerance.limits(start.dtype)
    v = _verdicts(system, experiment, limits, tolerance.window_samples(experiment.sample_period), n_checks, mode)
    carry, _ = jax.lax.scan(lambda c, k: (v.step(c, k), None), v.init(start), jnp.arange(n_checks, dtype=jnp.int32))
    return v.finish(carry)[:4]


def _classify_queue(system, experiment, starts, limits, n_window, n_checks, mode, lanes, blk):
    """One device's share of a chunk as a queue: ``lanes`` starts side by side, blocks of ``blk`` samples in
    a ``while_loop``; after each block every decided lane writes its result and takes the next start.

    The lanes stay busy until the queue runs dry, so the work is the sum of the starts' own times
    to a verdict, not the slowest start's time for every start. Each start runs as it would alone.
    """
    v = _verdicts(system, experiment, limits, n_window, n_checks, mode)
    step = jax.vmap(v.step)
    m = starts.shape[0]
    lanes = min(lanes, m)
    carry = jax.vmap(v.init)(starts[:lanes])
    outs = tuple(jnp.zeros((m, *a.shape[1:]), a.dtype) for a in jax.vmap(v.finish)(carry))
    state = (
        jnp.arange(lanes, dtype=jnp.int32),  # the start each lane runs (m: idle)
        carry,
        jnp.zeros(lanes, jnp.int32),  # each lane's sample counter
        jnp.asarray(lanes, jnp.int32),  # the next start of the queue
        outs,
        jnp.zeros((), jnp.int32),  # blocks run
    )

    def block(state):
        idx, carry, k, nxt, outs, blocks = state

        def one(ck, _):
            c, kk = ck
            return (step(c, kk), kk + 1), None

        (carry, k), _ = jax.lax.scan(one, (carry, k), None, length=blk)
        done = (carry.status != UNDECIDED) | (k >= n_checks)
        res = jax.vmap(v.finish)(carry)
        dest = jnp.where(done & (idx < m), idx, m)  # m is out of bounds: dropped
        outs = tuple(o.at[dest].set(r, mode="drop") for o, r in zip(outs, res))
        new = nxt + jnp.cumsum(done, dtype=jnp.int32) - 1
        take = done & (new < m)
        fresh = jax.vmap(v.init)(starts[jnp.clip(new, 0, m - 1)])
        carry = jax.tree_util.tree_map(
            lambda f, c: jnp.where(take.reshape((-1,) + (1,) * (c.ndim - 1)), f, c), fresh, carry
        )
        k = jnp.where(take, 0, k)
        idx = jnp.where(take, new, jnp.where(done, m, idx))
        return idx, carry, k, nxt + jnp.sum(done, dtype=jnp.int32), outs, blocks + 1

    idx, _, _, _, outs, blocks = jax.lax.while_loop(lambda st: jnp.any(st[0] < m), block, state)
    work = (blocks * blk * lanes).astype(outs[-1].dtype) / m  # lane-samples per start
    return (*outs, jnp.full((m,), work))


def _classify_local(system, experiment, starts, limits, n_window, n_checks, mode, early_exit, lanes):
    """One device's share of a chunk: blocks of samples in a ``while_loop`` until all are decided."""
    blk = min(_BLOCK, n_checks)  # a sweep shorter than a block runs only its own samples
    if early_exit:
        return _classify_queue(system, experiment, starts, limits, n_window, n_checks, mode, lanes, blk)
    v = _verdicts(system, experiment, limits, n_window, n_checks, mode)
    step = jax.vmap(v.step, in_axes=(0, None))

    def block(state):
        k0, carry = state
        carry, _ = jax.lax.scan(lambda c, j: (step(c, k0 + j), None), carry, jnp.arange(blk, dtype=jnp.int32))
        return k0 + blk, carry

    def more(state):
        k0, carry = state
        going = k0 < n_checks
        if early_exit:
            going = going & jnp.any(carry.status == UNDECIDED)
        return going

    k_end, carry = jax.lax.while_loop(more, block, (jnp.zeros((), jnp.int32), jax.vmap(v.init)(starts)))
    run = jnp.full(starts.shape[:1], jnp.minimum(k_end, n_checks), jnp.int32)
    return (*jax.vmap(v.finish)(carry), run.astype(starts.dtype))


@partial(jax.jit, static_argnames=("n_checks", "mode", "early_exit", "lanes"))
def _classify_batch(system, experiment, starts, limits, n_window, n_checks, mode, early_exit=True, lanes=_LANES):
    mesh = _mesh()
    spec, rep = PartitionSpec("starts"), PartitionSpec()
    local = jax.shard_map(
        partial(_classify_local, n_checks=n_checks, mode=mode, early_exit=early_exit, lanes=lanes),
        mesh=mesh,
        in_specs=(rep, rep, spec, rep, rep),
        out_specs=spec,
        check_vma=False,
    )
    return local(system, experiment, starts, limits, n_window)


def _mesh() -> Mesh:
    return Mesh(np.array(jax.devices()), ("starts",))


def _gather(x: Array) -> np.ndarray:
    if jax.process_count() == 1:
        return np.asarray(x)
    from jax.experimental import multihost_utils

    return np.asarray(multihost_utils.process_allgather(x, tiled=True))


def sweep(
    system: System,
    experiment: Experiment,
    starts: np.ndarray,
    duration: float,
    tolerance: Tolerance = Tolerance(),
    mode: Loop | str = Loop.SAMPLED,
    chunk_size: int = 16384,
    dtype=None,
    progress: Callable[[int, int, float, float], None] | None = None,
    early_exit: bool = True,
    lanes: int = _LANES,
    fixed_chunk: bool = False,
) -> DoaResult:
    """Classify every start (rows of ``starts``, shape (N, 5)); see the module docstring.

    duration [s] is rounded to whole sample periods and must exceed ``tolerance.window``.
    The starts run in chunks of ``chunk_size`` (rounded up to a multiple of the number of
    devices; the last chunk is padded with starts that are dropped), each chunk
    sharded over ``jax.devices()``. ``dtype``: float64 (default when x64 is on) or float32
    for throughput. ``progress(done, total, elapsed_s, eta_s)`` is called after each chunk.
    ``early_exit=False`` runs every chunk for the whole duration (same verdicts, more work);
    ``lanes``: the starts each device integrates side by side in its queue (early exit);
    ``fixed_chunk``: always ``chunk_size`` starts per chunk (padded), so that calls with different
    numbers of starts share one compiled program (else a short sweep runs a power-of-two chunk).
    Under ``jax.distributed`` every process must call this with the same arguments; all of
    them get the whole result.
    """
    mode = check_mode(mode)
    starts = np.asarray(starts, dtype=float)
    if starts.ndim != 2 or starts.shape[1] != len(START_NAMES):
        raise ParameterError(f"starts must have shape (N, 5) for {START_NAMES}, got {starts.shape}")
    if starts.shape[0] == 0:
        raise ParameterError("no starts to sweep")
    if not np.all(np.isfinite(starts)):
        bad = int(np.argmax(~np.all(np.isfinite(starts), axis=1)))
        raise ParameterError(f"start {bad} is not finite: {starts[bad].tolist()}")
    n_checks = sample_count(duration, experiment.sample_period)
    if n_checks * experiment.sample_period <= tolerance.window:
        raise ParameterError(f"duration {duration:g} s must exceed the window of {tolerance.window:g} s")
    for name, v in (("chunk_size", chunk_size), ("lanes", lanes)):
        if int(v) != v or v < 1:
            raise ParameterError(f"{name} must be a positive whole number, got {v!r}")
    dtype = jnp.dtype(dtype or jnp.asarray(1.0).dtype)
    mesh = _mesh()
    n_dev = mesh.devices.size
    n = starts.shape[0]
    # chunks of a power of two (or chunk_size) starts: few shapes, so few compilations across calls
    chunk = int(
        math.ceil((chunk_size if fixed_chunk else min(chunk_size, 2 ** math.ceil(math.log2(n)))) / n_dev) * n_dev
    )
    n_chunks = int(math.ceil(n / chunk))
    sharding = NamedSharding(mesh, PartitionSpec("starts"))
    replicated = NamedSharding(mesh, PartitionSpec())
    sys_c = jax.device_put(cast_parameters(system, dtype), replicated)
    exp_c = jax.device_put(cast_parameters(experiment, dtype), replicated)
    limits = jax.device_put(tolerance.limits(dtype), replicated)
    n_window = jax.device_put(jnp.asarray(tolerance.window_samples(experiment.sample_period), jnp.int32), replicated)
    pad = np.array([equilibrium_start(experiment)[k] for k in START_NAMES])
    if tolerance.fail_angle < math.pi:  # hanging down: beyond the bound at the first check, so a pad costs one block
        pad[1] = 0.0

    def chunk_array(i):
        rows = starts[i * chunk : (i + 1) * chunk]
        if rows.shape[0] < chunk:
            rows = np.concatenate([rows, np.tile(pad, (chunk - rows.shape[0], 1))])
        rows = rows.astype(dtype)
        return jax.make_array_from_callback(rows.shape, sharding, lambda idx: rows[idx])

    def launch(i):
        return _classify_batch(sys_c, exp_c, chunk_array(i), limits, n_window, n_checks, mode, early_exit, lanes)

    converged = np.zeros(n, bool)
    settle = np.full(n, np.nan)
    finite = np.zeros(n, bool)
    final_error = np.full((n, 4), np.nan)
    decided = np.full(n, np.nan)
    run = np.zeros(n)
    t0 = time.perf_counter()
    pending = launch(0)
    for i in range(n_chunks):
        out = pending
        if i + 1 < n_chunks:  # dispatch the next chunk before waiting for this one
            pending = launch(i + 1)
        lo, hi = i * chunk, min((i + 1) * chunk, n)
        c, s, f, e, d, r = (_gather(a)[: hi - lo] for a in out)
        converged[lo:hi], settle[lo:hi], finite[lo:hi], final_error[lo:hi], decided[lo:hi], run[lo:hi] = (
            c,
            s,
            f,
            e,
            d,
            r,
        )
        if progress is not None:
            elapsed = time.perf_counter() - t0
            progress(hi, n, elapsed, elapsed / hi * (n - hi))
    seconds = time.perf_counter() - t0
    return DoaResult(
        starts=starts,
        converged=converged,
        settling_time=settle,
        finite=finite,
        final_error=final_error,
        decided_at=decided,
        seconds=seconds,
        starts_per_second=n / seconds,
        simulated=float(np.mean(run) / n_checks),
    )
