"""Pareto fronts of the gains: several weightings of accuracy, certified reach and effort tuned at
once, with ``jax.vmap`` over the weight vectors.

For a weight vector w (one per point of the front) the scalarised cost of the gains is

    J_w = w_accuracy · A/A_0  +  w_reach · (−log(R/R_0))  +  w_effort · E/E_0,

A the batch tracking cost of :mod:`tuning._objective` without its effort term (integrated squared
error, saturation, failure), E the mean control effort ∫u² dt [N² m² s], R the certified reach (the
(q2, q̇2) area of L_V(c*), :func:`idapbc_jax.certificate.certified_reach`), each relative to its
value at the initial gains so that the weights are comparable. All points step together: one
``value_and_grad`` vmapped over (θ, w), one Adam over the stacked parameters (elementwise, so each
point has its own moments), each point's step shortened on the host until it stays admissible. A
point whose gradient is not finite skips that step (the driver of :mod:`tuning._descent`, as single-objective tuning). The front is then judged on held-out starts in
the exact twin.
"""

from __future__ import annotations

import functools
import sys
import time
from collections.abc import Callable, Sequence
from dataclasses import dataclass, field

import jax
import jax.numpy as jnp
import numpy as np

from idapbc_jax import Experiment, Gains, Loop, ParameterError, System, sample_count
from idapbc_jax.certificate import certified_reach

from ._constraints import GainConstraints, GainMap, satisfies
from ._descent import OptimiserSettings, descend
from ._objective import CostWeights, rollout_costs
from ._optimise import ObjectiveSettings, training_twin
from ._plants import stream_seed

__all__ = ["PARETO_OBJECTIVES", "ParetoSettings", "ParetoFront", "pareto_weights", "objective_values", "pareto_tune"]

PARETO_OBJECTIVES = ("accuracy", "reach", "effort")
"""What a front can trade: tracking cost (lower is better), certified reach (larger is better; minimised
as −log(R/R_0)), control effort (lower is better)."""


@dataclass(frozen=True)
class ParetoSettings:
    """Options of :func:`pareto_tune`, those of :class:`tuning.TuneSettings` a front uses:
    ``optimiser`` (steps, Adam's learning rate, max_backtracks), ``objective`` (horizon [s], mode,
    the tracking cost's weights, whose ``u`` weight is set to 0: effort is an objective of its own,
    dither; the reach terms and a tuned velocity corner are not a front's), ``constraints``, and
    ``seed`` of the random streams (``dither``, ``pareto_weights``)."""

    optimiser: OptimiserSettings = OptimiserSettings()
    objective: ObjectiveSettings = ObjectiveSettings()
    constraints: GainConstraints = GainConstraints()
    seed: int = 0

    def __post_init__(self) -> None:
        o = self.objective
        if o.reach_weight > 0 or o.sampled_reach_weight > 0 or o.tune_cutoff:
            raise ParameterError(
                "a Pareto front weighs reach itself: its objective settings take no reach weights and no tune_cutoff"
            )


