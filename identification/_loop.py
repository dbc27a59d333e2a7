"""Closed-loop identification: a log recorded under a known controller, fitted by simulating the
sampled loop.

On a rig that runs under its controller (the Furuta pendulum upright under IDA-PBC), the torque
of the log is not an input chosen in advance: it is the controller's answer to the readings.
Driving the open-loop plant with it diverges within a fraction of a second, because the upright
pendulum is unstable. :class:`ClosedLoop` closes the simulated loop with the rig's controller:
every sample the plant, whose friction and inertia are the ones being fitted, gets the logged
torque plus the controller's answer to how far the simulation has strayed from the measurement
(:meth:`ClosedLoop.simulate_window`). The simulation therefore stays near the measurement, and
both the logged positions and the logged torque are matched:

    r = [(q_sim − q_meas)/σ_q ;  (u_sim − u_meas)/σ_u]

with σ_q each encoder's reading error and σ_u the torque's (:func:`torque_noise`).

Why not the controller on re-quantised simulated readings alone: measured on twin logs of the
paper's rig (4 096-count pendulum encoder, backward differences), the torque then chatters
between the limits on one-count flips that a simulation cannot place where the rig had them; the
loss is piecewise constant in the parameters and the fit stalled 11-57 % from the truth
(BENCHMARKS.md, "Closed-loop identification").

The controller is a function of its readings alone, so replaying it on the logged readings
(:func:`idapbc_jax.twin.replay_controller`) gives, at every sample, the state it held (its observer
ẑ among it). The replay also checks the controller's settings: its torque must reproduce the
logged one. Where compensation was switched part-way through the log (the paper's experiment: off,
then on), the switch is read from the log, sample by sample, as the one of u_es + u_di and
u_es + u_di + u_fric nearer the logged torque.
"""

from __future__ import annotations

import math
from dataclasses import dataclass, field
from typing import Any

import jax
import jax.numpy as jnp
import numpy as np
from jax import Array

from idapbc_jax import Experiment, ParameterError, System, control_torque, momenta, velocities
from idapbc_jax.twin import plant_sample_step, replay_controller

from ._logs import Log
from ._models import _pytree
from ._noise import measurement_noise
from ._start import SMOOTHING_S, local_velocity

__all__ = ["ClosedLoop", "LoopData", "torque_noise", "REPLAY_TOLERANCE", "FEEDBACK"]

REPLAY_TOLERANCE = 0.05
"""The largest RMS difference between the replayed and the logged torque, as a fraction of the
logged torque's RMS, with which a log is fitted in closed loop (larger: the controller's settings
are not those the rig ran with)."""


FEEDBACK = 0.1
"""The default fraction α of the controller's gain that closes the simulated loop on its deviation
(:class:`ClosedLoop`), chosen by measurement (BENCHMARKS.md)."""


def torque_noise(u: np.ndarray) -> float:
    """σ_u [N m], the std of the torque's error against a simulation of the loop.

    The logged torque is the controller's answer to readings that carry the encoders' error, so it
    carries that error through the velocity estimate: a white-noise level, measured like that of a
    position column (:func:`~identification.measurement_noise`, from high-order differences; its grid step/√12 if the
    logged torque lies on a grid). It is floored at 1e-4 of the torque's RMS, so that a noiseless
    log cannot weigh the torque without bound.
    """
    n = measurement_noise(np.asarray(u, dtype=float))
    rms = float(np.sqrt(np.mean(np.square(u)))) if np.size(u) else 0.0
    return max(n.std, 1e-4 * rms, 1e-12)


def _read_switch(u: np.ndarray, u_on: np.ndarray, u_off: np.ndarray) -> np.ndarray:
    """The compensation's switch (N,) at each sample: 1 where the torque with compensation is the
    nearer to the logged one. Where the two agree (u_fric = 0, or both saturated at one limit) the
    sample cannot tell, and it keeps the switch of the last sample that could (the first such
    sample's, before it); with no such sample at all, on."""
    tie = np.abs(u_on - u_off) <= 1e-9 * (1.0 + np.abs(u))
    decided = np.abs(u_on - u) <= np.abs(u_off - u)
    idx = np.where(~tie, np.arange(u.size), -1)
    last = np.maximum.accumulate(idx)
    if last.max() < 0:
        return np.ones(u.size)
    first = int(np.argmax(~tie))
    return decided[np.where(last >= 0, last, first)].astype(float)


