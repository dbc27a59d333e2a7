"""Tuned gains judged on data training never saw: held-out starts in the exact twin, held-out plants,
the certified reach and the real converged fraction of a wide box (the DoA sweep). What
``idapbc tune`` writes in result.json is ``evaluate(tune(...), spec).to_json()``."""

from __future__ import annotations

import dataclasses
import functools
from dataclasses import dataclass

import jax
import numpy as np

from idapbc_jax import Experiment, Loop, ParameterError, System, admissible_q2_halfwidth, rollout, sample_count
from idapbc_jax.certificate import certified_reach
from idapbc_jax.doa import SweepFidelity, Tolerance, sweep, wilson_interval
from idapbc_jax.twin import check_mode

from ._constraints import GainConstraints, constraint_margins
from ._objective import CostWeights, cost_report
from ._optimise import TuneResult
from ._plants import PlantSpread, draw_plants, stream_key

__all__ = [
    "HELD_OUT_PLANTS",
    "REACH_DURATION",
    "HeldOut",
    "evaluate",
    "responses",
    "tune_figures",
    "write_outputs",
    "evaluation_warnings",
]

HELD_OUT_PLANTS = 8
"""Plant draws on which a robust result is judged: inside the spreads, none a training draw."""

REACH_DURATION = 8.0
"""[s] How long the DoA sweep runs each held-out reach start (no start of the wide box that has not
converged by then does later, with the default tolerance: BENCHMARKS.md)."""


@dataclass(frozen=True, eq=False)
class HeldOut:
    """How a :class:`tuning.TuneResult` is judged (:func:`evaluate`).

    **Fields:** ``system`` the nominal closed loop (its gains are replaced by each gain set);
    ``experiment`` the exact twin judged on; ``starts`` (B', 6) the held-out starts;
    ``horizon`` [s], ``weights``, ``mode`` of the tracking cost; ``train_starts`` (B, 6) the
    training starts, also judged when given; ``plants`` the spread of the held-out plants (its
    ``draws`` of them, from the ``held_out_*`` streams, corners left out), or None;
    ``reach_starts`` (R, 5) held-out starts of the wide box (as :class:`idapbc_jax.doa.RandomStarts`
    gives them) judged by the noise-free DoA sweep for ``reach_duration`` [s], or None;
    ``constraints`` of the margins reported; ``seed`` of the streams (``noise``, ``held_out_*``).
    """

    system: System
    experiment: Experiment
    starts: jax.Array
    horizon: float = 5.0
    weights: CostWeights = CostWeights()
    mode: Loop = Loop.SAMPLED
    train_starts: jax.Array | None = None
    plants: PlantSpread | None = None
    reach_starts: np.ndarray | None = None
    reach_duration: float = REACH_DURATION
    constraints: GainConstraints = GainConstraints()
    seed: int = 0

    def __post_init__(self) -> None:
        object.__setattr__(self, "mode", check_mode(self.mode))
        if self.plants is not None:
            self.plants.check(self.experiment, self.mode)
        if not self.reach_duration > 0:
            raise ParameterError(f"reach_duration must be > 0 [s], got {self.reach_duration}")

    def replace(self, **changes) -> HeldOut:
        return dataclasses.replace(self, **changes)

    def noise_key(self):
        """The key of the experiment's own measurement noise and jitter (stream ``noise``), or None."""
        e = self.experiment
        if float(e.noise_arm) > 0 or float(e.noise_pendulum) > 0 or float(e.sample_jitter) > 0:
            return stream_key(self.seed, "noise")
        return None


def _held_out_plants(spec: HeldOut, result: TuneResult, n: int, key) -> tuple[dict, list[str]]:
    plants = spec.plants
    assert plants is not None
    ens = draw_plants(spec.seed, spec.system, spec.experiment, plants, held_out=True)
    used = ["held_out_friction", "held_out_rig"]
    out: dict = {"draws": ens.size, "spread": plants.describe(), **ens.describe()}
    if ens.sensors is not None:
        key = stream_key(spec.seed, "held_out_noise")  # noise, jitter and dither not those of training
        used += ["held_out_sensors", "held_out_noise"]
    for label, g in result.gain_sets():
        s, e = spec.system.replace(gains=g), result.experiment(spec.experiment, label)
        nominal = cost_report(s, e, spec.starts, n, spec.weights, spec.mode, key=key)["mean_cost"]
        r = cost_report(s, e, spec.starts, n, spec.weights, spec.mode, ens, key=key)
        per_draw = np.asarray(r["costs"]).reshape(ens.size, -1).mean(axis=1)
        out[label] = {
            "nominal": nominal,
            "per_draw": per_draw.tolist(),
            "mean": float(per_draw.mean()),
            "worst": float(per_draw.max()),
            "worst_over_nominal": float(per_draw.max() / nominal),
        }
    return out, used


