"""Tuning's trade-offs, measured: accuracy against certified reach, and robustness to rig errors.

    python benchmarks/tuning_tradeoffs.py [--steps 8] [--json FILE]

Both parts train on 8 starts of the default box (seed 0), 5 s horizons, 5 plant sub-steps, and
judge on 16 held-out starts (seed 1) in the exact sampled twin (25 sub-steps), from Table I.

1. **Reach**: for each reach weight w, the gains tuned with the term −w·log(A/A0) (A the (q2, q̇2)
   area of L_V(c*)); prints θ*, c*, A and the held-out cost of Table I and of the tuned gains.
2. **Rig errors**: gains tuned nominally and robustly (friction ±20 %, masses and inertias ±10 %,
   three paired draws), each judged on plants whose masses and inertias are off in ways training
   never saw (the controller keeps the nominal rig and friction).
3. **Sensors** (``--sensors``): gains tuned nominally and robustly over sensor draws (the encoders'
   position noise up to 5e-5 rad on the arm and 5e-4 rad on the pendulum, the sample-period jitter
   up to 20 % of Ts; three draws paired: none, none, the highest), each with Table I judged on 8
   held-out sensor draws (the streams held_out_sensors and held_out_noise of seed 0,
   :func:`tuning.stream_seed`) on the default encoders.
4. **The sampled-reach term** (``--sampled-reach``): gains tuned with −w·log(S/S0), S the smooth
   converged fraction of 128 wide-box starts (seed 4, 4 s), 15 Adam steps, against accuracy-only
   tuning; each judged by the DoA sweep on the held-out wide box of part 5, by its certified area
   and by its held-out tracking cost.
5. **Sampled reach** (``--front pareto.json``, from ``idapbc tune --pareto accuracy,reach``): the
   converged fraction of Table I and of every point of the front on a held-out wide box of 4096 random
   starts (seed 7; q1 − qd1 ±1 rad, q2 − π ±0.6 rad, q̇1 ±2 rad/s, q̇2 ±4 rad/s; 8 s in the sampled
   twin at the sweep's measured default fidelity, the default tolerance), with its Wilson interval.
"""

from __future__ import annotations

import argparse
import json
import time

import jax
import numpy as np

jax.config.update("jax_enable_x64", True)

import idapbc_jax as ij  # noqa: E402
import tuning as tn  # noqa: E402
from idapbc_jax.certificate import certified_reach  # noqa: E402
from idapbc_jax.doa import RandomStarts, SweepFidelity, Tolerance, initial_states, sweep, wilson_interval  # noqa: E402

TRAINING = SweepFidelity("etdrk4", 5)
"""The plant scheme the tables of BENCHMARKS.md ("Tuning's trade-offs") were trained in (tuning's
default is now tuning.TRAINING_SCHEME; these tables keep theirs, to rerun as measured)."""

RIG_ERRORS = (
    {},
    {"m2": 1.08},
    {"m2": 0.92},
    {"I1": 1.1, "m1": 0.9},
    {"I2": 0.9, "m2": 1.05},
    {"I1": 0.9, "I2": 1.1, "m2": 0.95},
    {"m1": 1.1, "I1": 1.1, "m2": 1.1, "I2": 1.1},
    {"m1": 0.9, "I1": 0.9, "m2": 0.9, "I2": 0.9},
)


