"""High-level simulation: one start, either mode, as a table of named columns.

This is the layer the command line and the notebooks use. The pure, batched
building block is :func:`idapbc_jax.rollout`.
"""

from __future__ import annotations

import math
import warnings
from functools import partial
from typing import NamedTuple

import jax
import jax.numpy as jnp
import numpy as np
from jax import Array

from ._certificate import hd_total
from ._closed_loop import closed_loop_torque, initial_state
from ._furuta_design import admissible_q2_halfwidth
from ._integrate import DEFAULT_OUTPUT_DT
from ._params import Experiment, ParameterError, System
from ._plant import velocities
from ._rollout import Loop, check_mode, rollout, sample_count

__all__ = ["TABLE_COLUMNS", "LoopVerdict", "LoopWarning", "loop_verdict", "simulate", "trajectory_columns"]

TABLE_COLUMNS = ("t", "q1", "q2", "dq1", "dq2", "u", "z", "z_hat", "Hd")
"""Columns of a simulated table: t [s], q1, q2 [rad], dq1, dq2 [rad/s], u [N m], z, ẑ [rad], Hd_total [J]."""


@jax.jit
def trajectory_columns(system: System, experiment: Experiment, t: Array, x: Array, u: Array) -> dict:
    """The columns of :data:`TABLE_COLUMNS` from states x (N, 6) and torques u (N,)."""
    dq = jax.vmap(lambda v: velocities(system.rig, v[:2], v[2:4]))(x)
    hd = jax.vmap(lambda v: hd_total(system, experiment, v))(x)
    return {
        "t": t,
        "q1": x[:, 0],
        "q2": x[:, 1],
        "dq1": dq[:, 0],
        "dq2": dq[:, 1],
        "u": u,
        "z": x[:, 4],
        "z_hat": x[:, 5],
        "Hd": hd,
    }


def table_with_voltage(system: System, columns: dict) -> dict[str, np.ndarray]:
    """``columns`` as numpy arrays, with a :class:`~idapbc_jax.Motor` also ``"V"``, the driver's voltage u/g [V]."""
    cols = {k: np.asarray(v) for k, v in columns.items()}
    if system.motor is not None:
        cols["V"] = cols["u"] / float(system.motor.torque_per_volt)
    return cols


class LoopWarning(UserWarning):
    """The simulated closed loop did not do what the controller is for (:class:`LoopVerdict`)."""


UPRIGHT_TOL = math.radians(20.0)
"""[rad] The pendulum counts as upright at the end when |q2 − π| (wrapped) stays below this over
the last second (the paper's uncompensated limit cycle is 5.7° peak to peak)."""


class LoopVerdict(NamedTuple):
    """How the pendulum did in a simulated closed loop.

    ``fell``: it went below the horizontal, |q2 − π| > π/2 (wrapped), at some sample (first at
    ``fell_at_s``); ``left_strip``: |q2 − π| reached the half-width of the interval where Md ≻ 0
    (``strip_halfwidth_rad``, the interval the stability proof needs) at some sample (first at
    ``left_strip_at_s``); ``upright_at_end``: |q2 − π| < :data:`UPRIGHT_TOL` over the last second
    (or the last tenth of a shorter run); ``max_deviation_rad``: the largest |q2 − π|;
    ``finite``: every state finite.
    """

    fell: bool
    fell_at_s: float | None
    left_strip: bool
    left_strip_at_s: float | None
    upright_at_end: bool
    max_deviation_rad: float
    strip_halfwidth_rad: float
    finite: bool

    @property
    def ok(self) -> bool:
        """The pendulum stayed in the strip and is upright at the end."""
        return self.finite and not self.fell and not self.left_strip and self.upright_at_end

    def messages(self) -> list[str]:
        """One line for each thing that went wrong (none when :attr:`ok`)."""
        out = []
        if not self.finite:
            out.append("the simulation diverged (a non-finite state)")
        if self.fell:
            out.append(f"the pendulum fell: below the horizontal from t = {self.fell_at_s:.4g} s")
        if self.left_strip and not self.fell:
            out.append(
                f"the pendulum left the interval where Md > 0 (|q2 - pi| >= {self.strip_halfwidth_rad:.4g} rad) "
                f"from t = {self.left_strip_at_s:.4g} s, where the stability proof does not hold"
            )
        if self.finite and not self.fell and not self.upright_at_end:
            out.append(f"the pendulum is not upright at the end (|q2 - pi| above {math.degrees(UPRIGHT_TOL):.0f} deg)")
        return out

    def as_dict(self) -> dict:
        return {**self._asdict(), "ok": self.ok}


