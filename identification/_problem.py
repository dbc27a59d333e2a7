"""The fit's problem: a log cut into multiple-shooting windows, as data, and the pure functions of it.

:class:`Windows` is a pytree: the model (every parameter at its start or fixed value), each
window's first reading, inputs, readings and start-state estimate are its leaves; the names of
the fitted parameters, the sample period and the sub-steps are its structure. The functions below
take it as ``args`` and are jitted once at module level, so that a program is compiled once per
shape and shared by every stage, restart, test and fit of a process (a new ``jax.jit`` of a bound
method would compile anew each time).

The parameter vector θ (:func:`theta0`) is::

    θ = [global (n_g)] + [per window: q̇0/v_scale (n_j), ζ (1)]

with the positive parameters (:data:`~identification.POSITIVE`) as logarithms, the offset in units
of the start's fc, and the window's bristle state z0 = (fc/σ0)·ζ.

Residual of joint j at sample k of window b, in units of the reading error's std s_j::

    r_bkj = (q_sim,bkj(θ) − q_meas,bkj) / s_j

and, in closed loop, the torque's (u_sim − u_log)/std(u) after each window's positions.
"""

from __future__ import annotations

import functools
import math
from collections.abc import Sequence
from dataclasses import dataclass, field, replace
from typing import Any

import jax
import jax.numpy as jnp
import numpy as np

from idapbc_jax import ParameterError, sample_count

from ._logs import Log
from ._loop import ClosedLoop, LoopData
from ._models import ALL_PARAMETERS, POSITIVE, Model, _pytree
from ._noise import MeasurementNoise, measurement_noise
from ._programs import mean_square, program, strong_leaves
from ._start import SMOOTHING_S, local_velocity

__all__ = [
    "Windows",
    "WindowedLog",
    "noise_of",
    "parameters",
    "split",
    "start_states",
    "simulate",
    "residuals",
    "residuals_finer",
    "loss",
    "jacobian",
    "profile_states",
    "theta0",
    "FreeRunWindows",
    "free_run_theta",
    "free_run_residuals",
    "free_run_jacobian",
]


def noise_of(log: Log, noise: float | Sequence[float] | None = None) -> list[MeasurementNoise]:
    """The reading error of each position column of ``log``: measured, or ``noise`` (one value
    for every joint, or one per joint) when given."""
    if noise is None:
        given: list[float | None] = [None] * log.joints
    elif isinstance(noise, int | float):
        given = [float(noise)] * log.joints
    else:
        given = [float(v) for v in noise]
        if len(given) != log.joints:
            raise ParameterError(f"{len(given)} noise levels for a log of {log.joints} position column(s)")
    return [measurement_noise(log.q[:, j], g) for j, g in enumerate(given)]


_STATIC = {"static": True}


@_pytree
@dataclass(frozen=True)
class Windows:
    """The data of a multiple-shooting problem (``args`` of the functions of this module).

    **Fields** (leaves; nwin windows of W samples, n_j position columns):
    ``model``, every parameter at its start or fixed value; ``q0`` (nwin, n_j) the reading at each
    window's start; ``u`` (nwin, W) the inputs; ``q_meas`` (nwin, W, n_j) the readings after each
    start; ``q_scale`` (n_j,) the reading errors' std; ``v_start`` (nwin, n_j), ``zeta_start``
    (nwin,) the start-state estimates; ``v_scale`` the velocity unit of θ; ``scale`` (n_g,) the
    unit of each non-positive fitted parameter; in closed loop, ``loop`` and ``reference`` (the
    readings, their velocity, the controller's ẑ and its switch, each (nwin, W, ...)) and
    ``u_scale`` (the torque residual's unit); ``free`` (n_g,), 1 for a fitted parameter, 0 for
    one held at the model's value (a stage that holds some parameters then runs the programs of
    the stage that frees them all: the same shapes, compiled once).

    **Structure:** ``names``, the fitted parameters; ``dt`` [s]; ``substeps`` per sample.
    """

    model: Model
    q0: Any
    u: Any
    q_meas: Any
    q_scale: Any
    v_start: Any
    zeta_start: Any
    v_scale: Any
    scale: Any
    loop: ClosedLoop | None = None
    reference: tuple | None = None
    u_scale: Any = 1.0
    free: Any = None
    names: tuple[str, ...] = field(default=(), metadata=_STATIC)
    dt: float = field(default=1e-3, metadata=_STATIC)
    substeps: int = field(default=4, metadata=_STATIC)

    @property
    def nwin(self) -> int:
        return int(self.q_meas.shape[0])

    @property
    def samples(self) -> int:
        """W, the samples per window."""
        return int(self.q_meas.shape[1])

    @property
    def n_joints(self) -> int:
        return int(self.q_meas.shape[2])

    @property
    def state_size(self) -> int:
        """Free start-state components per window: the velocities and ζ."""
        return self.n_joints + 1