def main(argv=None) -> dict:
    ap = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    ap.add_argument("--steps", type=int, default=8)
    ap.add_argument("--weights", type=float, nargs="+", default=[0.0, 0.05, 0.2])
    ap.add_argument("--json", default=None)
    ap.add_argument("--front", default=None, help="pareto.json of idapbc tune --pareto: judge its sampled reach only")
    ap.add_argument("--sensors", action="store_true", help="robustness to sensor noise and jitter only")
    ap.add_argument("--sampled-reach", type=float, nargs="*", default=None, help="weights of the sampled-reach term")
    args = ap.parse_args(argv)
    system, exp = ij.System(), ij.Experiment()
    if args.front:
        return sampled_reach(system, exp, args.front, args.json)
    if args.sensors:
        return sensor_robustness(system, exp, args.steps, args.json)
    if args.sampled_reach is not None:
        return sampled_reach_term(system, exp, args.sampled_reach or [5.0], args.json)

    train, test = _starts(system, exp, tn.TRAINING_RANGES, 8, 0), _starts(system, exp, tn.TRAINING_RANGES, 16, 1)
    n = ij.sample_count(5.0, exp.sample_period)
    train_exp = exp.replace(substeps=5)

    def held_out(gains, rig_scale=None):
        rig = system.rig.replace(**{k: getattr(system.rig, k) * v for k, v in (rig_scale or {}).items()})
        s = ij.System(rig=rig, gains=gains, model_friction=ij.Dahl(), model_rig=system.rig)
        return tn.cost_report(s, exp, test, n)["mean_cost"]

    out: dict = {"reach": [], "rig_errors": {}}
    base = held_out(system.gains)
    for w in args.weights:
        t0 = time.perf_counter()
        settings = _settings(args.steps, reach_weight=w)
        res = tn.tune(system, train_exp, train, settings, progress=lambda m: None)
        r0, r1 = certified_reach(system, exp), certified_reach(system.replace(gains=res.tuned), exp)
        row = {
            "reach_weight": w,
            "seconds": time.perf_counter() - t0,
            "tuned": res.tuned.as_dict(),
            "halfwidth": [float(r0.halfwidth), float(r1.halfwidth)],
            "level": [float(r0.level), float(r1.level)],
            "area": [float(r0.area), float(r1.area)],
            "held_out_cost": [base, held_out(res.tuned)],
        }
        out["reach"].append(row)
        print(
            f"w = {w:<5g} area {row['area'][0]:.3f} -> {row['area'][1]:.3f} rad^2/s "
            f"({100 * (row['area'][1] / row['area'][0] - 1):+.1f} %), c* {row['level'][0]:.4f} -> {row['level'][1]:.4f} J, "
            f"theta* {row['halfwidth'][0]:.4f} -> {row['halfwidth'][1]:.4f} rad, held-out cost {base:.4f} -> "
            f"{row['held_out_cost'][1]:.4f} ({row['seconds']:.0f} s)",
            flush=True,
        )
    gains = {"Table I": system.gains}
    for label, settings in (
        ("nominal", _settings(args.steps)),
        ("robust", _settings(args.steps, tn.PlantSpread(friction=(0.2, 0.2, 0.2), rig=0.1))),
    ):
        gains[label] = tn.tune(system, train_exp, train, settings, progress=lambda m: None).tuned
    print(f"{'rig error':<44} " + " ".join(f"{k:>9}" for k in gains))
    for rig_scale in RIG_ERRORS:
        costs = {k: held_out(g, rig_scale) for k, g in gains.items()}
        name = ", ".join(f"{k} x{v:g}" for k, v in rig_scale.items()) or "none"
        out["rig_errors"][name] = costs
        print(f"{name:<44} " + " ".join(f"{c:9.4f}" for c in costs.values()), flush=True)
    return _written(out, args.json)


def _settings(steps: int, spread: tn.PlantSpread | None = None, **objective) -> tn.TuneSettings:
    """Adam for ``steps`` from Table I, 5 s horizons, over the plants of ``spread`` (None: nominal)."""
    return tn.TuneSettings(
        optimiser=tn.OptimiserSettings(steps=steps),
        objective=tn.ObjectiveSettings(horizon=5.0, training=TRAINING, **objective),
        robustness=tn.Robustness(spread),
    )


def _written(out: dict, json_out: str | None) -> dict:
    """``out``, written to ``json_out`` first where one is given."""
    if json_out:
        with open(json_out, "w") as fh:
            json.dump(out, fh, indent=2)
    return out


def _starts(system, exp, box, n, seed):
    return initial_states(system, RandomStarts(box, n=n, seed=seed, relative=True).points(exp))


SENSOR_LEVELS = ((5e-5, 5e-4), 0.2)
"""The highest drawn (arm, pendulum) position-noise std [rad] and jitter [fraction of Ts]."""