@dataclass
class ParetoFront:
    """A front: ``weights`` (N, k) over ``objectives``, the tuned ``gains`` of each point, and the
    held-out ``values`` (N, k) of each objective in its own units (accuracy: cost; reach: area
    [rad²/s]; effort [N² m² s]); ``initial`` the same for the initial gains, ``dominated`` whether a
    point beats them in every objective; ``history`` the scalarised training cost per step (N,)."""

    objectives: tuple[str, ...]
    weights: np.ndarray
    gains: list[Gains]
    values: np.ndarray
    initial: dict[str, float]
    initial_gains: Gains
    dominated: bool
    dominating: list[int]
    seconds: float
    history: list[list[float]] = field(default_factory=list)

    def save(self, out, title: str = "idapbc tune --pareto") -> list[str]:
        """Write the front's figure (pareto.png, :func:`tuning.plot_pareto_front`) and a summary
        page of it (summary.png) into the folder ``out``, and return the front's lines."""
        from pathlib import Path

        from idapbc_jax.io import save_figure
        from idapbc_jax.plots import summary_page

        from ._report import plot_pareto_front

        fig = plot_pareto_front(self)
        save_figure(fig, Path(out) / "pareto.png")
        save_figure(summary_page(title, self.lines()[-1:], [fig]), Path(out) / "summary.png")
        return self.lines()

    def lines(self) -> list[str]:
        """The front as text: a header, the initial gains' objectives, one line per point (its
        objectives and gains), and whether the initial gains are dominated."""
        paper = "Table I" if self.initial_gains == Gains() else "initial"
        out = [f"point {' '.join(f'{o:>12}' for o in self.objectives)}   gains"]
        out.append(f"{paper:>7} {' '.join(f'{self.initial[o]:12.5g}' for o in self.objectives)}")
        for i, (g, v) in enumerate(zip(self.gains, self.values)):
            gains = ", ".join(f"{k}={x:.4g}" for k, x in g.as_dict().items())
            out.append(f"{i:>5} {' '.join(f'{x:12.5g}' for x in v)}   {gains}")
        by = "yes, by points " + ", ".join(map(str, self.dominating)) if self.dominated else "no"
        out.append(f"{paper} gains dominated: {by}; {len(self.gains)} points in {self.seconds:.0f} s")
        return out

    def as_dict(self) -> dict:
        return {
            "objectives": list(self.objectives),
            "better": {k: ("higher" if k == "reach" else "lower") for k in self.objectives},
            "points": [
                {
                    "weights": dict(zip(self.objectives, map(float, w))),
                    "gains": g.as_dict(),
                    **dict(zip(self.objectives, map(float, v))),
                }
                for w, g, v in zip(self.weights, self.gains, self.values)
            ],
            "initial": {"gains": self.initial_gains.as_dict(), **self.initial},
            "initial_dominated": self.dominated,
            "dominating_points": self.dominating,
            "seconds": self.seconds,
            "history": self.history,
        }


def pareto_weights(objectives: Sequence[str], points: int, seed: int = 0) -> np.ndarray:
    """(points, k) weight vectors on the simplex: for two objectives evenly from mostly the first to
    mostly the second (0.05 .. 0.95); for three, a fixed low-discrepancy cover (the corners' mixes
    first, then Dirichlet(1, 1, 1) draws of ``seed``)."""
    k = len(objectives)
    if points < 2:
        raise ValueError(f"a front needs at least 2 points, got {points}")
    if k == 2:
        t = np.linspace(0.05, 0.95, points)
        return np.stack([1 - t, t], axis=1)
    base = np.array([[0.8, 0.1, 0.1], [0.1, 0.8, 0.1], [0.1, 0.1, 0.8], [1 / 3, 1 / 3, 1 / 3]])
    extra = np.random.default_rng(seed).dirichlet(np.ones(3), size=max(0, points - len(base)))
    return np.concatenate([base, extra])[:points]


def objective_values(
    system: System, experiment: Experiment, starts, n_samples: int, weights: CostWeights, mode: Loop, key=None
) -> dict:
    """The raw objectives of one gain set (traceable): accuracy (mean tracking cost without effort),
    effort (mean ∫u² dt) and reach (the certified (q2, q̇2) area)."""
    costs, m = rollout_costs(system, experiment, starts, n_samples, weights._replace(u=0.0), mode, None, True, key)
    return {
        "accuracy": jnp.mean(costs),
        "effort": jnp.mean(m["effort"]),
        "reach": certified_reach(system, experiment).area,
    }


_objective_values = jax.jit(objective_values, static_argnames=("n_samples", "weights", "mode"))
"""objective_values as one program per shape, shared by every system, start set and call."""


@functools.partial(jax.jit, static_argnames=("objectives", "n", "weights", "mode"))
def _front_step(theta, wv, gmap: GainMap, system, experiment, starts, key, ref, objectives, n, weights, mode):
    """The weighted objectives and their gradients at every row of θ (N, P), weight vectors wv (N, k):
    accuracy and effort relative to ``ref``'s (the initial gains'), reach as −log(A/A_ref)."""

    def scalar(th, w):
        raw = objective_values(system.replace(gains=gmap.gains(th)), experiment, starts, n, weights, mode, key)
        terms = {
            "accuracy": raw["accuracy"] / ref["accuracy"],
            "effort": raw["effort"] / ref["effort"],
            "reach": -jnp.log(raw["reach"] / ref["reach"]),
        }
        return sum(w[i] * terms[o] for i, o in enumerate(objectives))

    return jax.vmap(jax.value_and_grad(scalar))(theta, wv)


