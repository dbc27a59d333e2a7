"""Gain tuning as problem, solver and result: :class:`TuneSettings` (what is minimised, over which
plants, by which optimiser), :func:`tune` (Adam through the batched, checkpointed rollout, the one
driver of :mod:`tuning._descent`) and :class:`TuneResult` (the gains, the history and, once judged
by :func:`tuning.evaluate`, the held-out numbers; ``to_json``/``from_json`` are the schema of
``idapbc tune``'s result.json)."""

from __future__ import annotations

import dataclasses
import functools
import json
import math
import sys
from collections.abc import Callable, Mapping
from dataclasses import dataclass
from pathlib import Path
from typing import Any, NamedTuple

import jax
import jax.numpy as jnp

from idapbc_jax import GAIN_NAMES, Experiment, Gains, Loop, ParameterError, System, sample_count
from idapbc_jax.certificate import certified_reach
from idapbc_jax.doa import SweepFidelity
from idapbc_jax.io import experiment_with
from idapbc_jax.programs import cached_jit, program_cache_dir
from idapbc_jax.twin import Dither, check_mode

from ._constraints import GainConstraints, GainMap, constraint_margins, satisfies
from ._descent import OptimiserSettings, descend
from ._objective import CostWeights, ReachTolerance, batch_cost, sampled_reach
from ._plants import Aggregate, Mean, PlantEnsemble, PlantSpread, draw_plants, stream_key

__all__ = [
    "CUTOFF_RANGE",
    "ObjectiveSettings",
    "Robustness",
    "TuneSettings",
    "TuneResult",
    "TRAINING_SCHEME",
    "training_experiment",
    "training_twin",
    "tune",
]

CUTOFF_RANGE = (1.0, 0.9)
"""The tunable velocity-filter corner: from 1 rad/s to 0.9 of the Nyquist frequency π/Ts [rad/s]."""


TRAINING_SCHEME = SweepFidelity()
"""The plant scheme tuning trains on by default (integrator and sub-steps per sample): the sweep's,
midpoint x 3.
Chosen by measurement (BENCHMARKS.md, "Gradient cost"): of ETDRK4 x 25 (the exact twin), ETDRK4
x 5 and midpoint x 3, the cheapest, whose tuned gains judged in the exact twin did as well as
those trained on the exact twin itself (mean -44.5 % against -35.6 % of Table I's held-out cost
over four seeds, within +4.2 % of them on every seed) at a seventh of the time per tune."""