def parameters(theta, w: Windows) -> dict[str, Any]:
    """Every parameter of the model at θ: the fitted ones from θ, the others the model's."""
    p = dict(w.model.parameters())
    for i, k in enumerate(w.names):
        v = jnp.exp(theta[i]) if k in POSITIVE else theta[i] * w.scale[i]
        p[k] = v if w.free is None else jnp.where(w.free[i] > 0, v, p[k])
    return p


def split(theta, w: Windows):
    """(parameters, start velocities (nwin, n_j), ζ (nwin,)) of θ."""
    ng, nj = len(w.names), w.n_joints
    s = theta[ng:].reshape(-1, nj + 1)
    return parameters(theta, w), s[:, :nj] * w.v_scale, s[:, nj]


def model_at(theta, w: Windows) -> Model:
    return w.model.with_parameters(**parameters(theta, w))


def start_states(theta, w: Windows):
    """The start states (nwin, n_state) of the windows."""
    p, v0, zeta = split(theta, w)
    z0 = p["fc"] / p["sigma0"] * zeta
    m = w.model.with_parameters(**p)
    return jax.vmap(m.initial_state)(w.q0, v0, z0)


def simulate(theta, w: Windows, unroll: bool = True):
    """(positions (nwin, W, n_j), states (nwin, W, n_state), the closed loop's torque (nwin, W)
    or None in open loop) of every window; ``unroll`` as in :meth:`~identification.Model.sample_step`."""
    m = model_at(theta, w)
    x0 = start_states(theta, w)
    if w.loop is None:
        q, xs = jax.vmap(lambda x, u: m.simulate_window(x, u, w.dt, w.substeps, unroll))(x0, w.u)
        return q, xs, None
    loop = w.loop
    plant = loop.plant_system(m.system.rig, m.friction)  # type: ignore[attr-defined]
    assert w.reference is not None

    def closed(y0, ref, u):
        return loop.simulate_window(plant, m.offset, y0, (*ref, u), w.substeps, unroll)

    return jax.vmap(closed)(x0, w.reference, w.u)


def _residuals(theta, w: Windows, unroll: bool = True):
    q_sim, _, u_sim = simulate(theta, w, unroll)
    r = (q_sim - w.q_meas) / w.q_scale[None, None, :]
    if u_sim is None:
        return r.ravel()
    # window by window: its positions, then its torque (the Jacobian's blocks are per window)
    ru = (u_sim - w.u) / w.u_scale
    return jnp.concatenate([r.reshape(w.nwin, -1), ru], axis=1).ravel()


@program
def residuals(theta, w: Windows):
    """The weighted residuals r(θ) (M,), window by window."""
    return _residuals(theta, w)


@program
def residuals_finer(theta, w: Windows):
    """The residuals with twice the sub-steps (the integrator's shift of the uncertainty)."""
    return _residuals(theta, replace(w, substeps=2 * w.substeps))


def loss(theta, w: Windows):
    """L(θ) = mean(r²), in squared reading-error stds (1: a fit down to the noise); from the
    compiled :func:`residuals`, so it compiles nothing of its own (and traces inside other programs)."""
    return mean_square(residuals(theta, w))


@program
def jacobian(theta, w: Windows):
    """∂r/∂θ (M, P), dense, from n_g + n_j + 1 forward-mode products instead of P.

    A window's residuals depend on the global parameters and on its own start state alone, so
    one tangent that moves component j of every window's state at once gives, in each window's
    rows, that window's column j; the block-diagonal part is then laid out densely.
    """
    ng, nw, ns = len(w.names), w.nwin, w.state_size
    res = functools.partial(_residuals, w=w, unroll=w.model.tangent_unroll)
    if nw == 1:
        return jax.jacfwd(res)(theta)
    eye = jnp.eye(theta.size, dtype=theta.dtype)
    local = jnp.stack([jnp.zeros_like(theta).at[ng + j :: ns].set(1.0) for j in range(ns)])
    tangents = jnp.concatenate([eye[:ng], local])
    cols = jax.vmap(lambda t: jax.jvp(res, (theta,), (t,))[1])(tangents)  # (ng + ns, M)
    blocks = cols[ng:].reshape(ns, nw, -1)  # (ns, nw, rows per window)
    diag = jnp.einsum("jbm,bc->bmcj", blocks, jnp.eye(nw, dtype=theta.dtype))
    return jnp.concatenate([cols[:ng].T, diag.reshape(-1, nw * ns)], axis=1)