def _check_objectives(objectives: Sequence[str]) -> tuple[str, ...]:
    objectives = tuple(objectives)
    unknown = [o for o in objectives if o not in PARETO_OBJECTIVES]
    if unknown or len(set(objectives)) != len(objectives) or not 2 <= len(objectives) <= 3:
        raise ValueError(
            f"a front trades 2 or 3 distinct objectives of {', '.join(PARETO_OBJECTIVES)}, got {objectives}"
        )
    return objectives


def pareto_tune(
    system: System,
    experiment: Experiment,
    starts,
    held_out,
    objectives: Sequence[str] = ("accuracy", "reach"),
    points: int = 8,
    settings: ParetoSettings = ParetoSettings(),
    weight_vectors: np.ndarray | None = None,
    progress: Callable[[str], None] | None = None,
    evaluation: Experiment | None = None,
) -> ParetoFront:
    """Tune one gain set per weight vector, all at once (see the module docstring).

    **Arguments:** ``starts`` (B, 6) training states; ``held_out`` (B', 6) states the front is judged
    on, in ``evaluation`` (default ``experiment``); training runs in the plant scheme of
    ``settings.objective.training`` (:func:`tuning.training_experiment`);
    ``objectives``; ``points`` or explicit ``weight_vectors`` (N, k).
    **Returns:** a :class:`ParetoFront`.
    """
    objectives = _check_objectives(objectives)
    obj = settings.objective
    if progress is None:

        def progress(msg):
            print(msg, file=sys.stderr, flush=True)

    t_start = time.perf_counter()
    w = (
        pareto_weights(objectives, points, stream_seed(settings.seed, "pareto_weights"))
        if weight_vectors is None
        else np.asarray(weight_vectors, float)
    )
    if w.ndim != 2 or w.shape[1] != len(objectives) or np.any(w < 0):
        raise ValueError(f"weight vectors must be (N, {len(objectives)}) and non-negative, got shape {w.shape}")
    n = sample_count(obj.horizon, experiment.sample_period)
    gmap = GainMap(system.rig, system.gains, settings.constraints, ())
    train_exp, key = training_twin(experiment, obj, settings.seed)
    starts = jnp.asarray(starts)
    raw0 = _objective_values(system, train_exp, starts, n, obj.weights, obj.mode, key)
    ref = {k: float(v) for k, v in raw0.items()}
    wj = jnp.asarray(w)

    def value_and_grad(theta):
        cost, grad = _front_step(
            theta, wj, gmap, system, train_exp, starts, key, ref, objectives, n, obj.weights, obj.mode
        )
        return (cost, None), grad

    def report(it, theta, cost, aux, seconds):
        progress(
            f"pareto iter {it:3d}/{settings.optimiser.steps}  costs {np.array2string(cost, precision=4)}  "
            f"({seconds:.1f} s)"
        )

    theta0 = np.tile(gmap.initial_theta()[None], (w.shape[0], 1))
    ok = lambda t: satisfies(system.rig, gmap.gains(t), settings.constraints)  # noqa: E731
    found = descend(value_and_grad, theta0, ok, settings.optimiser, report)
    best_theta, history = found.theta, found.history
    gains = [Gains(**gmap.gains(jnp.asarray(b)).as_dict()) for b in best_theta]
    ev = experiment if evaluation is None else evaluation
    n_eval = sample_count(obj.horizon, ev.sample_period)
    held_out = jnp.asarray(held_out)

    def judge(g):
        return _objective_values(system.replace(gains=g), ev, held_out, n_eval, obj.weights, obj.mode)

    initial = {k: float(v) for k, v in judge(system.gains).items()}
    values = np.array([[float(judge(g)[o]) for o in objectives] for g in gains])
    sign = np.array([-1.0 if o == "reach" else 1.0 for o in objectives])  # all as "lower is better"
    init = sign * np.array([initial[o] for o in objectives])
    vals = sign * values
    dominating = [int(i) for i in np.nonzero(np.all(vals <= init, axis=1) & np.any(vals < init, axis=1))[0]]
    return ParetoFront(
        objectives=objectives,
        weights=w,
        gains=gains,
        values=values,
        initial={o: initial[o] for o in objectives},
        initial_gains=system.gains,
        dominated=bool(dominating),
        dominating=dominating,
        seconds=time.perf_counter() - t_start,
        history=history,
    )