@dataclass(frozen=True)
class ObjectiveSettings:
    """What is minimised (see :mod:`tuning._objective`).

    **Fields:** ``horizon`` [s] per rollout; ``mode`` the :class:`idapbc_jax.Loop` (or its name,
    ``"sampled"`` or ``"continuous"``); ``weights`` the
    cost terms; ``dither``: train on the twin with the encoders' rounding replaced by one count of
    uniform noise (the gradient of rounding is zero, so the cost of quantisation noise, which grows
    with kv, would be invisible; results are judged on the exact twin); ``reach_weight`` w of the
    certified-reach term −w·log(A/A0), A the (q2, q̇2) area of L_V(c*)
    (:func:`idapbc_jax.certificate.certified_reach`) and A0 its value at the initial gains;
    ``sampled_reach_weight`` w of the sampled-reach term −w·log(S/S0), S the smooth converged
    fraction of the wide-box reach starts over ``sampled_reach_horizon`` [s]
    (:func:`tuning.sampled_reach`, its tolerance ``reach_tolerance``), on the nominal plant;
    ``tune_cutoff``: also tune the corner of the ``"filtered"`` velocity estimator within
    (CUTOFF_RANGE[0], CUTOFF_RANGE[1]·π/Ts), by a logistic of a free parameter; ``training`` the
    plant scheme of the twin trained on, a :class:`idapbc_jax.doa.SweepFidelity` (integrator and
    sub-steps per sample; default :data:`TRAINING_SCHEME`), or None to train on the experiment
    given as it is; the experiment
    given is what the certificate and the held-out judgement use (:func:`training_experiment`).
    """

    horizon: float = 5.0
    mode: Loop = Loop.SAMPLED
    weights: CostWeights = CostWeights()
    dither: bool = True
    reach_weight: float = 0.0
    sampled_reach_weight: float = 0.0
    sampled_reach_horizon: float = 4.0
    reach_tolerance: ReachTolerance = ReachTolerance()
    tune_cutoff: bool = False
    training: SweepFidelity | None = TRAINING_SCHEME

    def __post_init__(self) -> None:
        object.__setattr__(self, "mode", check_mode(self.mode))
        if self.training is not None and not isinstance(self.training, SweepFidelity):
            raise ParameterError(f"training must be an idapbc_jax.doa.SweepFidelity or None, got {self.training!r}")
        for name in ("horizon", "sampled_reach_horizon"):
            v = getattr(self, name)
            if not (math.isfinite(v) and v > 0):
                raise ParameterError(f"{name} must be > 0 [s], got {v}")
        for name in ("reach_weight", "sampled_reach_weight"):
            v = getattr(self, name)
            if not (math.isfinite(v) and v >= 0):
                raise ParameterError(f"{name} must be >= 0, got {v}")
        if self.sampled_reach_weight > 0 and self.mode is not Loop.SAMPLED:
            raise ParameterError("the sampled-reach term needs the sampled twin (mode 'sampled')")
        if self.tune_cutoff and self.mode is not Loop.SAMPLED:
            raise ParameterError("tune_cutoff needs the sampled twin with the 'filtered' velocity estimator")

    def describe(self) -> dict:
        return {
            "horizon_s": self.horizon,
            "mode": self.mode.value,
            "weights": self.weights._asdict(),
            "dither": self.dither,
            "reach_weight": self.reach_weight,
            "sampled_reach_weight": self.sampled_reach_weight,
            "sampled_reach_horizon_s": self.sampled_reach_horizon,
            "reach_tolerance": self.reach_tolerance._asdict(),
            "tune_cutoff": self.tune_cutoff,
            "training": None if self.training is None else self.training.as_dict(),
        }


@dataclass(frozen=True)
class Robustness:
    """Over which plants the tracking cost is taken: ``spread`` (a :class:`tuning.PlantSpread`, or
    None: the nominal plant only) and how its K draws are combined, ``aggregate``
    (:class:`tuning.Mean`, :class:`tuning.Worst` or :class:`tuning.CVaR`)."""

    spread: PlantSpread | None = None
    aggregate: Aggregate = Mean()

    def __post_init__(self) -> None:
        if not isinstance(self.aggregate, Aggregate):
            raise ParameterError(f"aggregate must be a tuning.Mean(), Worst() or CVaR(alpha), got {self.aggregate!r}")

    def describe(self) -> dict:
        return {"spread": None if self.spread is None else self.spread.describe(), **self.aggregate.describe()}