@dataclass(frozen=True)
class LoopData:
    """What :meth:`ClosedLoop.prepare` reads from a log, once.

    **Fields:** ``state`` (N, 5): the controller's state before its update at each sample (q_prev
    (2), v_filt (2), ẑ), from the replay; ``compensate`` (N,): the compensation's switch (0 or 1)
    at each sample, read from the log (:func:`_read_switch`); ``u_replay`` (N,): the replayed torque [N m];
    ``mismatch``: RMS(u_replay − u)/RMS(u); ``torque_std``: σ_u [N m]; ``velocity`` (N, 2): the
    readings' velocity by a local quadratic fit [rad/s] (the reference the controller's feedback
    measures the simulation's deviation from).
    """

    state: np.ndarray
    compensate: np.ndarray
    u_replay: np.ndarray
    mismatch: float
    torque_std: float
    velocity: np.ndarray

    def summary(self, log: Log) -> dict[str, Any]:
        """The compensation schedule and the replay's agreement, for the report."""
        c = self.compensate
        switches = [float(log.t[i]) for i in np.nonzero(np.diff(c) != 0)[0] + 1]
        return {
            "compensation_on_fraction": float(c.mean()),
            "compensation_switches_s": switches,
            "replay_torque_mismatch": self.mismatch,
            "torque_std": self.torque_std,
        }


