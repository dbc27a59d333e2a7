"""The sampled estimate of the domain of attraction: rollouts from many starts.

A start is s = (q1, q2, q̇1, q̇2, z) [rad, rad, rad/s, rad/s, rad] with the observer
at ẑ = 0. From each start the closed loop runs for ``duration`` seconds, either
as the sampled twin (encoders, velocity estimate, saturation, ZOH, the exact
observer update; :func:`idapbc_jax.rollout_sampled`) or in continuous time
(the experiment's saturation setting honoured; both through
:func:`idapbc_jax.twin.closed_loop_stepper`). Every sample period Ts the true state is compared with the
equilibrium (qd1, π, 0, 0):

    inside(t) = |q1 − qd1| ≤ tol_angle, |wrap(q2 − π)| ≤ tol_angle,
                |q̇1| ≤ tol_velocity, |q̇2| ≤ tol_velocity

(q2 wrapped to (−π, π]: the controller is 2π-periodic in q2; q1 is not wrapped:
φ is not periodic in q1). The settling time is the last check time at which the
state was outside (0 if never), and the start **converged** if every state was
finite and it settled at least ``window`` seconds before the end, i.e. it is
inside at the end and stayed inside over the final window. Non-finite rollouts
are failed (their settling time is NaN), never an error.

The rollout carries only these statistics through ``lax.scan`` (no trajectory
is stored), so a chunk of starts costs O(chunk) memory whatever the duration.
:func:`sweep` runs the starts in fixed-size chunks (one compilation), each
sharded over all JAX devices of all processes (``jax.sharding``; under
``jax.distributed`` every process runs the same command and computes its
devices' share), and reports progress with an estimate of the time left.
"""

from __future__ import annotations

import math
import time
from collections.abc import Callable
from dataclasses import dataclass
from functools import partial
from typing import NamedTuple

import jax
import jax.numpy as jnp
import numpy as np
from jax import Array
from jax.sharding import Mesh, NamedSharding, PartitionSpec

from idapbc_jax import Experiment, ParameterError, System, momenta, sample_count, velocities
from idapbc_jax.twin import check_mode, closed_loop_stepper

from ._starts import START_NAMES, equilibrium_start

__all__ = ["Tolerance", "DoaResult", "classify_start", "sweep", "cast_parameters"]


@dataclass(frozen=True)
class Tolerance:
    """When a state counts as at the equilibrium, and for how long it must stay there.

    angle [rad] on |q1 − qd1| and |wrap(q2 − π)|; velocity [rad/s] on |q̇1|, |q̇2|;
    window [s]: the final stretch of the rollout over which the state must stay inside.
    """

    angle: float = math.radians(3.0)
    velocity: float = 0.5
    window: float = 1.0

    def __post_init__(self) -> None:
        for name in ("angle", "velocity", "window"):
            v = getattr(self, name)
            if not (isinstance(v, int | float) and math.isfinite(v) and v > 0):
                raise ParameterError(f"Tolerance.{name} must be a positive finite number, got {v!r}")


class DoaResult(NamedTuple):
    """Outcome of a sweep over N starts.

    starts (N, 5) as given; converged (N,) bool; settling_time (N,) [s], NaN where
    failed; finite (N,) bool, whether the rollout stayed finite; final_error (N, 4)
    (q1 − qd1, wrap(q2 − π), q̇1, q̇2) at the end; seconds: wall time of the
    rollouts; starts_per_second.
    """

    starts: np.ndarray
    converged: np.ndarray
    settling_time: np.ndarray
    finite: np.ndarray
    final_error: np.ndarray
    seconds: float
    starts_per_second: float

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