@dataclass(frozen=True)
class TuneSettings:
    """Options of :func:`tune`: ``optimiser`` (:class:`tuning.OptimiserSettings`), ``objective``
    (:class:`tuning.ObjectiveSettings`), ``robustness`` (:class:`tuning.Robustness`),
    ``constraints`` the admissible set (δ or a half-width, margin: :mod:`tuning._constraints`),
    ``fixed`` gains kept as they are, ``seed`` the one seed of every random stream (the plant
    draws, the dither, the noise: :func:`tuning.stream_seed`)."""

    optimiser: OptimiserSettings = OptimiserSettings()
    objective: ObjectiveSettings = ObjectiveSettings()
    robustness: Robustness = Robustness()
    constraints: GainConstraints = GainConstraints()
    fixed: tuple[str, ...] = ()
    seed: int = 0

    def __post_init__(self) -> None:
        object.__setattr__(self, "fixed", tuple(self.fixed))
        for name in self.fixed:
            if name not in GAIN_NAMES:
                raise ParameterError(f"unknown gain {name!r} to fix; the gains are {', '.join(GAIN_NAMES)}")
        spread = self.robustness.spread
        if spread is not None and spread.sensors and self.objective.mode is not Loop.SAMPLED:
            raise ParameterError("sensor draws (noise, jitter) need the sampled twin (mode 'sampled')")

    def check(self, system: System, experiment: Experiment, gains: bool = True) -> None:
        """Refuse (:class:`ParameterError`, one line) what cannot be tuned from ``system``'s gains on
        ``experiment``: initial gains outside the admissible set (or within its margin; not checked
        with ``gains=False``, for gains still to be designed), a tuned corner without the filtered
        estimator or outside CUTOFF_RANGE, sensor ceilings below its own levels."""
        try:
            if gains:
                GainMap(system.rig, system.gains, self.constraints, self.fixed)
        except ParameterError:
            raise
        except ValueError as e:
            raise ParameterError(str(e)) from None
        if self.objective.tune_cutoff:
            _CutoffMap(experiment)
        if self.robustness.spread is not None:
            self.robustness.spread.check(experiment, self.objective.mode)

    def describe(self) -> dict:
        """The settings as plain values, for result.json."""
        return {
            "optimiser": self.optimiser.describe(),
            "objective": self.objective.describe(),
            "robustness": self.robustness.describe(),
            "constraints": self.constraints._asdict(),
            "fixed": list(self.fixed),
            "seed": self.seed,
        }


@jax.tree_util.register_pytree_node_class
class _CutoffMap:
    """c = lo + (hi − lo)·σ(φ): the velocity filter's corner from a free parameter, inside (lo, hi)
    (a pytree of lo and hi, so that one compiled objective serves every sample period)."""

    def __init__(self, experiment: Experiment):
        if not experiment.velocity_estimator.uses_cutoff:
            raise ParameterError("tune_cutoff needs the sampled twin with the 'filtered' velocity estimator")
        self.lo, self.hi = CUTOFF_RANGE[0], CUTOFF_RANGE[1] * math.pi / experiment.sample_period
        c0 = float(experiment.velocity_estimator.cutoff)
        if not self.lo < c0 < self.hi:
            raise ParameterError(f"velocity_cutoff {c0:g} rad/s must lie in ({self.lo:g}, {self.hi:g}) to be tuned")
        r = (c0 - self.lo) / (self.hi - self.lo)
        self.phi0 = math.log(r / (1 - r))

    def cutoff(self, phi):
        return self.lo + (self.hi - self.lo) * jax.nn.sigmoid(phi)

    def tree_flatten(self):
        return (self.lo, self.hi, self.phi0), None

    @classmethod
    def tree_unflatten(cls, aux, children):
        obj = object.__new__(cls)
        obj.lo, obj.hi, obj.phi0 = children
        return obj


def training_experiment(experiment: Experiment, objective: ObjectiveSettings) -> Experiment:
    """``experiment`` with the plant scheme of ``objective.training`` (integrator, sub-steps), or
    unchanged where that is None: everything else (rig, encoders, noise, Ts) as given."""
    return experiment if objective.training is None else objective.training.apply(experiment)


def training_twin(experiment: Experiment, objective: ObjectiveSettings, seed: int):
    """(experiment, key) to train on: :func:`training_experiment`, and in the sampled twin with
    encoders and ``objective.dither``, their rounding replaced by one count of uniform noise driven
    by the ``dither`` stream of ``seed``; else no key."""
    experiment = training_experiment(experiment, objective)
    if objective.mode is Loop.SAMPLED and objective.dither and (experiment.counts_arm or experiment.counts_pendulum):
        return experiment.replace(quantization=Dither()), stream_key(seed, "dither")
    return experiment, None


# ---------------------------------------------------------------------------------------------
# the result and its file

RESULT_KIND = "tune"
"""The ``result`` field of a tune result file (result.json of ``idapbc tune``)."""