def _held_out_reach(spec: HeldOut, result: TuneResult) -> dict:
    starts = np.asarray(spec.reach_starts)
    fidelity = SweepFidelity()
    out: dict = {
        "starts": int(starts.shape[0]),
        "duration_s": spec.reach_duration,
        "fidelity": fidelity.as_dict(),
        "tolerance": dataclasses.asdict(Tolerance()),
    }
    for label, g in result.gain_sets():
        e = result.experiment(spec.experiment, label).replace(noise_arm=0.0, noise_pendulum=0.0, sample_jitter=0.0)
        r = sweep(spec.system.replace(gains=g), fidelity.apply(e), starts, spec.reach_duration, Tolerance())
        k = int(np.sum(r.converged))
        out[label] = {"converged_fraction": k / starts.shape[0], "ci95": list(wilson_interval(k, starts.shape[0]))}
    f0 = out["initial"]["converged_fraction"]
    out["relative_change"] = out["tuned"]["converged_fraction"] / f0 - 1 if f0 > 0 else None  # none from nothing
    return out


# programs of the data they are called with: one per shape, shared by both gain sets and every call
_certified = jax.jit(certified_reach)


@functools.partial(jax.jit, static_argnums=3)
def _responses(system: System, experiment: Experiment, starts, n: int, key):
    return jax.vmap(lambda x: rollout(system, experiment, x, n, key=key).x)(starts)


def evaluate(result: TuneResult, spec: HeldOut) -> TuneResult:
    """``result`` with its held-out numbers (``result.evaluation``): the cost of both gain sets on
    the training (if given) and held-out starts with their converged fractions and the held-out
    per-start costs, on the held-out plants (``spec.plants``), the real converged fraction of
    ``spec.reach_starts``, the certified L_V(c*) (θ* [rad], c* [J], (q2, q̇2) area [rad²/s]) and the
    constraint margins. Each gain set runs with its own velocity filter corner.

    **Returns:** a new :class:`TuneResult`, ``streams`` extended by those drawn here.
    """
    n = sample_count(spec.horizon, spec.experiment.sample_period)
    key = spec.noise_key()
    used = [] if key is None else ["noise"]
    cost: dict = {}
    splits = (("train", spec.train_starts), ("held_out", spec.starts))
    for split, starts in splits:
        if starts is None:
            continue
        cost[split] = {}
        for label, g in result.gain_sets():
            e = result.experiment(spec.experiment, label)
            r = cost_report(spec.system.replace(gains=g), e, starts, n, spec.weights, spec.mode, key=key)
            cost[split][label] = r["mean_cost"]
            cost[split][f"{label}_converged_fraction"] = r["converged_fraction"]
            if split == "held_out":
                cost[split][f"{label}_per_start"] = r["costs"]
    ho = cost["held_out"]
    ho["relative_reduction"] = 1.0 - ho["tuned"] / ho["initial"]
    ev: dict = {"cost": cost}
    if spec.plants is not None:
        cost["held_out_plants"], more = _held_out_plants(spec, result, n, key)
        used += more
    if spec.reach_starts is not None:
        ev["sampled_reach"] = _held_out_reach(spec, result)
    ev["certified"] = {
        label: {k: float(v) for k, v in _certified(spec.system.replace(gains=g), spec.experiment)._asdict().items()}
        for label, g in result.gain_sets()
    }
    ev["margins"] = {
        **{label: constraint_margins(spec.system.rig, g, spec.constraints) for label, g in result.gain_sets()},
        "relative_margin": spec.constraints.margin,
    }
    streams = tuple(dict.fromkeys((*result.streams, *used)))
    return result.replace(evaluation=ev, streams=streams)


def responses(result: TuneResult, spec: HeldOut, count: int = 6) -> tuple[np.ndarray, dict[str, np.ndarray]]:
    """The first ``count`` held-out starts rolled out with both gain sets: (t (N,) [s], {"initial
    gains" | "tuned gains": states (count, N, 6)}), for :func:`tuning.plot_responses`."""
    n = sample_count(spec.horizon, spec.experiment.sample_period)
    show = spec.starts[: min(count, spec.starts.shape[0])]
    key = spec.noise_key()
    runs = {}
    for label, g in result.gain_sets():
        s, e = spec.system.replace(gains=g), result.experiment(spec.experiment, label)
        runs[f"{label} gains"] = np.asarray(_responses(s, e, show, n, key))
    return np.arange(n) * spec.experiment.sample_period, runs


