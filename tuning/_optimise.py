"""Gain tuning with optax through the batched, checkpointed rollout."""

from __future__ import annotations

import math
import sys
import time
from collections.abc import Callable
from dataclasses import dataclass, field

import jax
import jax.numpy as jnp
import optax

from idapbc_jax import GAIN_NAMES, Dahl, Experiment, Gains, Rig, System, sample_count
from idapbc_jax.certificate import certified_reach
from idapbc_jax.programs import cached_jit
from idapbc_jax.twin import check_mode

from ._constraints import GainConstraints, GainMap, constraint_margins, satisfies
from ._objective import (
    CostWeights,
    ReachTolerance,
    SensorDraws,
    batch_cost,
    friction_draws,
    rig_draws,
    sampled_reach,
    sensor_draws,
)

__all__ = ["CUTOFF_RANGE", "TuneSettings", "TuneResult", "tune"]


@dataclass(frozen=True)
class TuneSettings:
    """Options of :func:`tune`.

    steps: optimiser iterations; learning_rate: Adam's step on θ (log-gains, logits);
    horizon: seconds per rollout; mode: "sampled" or "continuous"; fixed: gains kept as they are;
    constraints: δ / half-width and margin (see :mod:`tuning._constraints`); weights: cost terms;
    robust_spread: relative spread (σ0, fc, fv) of plant friction draws, or None; robust_rig_spread:
    relative spread of the plant rig's masses and inertias (each a_i within it, :func:`rig_draws`),
    or None; robust_noise: the highest position-noise std of the drawn encoders [rad] (arm,
    pendulum; one number for both), or None; robust_jitter: the highest drawn sample-period
    jitter [fraction of Ts], or None (sensor draws, :func:`sensor_draws`: from the experiment's own
    levels up to these); robust_draws: how many plant draws (friction, rig and sensors paired); robust_aggregate: "mean"
    over the draws, the worst draw ("max") or the mean of the worst ⌈robust_cvar_alpha·K⌉ ("cvar"); seed: of the plant draws and the dither; dither: train
    on the twin with the encoders'
    rounding replaced by one count of uniform noise (the gradient of rounding is zero, so the
    cost of quantisation noise, which grows with kv, would be invisible; the result is always
    evaluated on the exact twin); reach_weight: w of the certified-reach term −w·log(A/A0), A the
    (q2, q̇2) area of the Lyapunov estimate L_V(c*) (:func:`idapbc_jax.certificate.certified_reach`)
    and A0 its value at the initial gains (0: accuracy alone); sampled_reach_weight: w of the
    sampled-reach term −w·log(S/S0), S the smooth converged fraction of the wide-box ``reach_starts``
    of :func:`tune` over ``sampled_reach_horizon`` [s] (:func:`sampled_reach`, its tolerance
    ``reach_tolerance``) and S0 its value at the initial gains (0: off; on the nominal plant,
    not over the robust draws); tune_cutoff: also tune the corner of
    the ``"filtered"`` velocity estimator, within (CUTOFF_RANGE[0], CUTOFF_RANGE[1]·π/Ts), by a
    logistic of a free parameter; max_backtracks: halvings of a step that would leave the
    admissible set (only needed when k3 is fixed).
    """

    steps: int = 15
    learning_rate: float = 0.05
    horizon: float = 5.0
    mode: str = "sampled"
    fixed: tuple[str, ...] = ()
    constraints: GainConstraints = GainConstraints()
    weights: CostWeights = CostWeights()
    robust_spread: tuple[float, float, float] | None = None
    robust_rig_spread: float | None = None
    robust_noise: tuple[float, float] | float | None = None
    robust_jitter: float | None = None
    robust_draws: int = 3
    robust_aggregate: str = "mean"
    robust_cvar_alpha: float = 0.5
    reach_weight: float = 0.0
    sampled_reach_weight: float = 0.0
    sampled_reach_horizon: float = 4.0
    reach_tolerance: ReachTolerance = ReachTolerance()
    tune_cutoff: bool = False
    seed: int = 0
    dither: bool = True
    max_backtracks: int = 30


CUTOFF_RANGE = (1.0, 0.9)
"""The tunable velocity-filter corner: from 1 rad/s to 0.9 of the Nyquist frequency π/Ts [rad/s]."""


@dataclass
class TuneResult:
    """``initial``/``tuned`` gains (and, with ``tune_cutoff``, the velocity filter's corner [rad/s]),
    the history of every iteration and the step of the tuned iterate."""

    initial: Gains
    tuned: Gains
    history: list[dict] = field(default_factory=list)
    best_step: int = 0
    initial_velocity_cutoff: float | None = None
    velocity_cutoff: float | None = None