def _gains(doc: Any, where: str) -> Gains:
    if not isinstance(doc, Mapping) or any(k not in doc for k in GAIN_NAMES):
        raise ParameterError(f"{where} must give the gains {', '.join(GAIN_NAMES)}")
    return Gains(**{k: float(doc[k]) for k in GAIN_NAMES})


@dataclass(frozen=True)
class TuneResult:
    """What :func:`tune` found, and (after :func:`tuning.evaluate`) how it did on held-out data.

    **Fields:** ``initial``/``tuned`` gains; ``history`` one dict per iteration (cost, gains,
    constraint margins, the certified area or smooth reach where they are terms, seconds);
    ``best_step`` the iteration of ``tuned``; ``initial_velocity_cutoff``/``velocity_cutoff`` the
    velocity filter's corner [rad/s] with ``tune_cutoff`` (else None); ``seed`` the one seed and
    ``streams`` the names of the random streams drawn from it; ``settings`` the settings as plain
    values; ``evaluation`` the held-out numbers of :func:`tuning.evaluate` (``cost``,
    ``held_out_plants``, ``sampled_reach``, ``certified``, ``margins``), or None.
    """

    initial: Gains
    tuned: Gains
    history: tuple[Mapping[str, Any], ...] = ()
    best_step: int = 0
    initial_velocity_cutoff: float | None = None
    velocity_cutoff: float | None = None
    seed: int = 0
    streams: tuple[str, ...] = ()
    settings: Mapping[str, Any] | None = None
    evaluation: Mapping[str, Any] | None = None

    def replace(self, **changes) -> TuneResult:
        return dataclasses.replace(self, **changes)

    def experiment(self, experiment: Experiment, label: str = "tuned") -> Experiment:
        """``experiment`` as the ``label`` ("initial" or "tuned") gains run on it: with the tuned
        velocity filter corner, where one was tuned."""
        if label == "tuned" and self.velocity_cutoff is not None:
            return experiment_with(experiment, {"velocity_cutoff": self.velocity_cutoff}, "the tuned corner")
        return experiment

    def gain_sets(self) -> tuple[tuple[str, Gains], tuple[str, Gains]]:
        return (("initial", self.initial), ("tuned", self.tuned))

    def to_json(self) -> dict:
        """The result as result.json holds it (plain JSON values; the file's other keys, ``config``,
        ``provenance``, ``warnings``, ``units``, are the command line's)."""
        out: dict[str, Any] = {
            "result": RESULT_KIND,
            "gains": {"initial": self.initial.as_dict(), "tuned": self.tuned.as_dict()},
            "best_iteration": int(self.best_step),
            "seeds": {"seed": self.seed, "streams": list(self.streams)},
        }
        if self.velocity_cutoff is not None:
            out["velocity_cutoff"] = {"initial": self.initial_velocity_cutoff, "tuned": self.velocity_cutoff}
        out.update(self.evaluation or {})
        if self.settings is not None:
            out["settings"] = dict(self.settings)
        out["history"] = [dict(h) for h in self.history]
        return out

    @classmethod
    def from_json(cls, source: Mapping[str, Any] | str | Path) -> TuneResult:
        """The result of a result.json of ``idapbc tune`` (a path, or the parsed dict); anything else
        (an identify result, a config, another command's file) is refused in one line
        (:class:`ParameterError`)."""
        where = "the tune result"
        if isinstance(source, (str, Path)):
            where = str(source)
            try:
                doc = json.loads(Path(source).read_text())
            except (OSError, json.JSONDecodeError) as e:
                raise ParameterError(f"{where}: cannot read as JSON ({e})") from None
        else:
            doc = source
        if not isinstance(doc, Mapping):
            raise ParameterError(f"{where}: not a tune result (not a JSON object)")
        kind = doc.get("result")
        command = (doc.get("provenance") or {}).get("command") if isinstance(doc.get("provenance"), Mapping) else None
        gains = doc.get("gains")
        if "params" in doc:
            raise ParameterError(f"{where}: an identify result (friction params), not a tune result: no tuned gains")
        if kind not in (None, RESULT_KIND) or (command not in (None, "tune")):
            raise ParameterError(f"{where}: a result of {kind or command}, not of tune: no tuned gains")
        if not (isinstance(gains, Mapping) and "tuned" in gains and "initial" in gains):
            raise ParameterError(f"{where}: not a tune result: no gains.initial and gains.tuned")
        vc = doc.get("velocity_cutoff") or {}
        seeds = doc.get("seeds") or {}
        evaluation = {k: doc[k] for k in _EVALUATION_KEYS if k in doc}
        return cls(
            initial=_gains(gains["initial"], f"{where}: gains.initial"),
            tuned=_gains(gains["tuned"], f"{where}: gains.tuned"),
            history=tuple(doc.get("history", ())),
            best_step=int(doc.get("best_iteration", 0)),
            initial_velocity_cutoff=vc.get("initial"),
            velocity_cutoff=vc.get("tuned"),
            seed=int(seeds.get("seed", 0)),
            streams=tuple(seeds.get("streams", ())),
            settings=doc.get("settings"),
            evaluation=evaluation or None,
        )