def classify_start(
    system: System,
    experiment: Experiment,
    start: Array,
    n_checks: int,
    tolerance: Array,
    mode: str = "sampled",
) -> tuple[Array, Array, Array, Array]:
    """Classify one start s (shape (5,)) as converged or failed over ``n_checks`` sample periods.

    **Arguments:** ``tolerance`` = (tol_angle [rad], tol_velocity [rad/s], window [s]) as an array
    (traced, so changing it does not recompile); ``n_checks`` and ``mode`` are static.

    **Returns:** (converged, settling_time [s] (NaN where failed), finite, final_error (4,)), see
    the module docstring. Batch with :func:`jax.vmap`.
    """
    check_mode(mode)
    ts = experiment.sample_period
    dtype = start.dtype
    # x0 = (q, M(q)q̇, z, ẑ = 0) in the start's dtype (initial_state would promote to float64)
    x0 = jnp.concatenate([start[:2], momenta(system.rig, start[:2], start[2:4]), start[4:5], jnp.zeros(1, dtype)])
    tol_angle, tol_velocity, window = tolerance[0], tolerance[1], tolerance[2]
    limits = jnp.stack([tol_angle, tol_angle, tol_velocity, tol_velocity])
    loop = closed_loop_stepper(system, experiment, mode, unroll=True)

    def body(carry, k):
        c, last_out, finite = carry
        c, _ = loop.step(c, k)
        y = loop.plant(c)
        err = _error(experiment, system, y)
        ok = jnp.all(jnp.isfinite(y))
        inside = ok & jnp.all(jnp.abs(err) <= limits)
        t = (k + 1).astype(dtype) * ts
        return (c, jnp.where(inside, last_out, t), finite & ok), None

    carry = (loop.init(x0), jnp.zeros((), dtype), jnp.ones((), bool))
    (c, last_out, finite), _ = jax.lax.scan(body, carry, jnp.arange(n_checks))
    duration = n_checks * ts
    converged = finite & (last_out <= duration - window)
    settle = jnp.where(converged, last_out, jnp.nan)
    return converged, settle, finite, _error(experiment, system, loop.plant(c))


@partial(jax.jit, static_argnames=("n_checks", "mode"))
def _classify_batch(system, experiment, starts, n_checks, tolerance, mode):
    return jax.vmap(lambda s: classify_start(system, experiment, s, n_checks, tolerance, mode))(starts)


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
    mode: str = "sampled",
    chunk_size: int = 4096,
    dtype=None,
    progress: Callable[[int, int, float, float], None] | None = None,
) -> DoaResult:
    """Classify every start (rows of ``starts``, shape (N, 5)); see the module docstring.

    duration [s] is rounded to whole sample periods and must exceed ``tolerance.window``.
    The starts run in chunks of ``chunk_size`` (rounded up to a multiple of the number of
    devices; the last chunk is padded with equilibrium starts that are dropped), each chunk
    sharded over ``jax.devices()``. ``dtype``: float64 (default when x64 is on) or float32
    for throughput. ``progress(done, total, elapsed_s, eta_s)`` is called after each chunk.
    Under ``jax.distributed`` every process must call this with the same arguments; all of
    them get the whole result.
    """
    check_mode(mode)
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
        raise ParameterError(f"duration {duration:g} s must exceed the final window of {tolerance.window:g} s")
    if int(chunk_size) != chunk_size or chunk_size < 1:
        raise ParameterError(f"chunk_size must be a positive whole number, got {chunk_size!r}")
    dtype = jnp.dtype(dtype or jnp.asarray(1.0).dtype)
    mesh = _mesh()
    n_dev = mesh.devices.size
    n = starts.shape[0]
    chunk = int(math.ceil(min(chunk_size, n) / n_dev) * n_dev)
    n_chunks = int(math.ceil(n / chunk))
    sharding = NamedSharding(mesh, PartitionSpec("starts"))
    replicated = NamedSharding(mesh, PartitionSpec())
    sys_c = jax.device_put(cast_parameters(system, dtype), replicated)
    exp_c = jax.device_put(cast_parameters(experiment, dtype), replicated)
    tol = jax.device_put(jnp.asarray([tolerance.angle, tolerance.velocity, tolerance.window], dtype=dtype), replicated)
    pad = np.array([equilibrium_start(experiment)[k] for k in START_NAMES])

    def chunk_array(i):
        rows = starts[i * chunk : (i + 1) * chunk]
        if rows.shape[0] < chunk:
            rows = np.concatenate([rows, np.tile(pad, (chunk - rows.shape[0], 1))])
        rows = rows.astype(dtype)
        return jax.make_array_from_callback(rows.shape, sharding, lambda idx: rows[idx])

    converged = np.zeros(n, bool)
    settle = np.full(n, np.nan)
    finite = np.zeros(n, bool)
    final_error = np.full((n, 4), np.nan)
    t0 = time.perf_counter()
    pending = _classify_batch(sys_c, exp_c, chunk_array(0), n_checks, tol, mode)
    for i in range(n_chunks):
        out = pending
        if i + 1 < n_chunks:  # dispatch the next chunk before waiting for this one
            pending = _classify_batch(sys_c, exp_c, chunk_array(i + 1), n_checks, tol, mode)
        lo, hi = i * chunk, min((i + 1) * chunk, n)
        c, s, f, e = (_gather(a) for a in out)
        converged[lo:hi], settle[lo:hi], finite[lo:hi], final_error[lo:hi] = (
            c[: hi - lo],
            s[: hi - lo],
            f[: hi - lo],
            e[: hi - lo],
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
        seconds=seconds,
        starts_per_second=n / seconds,
    )