def profile_states(theta, w: Windows, steps: int = 4):
    """θ with every window's start state refined by ``steps`` damped Gauss–Newton steps, the
    global parameters held (:class:`~identification.WindowStates`). One program for every
    ``steps`` (a traced count): the first profile and a closed-loop fit's re-profile share it."""
    return _profile_states(theta, w, jnp.asarray(steps, dtype=int))


@program
def _profile_states(theta, w: Windows, steps):
    return _profiled(theta, w, steps)


@program(static_argnames="unroll")
def simulated(theta, w: Windows, unroll: bool = True):
    """:func:`simulate`, compiled."""
    return simulate(theta, w, unroll)


@_pytree
@dataclass(frozen=True)
class FreeRunWindows:
    """The benchmark protocol's free run as a problem in the global parameters g alone: the
    initial state (velocities, ζ) fitted on the first samples (``head``, one window) by ``steps``
    damped Gauss–Newton steps from ``states``, with g held; the whole log (``whole``, one window)
    simulated from it. The residuals are ``whole``'s; their Jacobian with respect to g goes
    through the state fit (forward mode), so the state's dependence on g is in it."""

    head: Windows
    whole: Windows
    states: Any
    steps: int = field(default=12, metadata=_STATIC)


def free_run_theta(g, f: FreeRunWindows):
    """θ of ``f.whole``: g and the initial state fitted on ``f.head`` at g."""
    th = _profiled(jnp.concatenate([g, f.states]), f.head, f.steps)
    _, v0, zeta = split(th, f.head)
    return jnp.concatenate([g, v0[0] / f.whole.v_scale, zeta[:1]])


def _free_run_residuals(g, f: FreeRunWindows):
    return _residuals(free_run_theta(g, f), f.whole)


@program
def free_run_residuals(g, f: FreeRunWindows):
    """The whole log's residuals (M,) from the state fitted on its first samples, at g."""
    return _free_run_residuals(g, f)


@program
def free_run_jacobian(g, f: FreeRunWindows):
    """∂r/∂g (M, n_g), forward mode through the state fit."""
    return jax.jacfwd(_free_run_residuals)(g, f)


def _profiled(theta, w: Windows, steps: int):
    """θ after ``steps`` window-state steps (:class:`~identification.WindowStates`), traceable."""
    from ._solvers import WindowStates

    return WindowStates().run(theta, w, steps)


TINY = float(np.finfo(np.float64).tiny)
"""The least positive value a positive parameter's start takes (log 2.2e-308 = -708)."""


def theta0(w: Windows) -> jnp.ndarray:
    """θ at the model's values and the windows' start-state estimates."""
    p = w.model.parameters()
    # a positive parameter is exp(θ): a value that underflowed to 0 in an earlier run (its θ far
    # below) comes back as the smallest normal number, not as a domain error
    g = [
        math.log(max(float(p[k]), TINY)) if k in POSITIVE else float(p[k]) / float(w.scale[i])
        for i, k in enumerate(w.names)
    ]
    s = np.column_stack([np.asarray(w.v_start) / float(w.v_scale), np.asarray(w.zeta_start)]).ravel()
    return jnp.asarray(np.concatenate([np.asarray(g, dtype=float), s]))


def _tails(segments, w: int) -> list[int]:
    """Samples after the last whole window of ``w`` samples, per (start, end) segment (all of a
    segment shorter than a window)."""
    return [(b - a - 1) % w for a, b in segments]