_EVALUATION_KEYS = ("cost", "held_out_plants", "sampled_reach", "certified", "margins")


# ---------------------------------------------------------------------------------------------
# the problem and its solution


def _robust_plants(system, experiment, settings: TuneSettings) -> PlantEnsemble | None:
    spread = settings.robustness.spread
    return None if spread is None else draw_plants(settings.seed, system, experiment, spread)


@dataclass(frozen=True)
class _Program:
    """The static part of the objective: what its compiled program depends on besides shapes.

    **Fields:** ``n`` samples per rollout; ``mode``; ``weights``; ``aggregate``; ``certified``
    whether the certified-reach term is on; ``n_reach`` the sampled-reach term's samples (None:
    off) and its ``tolerance``."""

    n: int
    mode: Loop
    weights: CostWeights
    aggregate: Aggregate
    certified: bool
    n_reach: int | None
    tolerance: ReachTolerance


jax.tree_util.register_static(_Program)


class _ObjectiveArgs(NamedTuple):
    """The data of one tuning problem, passed to the objective's program as its argument (a pytree:
    everything but ``program`` and the structure is a leaf, so the same shapes reuse one program).

    **Fields:** ``system`` the nominal loop; ``experiment`` the twin trained on;
    ``certificate_experiment`` the one the certified reach is taken on; ``starts`` (B, 6);
    ``ensemble`` the K plant draws or None; ``key`` the twin's PRNG key or None; ``gains`` the
    :class:`GainMap`; ``cutoff`` the corner's map or None; ``reach_weight``, ``area0`` [rad²/s]
    the certified term's weight and initial area; ``sampled_reach_weight``, ``reach_s0`` the
    sampled term's weight and initial smooth reach, ``reach_starts`` (R, 6), ``reach_key``."""

    program: _Program
    system: System
    experiment: Experiment
    certificate_experiment: Experiment
    starts: Any
    ensemble: PlantEnsemble | None
    key: Any
    gains: GainMap
    cutoff: _CutoffMap | None
    reach_weight: float
    area0: float
    sampled_reach_weight: float
    reach_s0: float
    reach_starts: Any
    reach_key: Any


def _split(theta, a: _ObjectiveArgs) -> tuple[Gains, Experiment]:
    """θ → (gains, the training twin with the tuned corner where it is tuned)."""
    if a.cutoff is None:
        return a.gains.gains(theta), a.experiment
    estimator = a.experiment.velocity_estimator.replace(cutoff=a.cutoff.cutoff(theta[-1]))
    return a.gains.gains(theta[:-1]), a.experiment.replace(velocity_estimator=estimator)