class _CutoffMap:
    """c = lo + (hi − lo)·σ(φ): the velocity filter's corner from a free parameter, inside (lo, hi)."""

    def __init__(self, experiment: Experiment):
        self.lo, self.hi = CUTOFF_RANGE[0], CUTOFF_RANGE[1] * math.pi / experiment.sample_period
        c0 = float(experiment.velocity_cutoff)
        if not self.lo < c0 < self.hi:
            raise ValueError(f"velocity_cutoff {c0:g} rad/s must lie in ({self.lo:g}, {self.hi:g}) to be tuned")
        r = (c0 - self.lo) / (self.hi - self.lo)
        self.phi0 = math.log(r / (1 - r))

    def cutoff(self, phi):
        return self.lo + (self.hi - self.lo) * jax.nn.sigmoid(phi)


def training_twin(experiment: Experiment, mode: str, dither: bool, seed: int):
    """(experiment, key) to train on: in the sampled twin with encoders and ``dither``, their rounding
    replaced by one count of uniform noise driven by PRNGKey(seed); else the experiment itself, no key."""
    if mode == "sampled" and dither and (experiment.counts_arm or experiment.counts_pendulum):
        return experiment.replace(quantization="dither"), jax.random.PRNGKey(seed)
    return experiment, None


def admissible_step(theta, updates, admissible: Callable[..., bool], max_backtracks: int):
    """theta + updates, the step halved until ``admissible`` holds (at most ``max_backtracks`` times);
    theta itself if no shortened step is admissible."""
    for _ in range(max_backtracks):
        new = theta + updates
        if admissible(new):
            return new
        updates = 0.5 * updates
    return theta