class WindowedLog:
    """A log cut into windows of W samples (the whole log as one window when ``samples`` says so),
    each from its own start state: the host's side of a problem (the log, its noise, where the
    windows start) beside its data :attr:`args` (:class:`Windows`). ``held``: parameters of
    ``names`` kept at their start values (:attr:`Windows.free`)."""

    def __init__(
        self,
        log: Log,
        model: Model,
        names,
        start: dict[str, float],
        settings,
        noise: Sequence[MeasurementNoise] | None = None,
        samples: int | None = None,
        loop: ClosedLoop | None = None,
        loop_data: LoopData | None = None,
        held: Sequence[str] = (),
    ):
        self.log, self.names, self.settings = log, tuple(names), settings
        nj = model.n_joints
        if log.joints != nj:
            raise ParameterError(
                f"{log.source}: the {model.name} model needs {nj} position column(s), the log has {log.joints}"
            )
        W = samples if samples is not None else max(2, sample_count(settings.window, log.dt))
        # each experiment of a joined log is cut on its own: no window spans two of them
        starts = np.concatenate([a + np.arange((b - a - 1) // W) * W for a, b in log.segments])
        nwin = starts.size
        if nwin < 1:
            raise ParameterError(
                f"{log.source}: the log ({log.t[-1] - log.t[0]:.3g} s) is shorter than one window ({settings.window:g} s)"
            )
        self.W, self.nwin = W, nwin
        self.starts = starts = starts.astype(int)
        self.loop = None if loop is None else loop.for_log(log)
        reference, u_scale = None, 1.0
        if self.loop is not None:  # the controller's state at each window's start, from its replay
            data = loop_data if loop_data is not None else self.loop.prepare(log)
            idx = starts[:, None] + np.arange(W)[None, :]
            # per window and sample: the readings, their velocity, the controller's ẑ, its switch
            reference = tuple(
                jnp.asarray(a) for a in (log.q[idx], data.velocity[idx], data.state[idx, 4], data.compensate[idx])
            )
            u_scale = float(data.torque_std)
        # each joint's residual in units of its reading error's std (weighted least squares)
        self.noise = list(noise) if noise is not None else noise_of(log)
        std = np.array([n.std for n in self.noise])
        span = np.ptp(log.q, axis=0)
        q_scale = np.where(std > 0, std, np.maximum(span, 1e-12) * 1e-6)
        half = max(4, int(round(SMOOTHING_S / log.dt)))
        v0_est, a0_est = local_velocity(log.q, log.dt, starts, half=half, acceleration=True, breaks=log.breaks)
        self.start = dict(start)
        self.fixed = {k: v for k, v in start.items() if k not in self.names}
        if nj == 1:  # the bristle from the force balance at each start: σ0 z = u − J q̈ − fv q̇ − offset
            f = log.u[starts] - start["inertia"] * a0_est[:, 0] - start["fv"] * v0_est[:, 0] - start["offset"]
            zeta0 = np.clip(f / start["fc"], -0.99, 0.99)
        else:  # sliding in the direction of the motion
            zeta0 = 0.9 * np.sign(v0_est[:, 0])
        scale = {k: (abs(start["fc"]) if k == "offset" else 1.0) for k in ALL_PARAMETERS}
        rig = getattr(model, "rig", None)
        if rig is not None:  # b2 in units of a damping ratio of 0.05 (b2 = 2 ζ √(a2 a4); it may be 0)
            scale["b2"] = 0.1 * math.sqrt(float(rig.a2) * float(rig.a4))
        self.args = Windows(
            model=strong_leaves(model.with_parameters(**{k: float(v) for k, v in start.items()})),
            q0=jnp.asarray(log.q[starts]),
            u=jnp.asarray(np.stack([log.u[s : s + W] for s in starts])),
            q_meas=jnp.asarray(np.stack([log.q[s + 1 : s + W + 1] for s in starts])),
            q_scale=jnp.asarray(q_scale),
            v_start=jnp.asarray(v0_est),
            zeta_start=jnp.asarray(zeta0),
            v_scale=jnp.asarray(float(max(np.abs(v0_est).max(), 1e-6))),
            scale=jnp.asarray([scale[k] for k in self.names], dtype=float),
            loop=None if self.loop is None else strong_leaves(self.loop),
            reference=reference,
            u_scale=jnp.asarray(u_scale),
            free=jnp.asarray([0.0 if k in held else 1.0 for k in self.names]),
            names=self.names,
            dt=float(log.dt),
            substeps=int(settings.substeps),
        )

    # the host's views of the module's functions at these windows
    @property
    def nj(self) -> int:
        return self.args.n_joints

    @property
    def model(self) -> Model:
        return self.args.model

    @property
    def q_meas(self):
        return self.args.q_meas

    @property
    def u(self):
        return self.args.u

    @property
    def q_scale(self):
        return self.args.q_scale

    @property
    def reference(self):
        """The closed loop's per-window reference (:attr:`Windows.reference`), or None."""
        return self.args.reference

    @property
    def v_scale(self) -> float:
        return float(self.args.v_scale)

    @property
    def scale(self) -> dict[str, float]:
        return {k: float(s) for k, s in zip(self.names, np.asarray(self.args.scale))}

    def theta0(self):
        return theta0(self.args)

    def params(self, theta) -> dict:
        return parameters(theta, self.args)

    def split(self, theta):
        return split(theta, self.args)

    def model_at(self, theta) -> Model:
        return model_at(theta, self.args)

    def residuals(self, theta):
        return residuals(theta, self.args)

    def loss(self, theta):
        return loss(theta, self.args)

    def jacobian(self, theta):
        return jacobian(theta, self.args)

    def simulate_all(self, theta):
        return simulated(theta, self.args)

    def simulate(self, theta):
        q, xs, _ = simulated(theta, self.args)
        return q, xs

    def window_info(self) -> dict[str, Any]:
        """The windows, for the report: ``count``, ``samples`` each, ``window_s`` [s], and the
        tail of the log after the last whole window, which no window fits: ``dropped_tail_samples``,
        ``dropped_tail_s`` [s]."""
        segments = self.log.segments
        per = [(b - a - 1) // self.W for a, b in segments]
        tails = _tails(segments, self.W)
        out: dict[str, Any] = {
            "count": int(self.nwin),
            "samples": int(self.W),
            "window_s": self.W * self.log.dt,
            "dropped_tail_samples": int(sum(tails)),
            "dropped_tail_s": sum(tails) * self.log.dt,
        }
        if len(segments) > 1:  # the experiments of a joined log, each cut on its own
            out["logs"] = [
                {"source": src, "samples": int(b - a), "windows": int(k), "dropped_tail_samples": int(tail)}
                for src, (a, b), k, tail in zip(self.log.sources, segments, per, tails)
            ]
        return out

    def window_that_fits(self, spread: float = 0.25) -> tuple[int, int] | None:
        """A window within ``spread`` (a fraction) of this one that leaves fewer samples of the log
        out: (its samples, the samples it leaves out), the fewest left out and, among those, the
        closest to this window; ``None`` where none leaves fewer out."""
        segments = self.log.segments
        lo, hi = max(2, math.floor(self.W * (1 - spread))), math.ceil(self.W * (1 + spread))
        best = min(range(lo, hi + 1), key=lambda w: (sum(_tails(segments, w)), abs(w - self.W)))
        left = sum(_tails(segments, best))
        return (best, left) if left < sum(_tails(segments, self.W)) else None

    @property
    def rows_per_window(self) -> int:
        """Residuals per window: W positions of each joint, and W torques in closed loop."""
        return self.W * (self.nj + (1 if self.loop is not None else 0))

    def clusters(self) -> np.ndarray:
        """Cluster index of each residual for the sandwich: its window, or, for one window, its
        block of ``settings.window`` seconds."""
        if self.nwin > 1:
            return np.repeat(np.arange(self.nwin), self.rows_per_window)
        block = max(2, sample_count(self.settings.window, self.log.dt))
        blocks = np.repeat(np.arange(self.W) // block, self.nj)
        if self.loop is not None:
            blocks = np.concatenate([blocks, np.arange(self.W) // block])
        return blocks


def free_run_problem(
    log: Log,
    model: Model,
    names,
    start: dict[str, float],
    settings,
    noise: Sequence[MeasurementNoise],
    state_samples: int = 20,
    steps: int = 12,
    loop: ClosedLoop | None = None,
    loop_data: LoopData | None = None,
) -> tuple[FreeRunWindows, WindowedLog]:
    """The protocol's free run of ``log`` as a problem in ``names`` (:class:`FreeRunWindows`), and
    the whole log's :class:`WindowedLog` (for the summary: its θ is :func:`free_run_theta`'s)."""
    head_log = log._replace(t=log.t[: state_samples + 1], q=log.q[: state_samples + 1], u=log.u[: state_samples + 1])
    # the loop's replay is indexed within each window: the whole log's serves the head too
    head = WindowedLog(
        head_log, model, names, start, settings, noise, samples=state_samples, loop=loop, loop_data=loop_data
    )
    whole = WindowedLog(
        log, model, names, start, settings, noise, samples=log.t.size - 1, loop=loop, loop_data=loop_data
    )
    ng = len(tuple(names))
    problem = FreeRunWindows(head.args, whole.args, head.theta0()[ng:], steps)
    return problem, whole