def _objective(theta, a: _ObjectiveArgs):
    """(cost, smooth reach or NaN) at θ: the batch cost, minus w·log(A/A0) and w·log(S/S0) where on."""
    p = a.program
    g, e = _split(theta, a)
    s = a.system.replace(gains=g)
    reach: Any = 0.0
    if p.certified:
        reach = -a.reach_weight * jnp.log(certified_reach(s, a.certificate_experiment).area / a.area0)
    smooth: Any = jnp.nan
    if p.n_reach is not None:
        smooth = sampled_reach(s, e, a.reach_starts, p.n_reach, p.tolerance, key=a.reach_key, remat=True)[0]
        reach = reach - a.sampled_reach_weight * jnp.log(smooth / a.reach_s0)
    cost = batch_cost(s, e, a.starts, p.n, p.weights, p.mode, a.ensemble, True, a.key, p.aggregate)
    return reach + cost, smooth


@functools.cache
def _objective_program(treedef, cache: Path | None) -> Callable:
    """The objective's value and gradient as one compiled program of (θ, the leaves of the args),
    for the args' structure ``treedef``: one per structure (and program cache folder ``cache``)
    in a process, kept between processes by :func:`idapbc_jax.programs.cached_jit`."""

    def value_and_grad(theta, leaves):
        return jax.value_and_grad(_objective, has_aux=True)(theta, jax.tree.unflatten(treedef, leaves))

    return cached_jit("tune-objective", value_and_grad, key=str(treedef))


_smooth_reach = jax.jit(sampled_reach, static_argnames=("n_samples", "tolerance", "mode", "remat"))
_certified_area = jax.jit(lambda system, experiment: certified_reach(system, experiment).area)