def sensor_robustness(system, exp, steps, json_out=None) -> dict:
    train, test = _starts(system, exp, tn.TRAINING_RANGES, 8, 0), _starts(system, exp, tn.TRAINING_RANGES, 16, 1)
    n = ij.sample_count(5.0, exp.sample_period)
    spread = tn.PlantSpread(noise=SENSOR_LEVELS[0], jitter=SENSOR_LEVELS[1])
    held = tn.draw_plants(0, system, exp, spread.replace(draws=8), held_out=True)  # the held_out_* streams of seed 0
    key = tn.stream_key(0, "held_out_noise")
    sets = {"Table I": system.gains}
    for name, sp in (("tuned nominally", None), ("tuned over sensor draws", spread)):
        t0 = time.perf_counter()
        res = tn.tune(system, exp.replace(substeps=5), train, _settings(steps, sp), progress=lambda m: None)
        sets[name] = res.tuned
        print(f"{name}: {time.perf_counter() - t0:.0f} s", flush=True)
    assert held.sensors is not None
    out: dict = {
        "levels": SENSOR_LEVELS,
        "held_out": {k: np.asarray(v).tolist() for k, v in held.sensors._asdict().items()},
    }
    for name, g in sets.items():
        s = system.replace(gains=g)
        nominal = tn.cost_report(s, exp, test, n, key=key)["mean_cost"]
        per = np.asarray(tn.cost_report(s, exp, test, n, ensemble=held, key=key)["costs"]).reshape(8, -1).mean(axis=1)
        out[name] = {"gains": g.as_dict(), "nominal": nominal, "per_draw": per.tolist()}
        print(
            f"{name:<24} nominal {nominal:.4f}  held-out draws mean {per.mean():.4f} worst {per.max():.4f} "
            f"({100 * (per.max() / nominal - 1):+.1f} %)",
            flush=True,
        )
    return _written(out, json_out)


WIDE_BOX = tn.REACH_RANGES


def _wide_box_fraction(system, exp, gains) -> tuple[float, tuple[float, float]]:
    starts = RandomStarts(WIDE_BOX, n=4096, seed=7, relative=True).points(exp)
    r = sweep(system.replace(gains=gains), SweepFidelity().apply(exp), starts, 8.0, Tolerance())
    k = int(r.converged.sum())
    return k / r.converged.size, wilson_interval(k, r.converged.size)


def sampled_reach_term(system, exp, weights, json_out=None, steps=15) -> dict:
    train, test = _starts(system, exp, tn.TRAINING_RANGES, 8, 0), _starts(system, exp, tn.TRAINING_RANGES, 16, 1)
    reach = _starts(system, exp, WIDE_BOX, 128, 4)
    n = ij.sample_count(5.0, exp.sample_period)
    sets = {"Table I": (system.gains, 0.0)}
    for w in (0.0, *weights):
        t0 = time.perf_counter()
        settings = tn.TuneSettings(
            optimiser=tn.OptimiserSettings(steps=steps),
            objective=tn.ObjectiveSettings(sampled_reach_weight=w, training=TRAINING),
        )
        res = tn.tune(system, exp.replace(substeps=5), train, settings, progress=lambda m: None, reach_starts=reach)
        sets[f"w = {w:g}"] = (res.tuned, time.perf_counter() - t0)
    out = {}
    base = None
    for name, (g, seconds) in sets.items():
        frac, ci = _wide_box_fraction(system, exp, g)
        base = frac if base is None else base
        area = float(certified_reach(system.replace(gains=g), exp).area)
        cost = tn.cost_report(system.replace(gains=g), exp, test, n)["mean_cost"]
        out[name] = {
            "gains": g.as_dict(),
            "converged": frac,
            "ci95": ci,
            "area": area,
            "cost": cost,
            "seconds": seconds,
        }
        print(
            f"{name:<8} converged {100 * frac:5.1f} % ({100 * ci[0]:.1f}-{100 * ci[1]:.1f}, {100 * (frac / base - 1):+.1f} %)"
            f"  area {area:.3f}  held-out cost {cost:.4f}  {seconds:.0f} s  {g}",
            flush=True,
        )
    return _written(out, json_out)


def sampled_reach(system, exp, front_file, json_out=None) -> dict:
    with open(front_file) as fh:
        front = json.load(fh)["pareto"]
    sets = {"Table I": system.gains} | {f"point {i}": ij.Gains(**p["gains"]) for i, p in enumerate(front["points"])}
    out = {}
    base = None
    for name, g in sets.items():
        frac, (lo, hi) = _wide_box_fraction(system, exp, g)
        base = frac if base is None else base
        out[name] = {"converged_fraction": frac, "ci95": [lo, hi], "relative_to_table_i": frac / base - 1}
        print(
            f"{name:<9} {100 * frac:5.1f} % ({100 * lo:.1f}-{100 * hi:.1f}) {100 * (frac / base - 1):+6.1f} %",
            flush=True,
        )
    return _written(out, json_out)


if __name__ == "__main__":
    main()