def tune_figures(result: TuneResult, spec: HeldOut) -> dict:
    """The figures of an evaluated result: {"cost_history", "held_out_costs", "responses": Figure}
    (the initial gains labelled "Table I gains" where they are the paper's)."""
    from idapbc_jax import Gains

    from ._report import plot_cost_distribution, plot_cost_history, plot_responses

    ho = (result.evaluation or {})["cost"]["held_out"]
    label = "Table I gains" if result.initial == Gains() else "initial gains"
    t, runs = responses(result, spec)
    return {
        "cost_history": plot_cost_history(result.history),
        "held_out_costs": plot_cost_distribution(ho["initial_per_start"], ho["tuned_per_start"], initial_label=label),
        "responses": plot_responses(t, runs, float(spec.experiment.qd1)),
    }


OUTPUT_FILES = ("history.csv", "cost_history.png", "responses.png", "held_out_costs.png", "summary.png")
"""The files :func:`write_outputs` writes beside result.json."""


def write_outputs(out, report: dict, result: TuneResult, spec: HeldOut, title: str = "idapbc tune") -> list[str]:
    """Write an evaluated result's files into the folder ``out`` (:data:`OUTPUT_FILES`: the
    iterations as CSV, the three figures of :func:`tune_figures` and a summary page of them with
    ``report``'s lines) and return those lines (:func:`tuning.summary_lines` of ``report``, the
    dict that ``idapbc tune`` writes as result.json)."""
    from pathlib import Path

    from idapbc_jax.io import save_figure
    from idapbc_jax.plots import summary_page

    from ._report import summary_lines, write_history_csv

    out = Path(out)
    write_history_csv(out / "history.csv", result.history)
    figures = tune_figures(result, spec)
    for name, fig in figures.items():
        save_figure(fig, out / f"{name}.png")
    lines = summary_lines(report)
    save_figure(summary_page(title, lines, list(figures.values())), out / "summary.png")
    return lines


MIN_HORIZON = 2.0
"""[s] Below this a rollout from the training box's edge has not settled with the Table I gains."""


def setup_warnings(system: System, box: dict, horizon: float) -> list[str]:
    """What makes a tuning set-up say little before it runs: a horizon shorter than the loop's
    settling, a training box (deviations [rad], {name: (lo, hi)}) beyond the interval where Md ≻ 0."""
    out = []
    if horizon < MIN_HORIZON:
        out.append(
            f"--horizon {horizon:g} s is shorter than the closed loop's settling (about {MIN_HORIZON:g} s or more "
            "from the box's edge): the failure term cannot tell a converging start from a failing one"
        )
    half, (q2_lo, q2_hi) = admissible_q2_halfwidth(system.rig, system.gains), box.get("q2", (0.0, 0.0))
    if max(abs(q2_lo), abs(q2_hi)) >= half:
        out.append(
            f"the --box q2 range {q2_lo:g}:{q2_hi:g} rad reaches beyond the interval where Md > 0 "
            f"(|q2 - pi| < {half:.4f} rad): the controller is not defined there"
        )
    return out


def stabilised(result: TuneResult) -> bool:
    """Whether the tuned gains of an evaluated result bring any held-out start to the equilibrium
    (a tune whose cost fell while none converges has not made a controller)."""
    ev = result.evaluation or {}
    return bool(ev.get("cost", {}).get("held_out", {}).get("tuned_converged_fraction", 0) > 0)


def evaluation_warnings(result: TuneResult, spec: HeldOut) -> list[str]:
    """What makes the held-out numbers of an evaluated result say little: no held-out start (or no
    start of the reach box) converged with either gain set."""
    ev = result.evaluation or {}
    ho, sr, out = ev["cost"]["held_out"], ev.get("sampled_reach"), []
    if not stabilised(result):
        out.append(
            f"the tuned gains bring none of the {np.asarray(spec.starts).shape[0]} held-out starts to the equilibrium "
            f"within {spec.horizon:g} s: a lower cost is not a working controller (result.json: stabilised false)"
        )
    if ho["initial_converged_fraction"] == 0 and ho["tuned_converged_fraction"] == 0:
        out.append(
            f"no held-out start converged within --horizon {spec.horizon:g} s, with either gain set: "
            "the horizon is too short or the box too wide, and the costs say little"
        )
    if sr is not None and sr["initial"]["converged_fraction"] == 0 and sr["tuned"]["converged_fraction"] == 0:
        out.append(
            f"no held-out start of the reach box converged within {spec.reach_duration:g} s with either gain set: "
            "the box is too wide to compare reach (--reach-box)"
        )
    return out