def loop_verdict(system: System, table: dict) -> LoopVerdict:
    """The :class:`LoopVerdict` of a simulated table (the columns ``t`` [s] and ``q2`` [rad] of
    :func:`simulate`), judged against the strip of ``system``'s rig and gains."""
    t = np.asarray(table["t"], dtype=float)
    q2 = np.asarray(table["q2"], dtype=float)
    finite = bool(np.all(np.isfinite(q2)))
    dev = np.abs(np.remainder(np.where(np.isfinite(q2), q2, 0.0), 2 * math.pi) - math.pi)  # |q2 - pi| wrapped
    half = float(admissible_q2_halfwidth(system.rig, system.gains))

    def first(mask: np.ndarray) -> float | None:
        return float(t[int(np.argmax(mask))]) if mask.any() else None

    span = t[-1] - t[0] if t.size > 1 else 0.0
    tail = t >= t[-1] - min(1.0, 0.1 * span) if t.size else np.zeros(0, bool)
    fell_at, strip_at = first(dev > math.pi / 2), first(dev >= half)
    return LoopVerdict(
        fell=fell_at is not None,
        fell_at_s=fell_at,
        left_strip=strip_at is not None,
        left_strip_at_s=strip_at,
        upright_at_end=bool(finite and t.size and np.all(dev[tail] < UPRIGHT_TOL)),
        max_deviation_rad=float(dev.max()) if dev.size else 0.0,
        strip_halfwidth_rad=half,
        finite=finite,
    )


@partial(jax.jit, static_argnums=(3, 4))
def _table(system, experiment, x0, n, mode, key):
    r = rollout(system, experiment, x0, n, mode, key=key)
    t, x, u = r.t, r.x, r.u
    if mode is Loop.CONTINUOUS:  # the output grid closes at t = duration
        t = jnp.append(t, n * experiment.sample_period)
        x = jnp.concatenate([x, r.x_final[None]])
        u = jnp.append(u, closed_loop_torque(system, experiment, r.x_final))
    return trajectory_columns(system, experiment, t, x, u)


def simulate(
    system: System,
    experiment: Experiment,
    x0,
    duration: float,
    mode: Loop | str = Loop.SAMPLED,
    *,
    key: Array | None = None,
    output_dt: float = DEFAULT_OUTPUT_DT,
    check: bool = True,
) -> dict[str, np.ndarray]:
    """Simulate one start and return the columns of :data:`TABLE_COLUMNS` as numpy arrays.

    **Arguments:**
    - ``x0``: (q1, q2, dq1, dq2) [rad, rad/s], optionally followed by z and ẑ;
    - ``mode``: :attr:`~idapbc_jax.Loop.SAMPLED` (or ``"sampled"``), one row per sample Ts;
      :attr:`~idapbc_jax.Loop.CONTINUOUS` (``"continuous"``), one row per ``output_dt``
      [s] (default 1 ms), the integrator step staying Ts/substeps (rounded to divide output_dt);
    - ``check``: judge the run (:func:`loop_verdict`) and warn (:class:`LoopWarning`) when the
      pendulum fell, left the interval where Md ≻ 0 or is not upright at the end.

    **Returns:** {column: array} (with a :class:`~idapbc_jax.Motor`, also ``"V"``, the driver's
    voltage u/g [V]; u is then the torque command g·V, of which the arm feels u − b q̇1), t_k = k·dt for k < N = round(duration/dt) (sampled: the torque
    of row k is held over [t_k, t_k + Ts)), and in continuous mode also k = N (t = duration).
    """
    mode = check_mode(mode)
    x0 = np.asarray(x0, dtype=float)
    if x0.shape not in ((4,), (5,), (6,)):
        raise ParameterError(f"x0 needs 4 values (q1, q2, dq1, dq2), optionally z and z_hat; got {x0.size}")
    if not np.all(np.isfinite(x0)):
        raise ParameterError(f"x0 must be finite, got {x0.tolist()}")
    state = initial_state(system.rig, *x0)
    if mode is Loop.CONTINUOUS:  # the output grid: Ts has no other meaning in continuous time
        h = experiment.sample_period / experiment.substeps
        experiment = experiment.replace(sample_period=output_dt, substeps=sample_count(output_dt, h))
    n = sample_count(duration, experiment.sample_period)
    cols = table_with_voltage(system, _table(system, experiment, state, n, mode, key))
    if check:
        for msg in loop_verdict(system, cols).messages():
            warnings.warn(msg, LoopWarning, stacklevel=2)
    return cols