def tune(
    system: System,
    experiment: Experiment,
    starts,
    settings: TuneSettings = TuneSettings(),
    progress: Callable[[str], None] | None = None,
    reach_starts=None,
) -> TuneResult:
    """Minimise the batch cost over the free gains; every iterate is admissible.

    **Arguments:** ``system`` the nominal closed loop and its initial gains; ``experiment`` the
    twin, trained on in the plant scheme of ``settings.objective.training`` (midpoint x 3 by
    default, :func:`training_experiment`; None: as given), judged on as given; ``starts`` (B, 6)
    the training starts of the tracking cost; ``reach_starts``
    (R, 6) those of the sampled-reach term (a wide box, e.g. :data:`REACH_RANGES`; needed when
    ``settings.objective.sampled_reach_weight`` > 0); ``progress`` one line per iteration (stderr
    by default).
    **Returns:** a :class:`TuneResult`: the initial gains, the gains of the iterate with the lowest
    training cost, the history (cost, gains, constraint margins, the smooth sampled reach where it
    is a term, seconds per iteration); not yet evaluated (:func:`tuning.evaluate`).

    The objective is one compiled program per shape of the problem (the number of starts, samples,
    draws; which gains are free; the terms that are on): a second tune of the same shapes, with
    other starts, plants, gains or rig, does not compile it again.
    """
    obj, opt = settings.objective, settings.optimiser
    settings.check(system, experiment)
    if progress is None:

        def progress(msg):
            print(msg, file=sys.stderr, flush=True)

    gmap = GainMap(system.rig, system.gains, settings.constraints, settings.fixed)
    n = sample_count(obj.horizon, experiment.sample_period)
    used = []
    ensemble = _robust_plants(system, experiment, settings)
    if ensemble is not None:
        spread = settings.robustness.spread
        assert spread is not None
        used += ["plant_friction", "plant_rig"] + (["plant_sensors"] if spread.sensors else [])
    train_exp, key = training_twin(experiment, obj, settings.seed)
    used += [] if key is None else ["dither"]
    if ensemble is not None and ensemble.sensors is not None and key is None:
        key, used = stream_key(settings.seed, "noise"), [*used, "noise"]
    cmap = _CutoffMap(experiment) if obj.tune_cutoff else None

    area0 = float(_certified_area(system, experiment)) if obj.reach_weight > 0 else 1.0
    n_reach, reach_key, reach_s0 = None, None, 1.0
    if obj.sampled_reach_weight > 0:
        if reach_starts is None:
            raise ParameterError("sampled_reach_weight > 0 needs the wide-box reach_starts")
        n_reach = sample_count(obj.sampled_reach_horizon, experiment.sample_period)
        reach_key = None if key is None else stream_key(settings.seed, "reach_dither")
        used += [] if key is None else ["reach_dither"]
        reach_starts = jnp.asarray(reach_starts)
        reach_s0 = float(
            _smooth_reach(system, train_exp, reach_starts, n_reach, obj.reach_tolerance, key=reach_key, remat=True)[0]
        )
        if not reach_s0 > 0:
            raise ParameterError(
                "no reach start comes near the equilibrium with the initial gains: the reach box is too wide"
            )
    args = _ObjectiveArgs(
        program=_Program(
            n=n,
            mode=obj.mode,
            weights=obj.weights,
            aggregate=settings.robustness.aggregate,
            certified=obj.reach_weight > 0,
            n_reach=n_reach,
            tolerance=obj.reach_tolerance,
        ),
        system=system,
        experiment=train_exp,
        certificate_experiment=experiment,
        starts=jnp.asarray(starts),
        ensemble=ensemble,
        key=key,
        gains=gmap,
        cutoff=cmap,
        reach_weight=float(obj.reach_weight),
        area0=area0,
        sampled_reach_weight=float(obj.sampled_reach_weight),
        reach_s0=reach_s0,
        reach_starts=reach_starts if n_reach is not None else None,
        reach_key=reach_key,
    )
    leaves, treedef = jax.tree.flatten(args)
    program = _objective_program(treedef, program_cache_dir())

    def split(theta):
        return _split(theta, args)

    def stacked(theta):  # the driver's (N, P) with N = 1
        (cost, smooth), grad = program(theta[0], leaves)
        return (cost[None], smooth), grad[None]

    theta0 = jnp.asarray(gmap.initial_theta())
    if cmap is not None:
        theta0 = jnp.append(theta0, cmap.phi0)
    history: list[dict] = []

    def record(it, theta, cost, smooth, seconds):
        gains, e = split(jnp.asarray(theta[0]))
        entry = {"iteration": it, "cost": float(cost[0]), **gains.as_dict()}
        if cmap is not None:
            entry["velocity_cutoff"] = float(e.velocity_estimator.cutoff)
        if obj.reach_weight > 0:
            entry["certified_area"] = float(_certified_area(system.replace(gains=gains), experiment))
        if n_reach is not None:
            entry["sampled_reach"] = float(smooth)
        entry.update({f"margin_{k}": v for k, v in constraint_margins(system.rig, gains, settings.constraints).items()})
        entry["seconds"] = seconds
        history.append(entry)
        # the first iteration compiles: the time left is estimated from the later ones
        later = [h["seconds"] for h in history[1:]] or [seconds]
        left = (opt.steps - it) * sum(later) / len(later)
        progress(
            f"iter {it:4d}/{opt.steps}  cost {entry['cost']:.6g}  "
            + " ".join(f"{k}={entry[k]:.4g}" for k in GAIN_NAMES)
            + f"  ({seconds:.1f} s, ~{left:.0f} s left)"
        )

    found = descend(
        stacked,
        theta0[None],
        lambda th: satisfies(system.rig, split(th)[0], settings.constraints),
        opt,
        record,
    )
    best = int(found.step[0])
    tuned = system.gains
    if math.isfinite(found.cost[0]):
        tuned = Gains(**{k: history[best][k] for k in GAIN_NAMES})
    c0 = None if cmap is None else float(experiment.velocity_estimator.cutoff)
    return TuneResult(
        initial=system.gains,
        tuned=Gains(**tuned.as_dict()),
        history=tuple(history),
        best_step=best,
        initial_velocity_cutoff=c0,
        velocity_cutoff=None if cmap is None else float(history[best]["velocity_cutoff"]),
        seed=settings.seed,
        streams=tuple(used),
        settings=settings.describe(),
    )