def tune(
    system: System,
    experiment: Experiment,
    starts,
    settings: TuneSettings = TuneSettings(),
    progress: Callable[[str], None] | None = None,
    reach_starts=None,
) -> TuneResult:
    """Minimise the batch cost over the free gains; every iterate is admissible.

    **Arguments:** ``starts`` (B, 6) the training starts of the tracking cost; ``reach_starts``
    (R, 6) those of the sampled-reach term (a wide box, e.g. :data:`REACH_RANGES`; needed when
    ``settings.sampled_reach_weight`` > 0).

    Returns the initial gains, the gains of the iterate with the lowest training cost, and the
    history (cost, gains, constraint margins, the smooth sampled reach where it is a term, seconds
    per iteration).
    """
    check_mode(settings.mode)
    if not settings.steps >= 1:
        raise ValueError(f"steps must be >= 1, got {settings.steps}")
    if progress is None:

        def progress(msg):
            print(msg, file=sys.stderr, flush=True)

    gmap = GainMap(system.rig, system.gains, settings.constraints, settings.fixed)
    n = sample_count(settings.horizon, experiment.sample_period)
    frictions: Dahl | None = None
    rigs: Rig | None = None
    if settings.robust_spread is not None:
        frictions = friction_draws(system.friction, settings.robust_spread, settings.robust_draws, settings.seed)
    if settings.robust_rig_spread is not None:
        rigs = rig_draws(system.rig, settings.robust_rig_spread, settings.robust_draws, settings.seed)

    train_exp, key = training_twin(experiment, settings.mode, settings.dither, settings.seed)
    sensors: SensorDraws | None = None
    if settings.robust_noise is not None or settings.robust_jitter is not None:
        if settings.mode != "sampled":
            raise ValueError("sensor draws (noise, jitter) need the sampled twin (mode='sampled')")
        sensors = sensor_draws(
            experiment, settings.robust_noise, settings.robust_jitter, settings.robust_draws, settings.seed
        )
        key = jax.random.PRNGKey(settings.seed) if key is None else key

    cmap = None
    if settings.tune_cutoff:
        if settings.mode != "sampled" or experiment.velocity_estimator != "filtered":
            raise ValueError("tune_cutoff needs the sampled twin with the 'filtered' velocity estimator")
        cmap = _CutoffMap(experiment)

    def split(theta):
        if cmap is None:
            return gmap.gains(theta), train_exp
        return gmap.gains(theta[:-1]), train_exp.replace(velocity_cutoff=cmap.cutoff(theta[-1]))

    if not settings.reach_weight >= 0:
        raise ValueError(f"reach_weight must be >= 0, got {settings.reach_weight}")
    area0 = float(certified_reach(system, experiment).area) if settings.reach_weight > 0 else 1.0
    if not settings.sampled_reach_weight >= 0:
        raise ValueError(f"sampled_reach_weight must be >= 0, got {settings.sampled_reach_weight}")
    smooth_reach = None
    if settings.sampled_reach_weight > 0:
        if reach_starts is None:
            raise ValueError("sampled_reach_weight > 0 needs the wide-box reach_starts")
        if settings.mode != "sampled":
            raise ValueError("the sampled-reach term needs the sampled twin (mode='sampled')")
        n_reach = sample_count(settings.sampled_reach_horizon, experiment.sample_period)
        reach_key = None if key is None else jax.random.fold_in(key, 2)

        def smooth_reach(s, e):
            return sampled_reach(s, e, reach_starts, n_reach, settings.reach_tolerance, key=reach_key, remat=True)[0]

        reach_s0 = float(jax.jit(smooth_reach)(system, train_exp))
        if not reach_s0 > 0:
            raise ValueError(
                "no reach start comes near the equilibrium with the initial gains: the reach box is too wide"
            )

    def objective(theta):
        g, e = split(theta)
        s = system.replace(gains=g)
        reach = 0.0
        if settings.reach_weight > 0:
            reach = -settings.reach_weight * jnp.log(certified_reach(s, experiment).area / area0)
        smooth = jnp.nan
        if smooth_reach is not None:
            smooth = smooth_reach(s, e)
            reach = reach - settings.sampled_reach_weight * jnp.log(smooth / reach_s0)
        return reach + batch_cost(
            s,
            e,
            starts,
            n,
            settings.weights,
            settings.mode,
            frictions,
            remat=True,
            key=key,
            aggregate=settings.robust_aggregate,
            rigs=rigs,
            cvar_alpha=settings.robust_cvar_alpha,
            sensors=sensors,
        ), smooth

    area = jax.jit(lambda g: certified_reach(system.replace(gains=g), experiment).area)

    # everything the objective closes over is computed from these
    value_and_grad = cached_jit(
        "tune-objective",
        jax.value_and_grad(objective, has_aux=True),
        key=(system, experiment, starts, settings, reach_starts),
    )
    opt = optax.apply_if_finite(optax.adam(settings.learning_rate), max_consecutive_errors=1000)
    theta = jnp.asarray(gmap.initial_theta())
    if cmap is not None:
        theta = jnp.append(theta, cmap.phi0)
    with jax.numpy_dtype_promotion("standard"):  # optax mixes int32 counters and floats
        state = opt.init(theta)
    c0 = None if cmap is None else float(experiment.velocity_cutoff)
    result = TuneResult(initial=system.gains, tuned=system.gains, initial_velocity_cutoff=c0, velocity_cutoff=c0)
    best = math.inf
    for it in range(settings.steps + 1):
        t0 = time.perf_counter()
        (cost, smooth), grad = value_and_grad(theta)
        cost = float(cost)
        gains, e = split(theta)
        entry = {"iteration": it, "cost": cost, **gains.as_dict()}
        if cmap is not None:
            entry["velocity_cutoff"] = float(e.velocity_cutoff)
        if settings.reach_weight > 0:
            entry["certified_area"] = float(area(gains))
        if smooth_reach is not None:
            entry["sampled_reach"] = float(smooth)
        entry.update({f"margin_{k}": v for k, v in constraint_margins(system.rig, gains, settings.constraints).items()})
        if math.isfinite(cost) and cost < best:
            best, result.tuned, result.best_step = cost, gains, it
            if cmap is not None:
                result.velocity_cutoff = entry["velocity_cutoff"]
        if it < settings.steps:
            with jax.numpy_dtype_promotion("standard"):
                updates, state = opt.update(grad, state, theta)
            theta = admissible_step(
                theta,
                updates,
                lambda th: satisfies(system.rig, split(th)[0], settings.constraints),
                settings.max_backtracks,
            )
        entry["seconds"] = time.perf_counter() - t0
        result.history.append(entry)
        # the first iteration compiles: the time left is estimated from the later ones
        later = [h["seconds"] for h in result.history[1:]] or [entry["seconds"]]
        left = (settings.steps - it) * sum(later) / len(later)
        progress(
            f"iter {it:4d}/{settings.steps}  cost {cost:.6g}  "
            + " ".join(f"{k}={entry[k]:.4g}" for k in GAIN_NAMES)
            + f"  ({entry['seconds']:.1f} s, ~{left:.0f} s left)"
        )
    # make the returned gains plain floats
    result.tuned = Gains(**result.tuned.as_dict())
    return result