@_pytree
@dataclass(frozen=True)
class ClosedLoop:
    """The controller a log was recorded under: its gains, qd1, encoders, velocity estimator,
    observer, torque limit (``experiment``) and the rig and friction it computes with
    (``system.controller_rig``, ``system.controller_friction``: what the controller believes, fixed;
    the plant's friction and inertia are what a fit finds).

    The log's sample period is the controller's Ts (the experiment's ``sample_period`` is replaced
    by it). ``feedback`` α scales the controller's answer to the simulation's deviation
    (:meth:`simulate_window`): 1 is the controller's full gain; the default 0.1 was chosen by
    measurement (BENCHMARKS.md, "Closed-loop identification"). ``velocity_feedback``: whether that
    answer also sees the deviation of the velocity from the readings' (a local quadratic fit of
    quantised, noisy readings). By default it does not: the controller is given the simulation's
    own velocity in both of its terms, so only the positions' deviation is fed back. Simulated from
    the true plant's true states, the velocity's reference put 57 times the squared arm error of the
    positions' alone into the simulation (α = 0.1; BENCHMARKS.md).
    """

    system: System
    experiment: Experiment
    feedback: float = field(default=FEEDBACK, metadata={"static": True})
    velocity_feedback: bool = field(default=False, metadata={"static": True})

    def for_log(self, log: Log) -> ClosedLoop:
        """This loop with the controller's Ts set to the log's sample period."""
        return ClosedLoop(
            self.system,
            self.experiment.replace(sample_period=float(log.dt)),
            self.feedback,
            self.velocity_feedback,
        )

    def describe(self) -> dict[str, Any]:
        """The controller's settings, for the report."""
        e = self.experiment
        return {
            "loop": "closed",
            "gains": self.system.gains.as_dict(),
            "qd1": float(e.qd1),
            "sample_period": float(e.sample_period),
            "counts_arm": e.counts_arm,
            "counts_pendulum": e.counts_pendulum,
            "velocity_estimator": e.velocity_estimator.name,
            "observer": e.observer.name,
            "compensation": e.compensation,
            "saturate": e.saturate,
            "torque_limit": float(e.torque_limit),
            "controller_friction": {
                k: float(getattr(self.system.controller_friction, k)) for k in ("sigma0", "fc", "fv")
            },
            "feedback": self.feedback,
            "feedback_is": "the fraction of the controller's gain acting on the simulation's deviation from the "
            "readings, added to the logged torque",
            "velocity_feedback": self.velocity_feedback,
        }

    def prepare(self, log: Log, zhat0: float = 0.0) -> LoopData:
        """Replay the controller on the log's readings (:class:`LoopData`).

        Raises ``ValueError`` when the log is not of the Furuta rig (2 position columns), when the
        ``velocity_estimator`` is ``"exact"`` (not replayable), or when even the better of the
        compensation on and off leaves the replayed torque more than :data:`REPLAY_TOLERANCE` of
        its RMS from the logged one (the controller's settings are not the rig's).
        """
        if log.joints != 2:
            raise ParameterError(f"{log.source}: closed-loop identification needs the Furuta log's q1 and q2")
        if self.experiment.velocity_estimator.needs_true_velocity:
            raise ParameterError(
                f"the {self.experiment.velocity_estimator.name!r} velocity estimator cannot be replayed from a log: "
                "choose backward or filtered"
            )
        loop = self.for_log(log)
        q = jnp.asarray(log.q)
        n = q.shape[0]
        replay = jax.jit(replay_controller)
        on = replay(loop.system, loop.experiment, q, zhat0, jnp.ones(n))
        u, u_on = np.asarray(log.u, dtype=float), np.asarray(on.u)
        if loop.experiment.compensation:
            u_off = np.asarray(replay(loop.system, loop.experiment, q, zhat0, jnp.zeros(n)).u)
            comp = _read_switch(u, u_on, u_off)
        else:  # u_fric is left out whatever the switch
            u_off, comp = u_on, np.zeros(n)
        u_rep = np.where(comp > 0, u_on, u_off)
        rms = float(np.sqrt(np.mean(u**2)))
        mismatch = float(np.sqrt(np.mean((u_rep - u) ** 2)) / rms) if rms > 0 else math.inf
        if not mismatch <= REPLAY_TOLERANCE:
            raise ParameterError(
                f"{log.source}: the controller of the configuration does not reproduce the logged torque (RMS "
                f"difference {100 * mismatch:.3g} % of the torque's RMS, tolerance {100 * REPLAY_TOLERANCE:g} %): "
                "give the gains, qd1, encoder counts, velocity estimator and observer the rig ran with (--config)"
            )
        s = on.state
        state = np.column_stack([np.asarray(s.q_prev), np.asarray(s.v_filt), np.asarray(s.zhat)])
        half = max(4, int(round(SMOOTHING_S / log.dt)))
        velocity = local_velocity(np.asarray(log.q), log.dt, np.arange(n), half=half)
        return LoopData(state, comp, u_rep, mismatch, torque_noise(u), velocity)

    def plant_system(self, rig, friction) -> System:
        """The simulated closed loop's system: the plant moves by ``rig`` and ``friction`` (the
        model's), the controller computes with its own rig and friction and its gains."""
        return self.system.with_plant(rig, friction)

    def simulate_window(
        self,
        plant: System,
        offset,
        y0: Array,
        reference: tuple[Array, Array, Array, Array, Array],
        substeps: int,
        unroll: bool = True,
    ) -> tuple[Array, Array, Array]:
        """The sampled loop over one window, the controller closing it on the deviation.

        Every sample the plant gets the logged torque plus the controller's answer to how far the
        simulated state has moved from the measured one,

            u_k = sat(u_k^log + α [C(q_k, p̂_k) − C(q_k^ref, p̂_k^ref)]),

        C the IDA-PBC law with its compensation (:func:`idapbc_jax.control_torque`, unsaturated,
        with the ẑ and the switch the rig's controller had at k), p̂ = M̂(q) q̇ with the controller's
        M̂, α = ``feedback``; the reference is the log's readings q^ref and, with
        ``velocity_feedback``, a local quadratic fit of their velocity (p̂^ref = M̂(q^ref) q̇^ref);
        without it (the default), the simulation's own velocity (p̂^ref = M̂(q^ref) q̇_k).
        Where the simulation follows the measurement the plant gets the torque the rig got, with
        the chatter its encoders' noise put in it; where it strays, the controller's own feedback
        brings it back, as on the rig, and what it takes shows in the torque residual. Smooth in
        the parameters (no rounding inside), unlike a loop closed on simulated, re-quantised readings.

        **Arguments:** ``plant`` (:meth:`plant_system`); ``offset``, the input offset the plant
        sees (u − offset drives it); ``y0`` (5,), the plant state (q1, q2, p1, p2, z) at the
        window's first sample; ``reference``: per sample (W, ...) the readings q^ref (2), their
        velocity (2), the controller's ẑ, the compensation's switch and the logged torque;
        ``substeps`` of the plant per sample; ``unroll``, the ETDRK4 stages written out or in a
        scan (:meth:`~identification.Model.sample_step`).

        **Returns:** (positions (W, 2) and plant states (W, 5) at the W samples after y0, the
        torque (W,) applied from y0 on).
        """
        exp = self.experiment.replace(substeps=substeps)
        free = exp.replace(saturate=False)
        ctrl_rig = plant.controller_rig

        def step(y, inp):
            q_r, v_r, zh, c, u_log = inp
            v_sim = velocities(plant.rig, y[:2], y[2:4])
            p_sim = momenta(ctrl_rig, y[:2], v_sim)
            # the readings' velocity carries their quantisation through a derivative: by default
            # the deviation is the positions' alone (the simulation's velocity on both sides)
            p_ref = momenta(ctrl_rig, q_r, v_r if self.velocity_feedback else v_sim)
            du = control_torque(plant, free, y[:2], p_sim, zh, c) - control_torque(plant, free, q_r, p_ref, zh, c)
            u = u_log + self.feedback * du
            if exp.saturate:
                limit = plant.torque_limit(exp)
                u = jnp.clip(u, -limit, limit)
            y_new = plant_sample_step(plant, exp, y, u - offset, unroll=unroll)
            return y_new, (y_new, u)

        _, (ys, us) = jax.lax.scan(step, y0, reference)
        return ys[:, :2], ys, us
