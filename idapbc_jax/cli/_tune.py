"""``idapbc tune``: batch gain tuning from the command line."""

from __future__ import annotations

import argparse
import dataclasses
import math

import jax
import numpy as np

import idapbc_jax as ij
from idapbc_jax import GAIN_NAMES, MODES, admissible_q2_halfwidth, sample_count
from idapbc_jax.certificate import certified_reach
from idapbc_jax.doa import START_NAMES, RandomStarts, SweepFidelity, Tolerance, initial_states, sweep, wilson_interval
from idapbc_jax.io import save_figure, write_json
from idapbc_jax.plots import summary_page
from tuning import (
    AGGREGATES,
    PARETO_OBJECTIVES,
    REACH_RANGES,
    TRAINING_RANGES,
    CostWeights,
    GainConstraints,
    ParetoSettings,
    TuneSettings,
    constraint_margins,
    cost_report,
    friction_draws,
    pareto_tune,
    plot_cost_distribution,
    plot_cost_history,
    plot_pareto_front,
    plot_responses,
    rig_draws,
    sensor_draws,
    tune,
    write_history_csv,
)

from ._common import (
    CliError,
    Command,
    add_experiment_options,
    add_qd1_option,
    add_system_options,
    build_experiment,
    build_system,
    noise_key,
    progress,
    provenance,
    unique_names,
)
from ._common import warn as _warn
from ._types import (
    angle,
    component_value,
    float_list,
    fraction,
    named_range,
    names_list,
    nonneg_float,
    output_dir,
    positive_float,
    positive_int,
)

__all__ = ["TUNE"]

BOX_HELP = (
    "box of the starts as deviations from the equilibrium, NAME=LO:HI for q1 (q1 - qd1), q2 (q2 - pi) in rad "
    "unless suffixed with deg, dq1, dq2 in rad/s, z in rad; the others start at the equilibrium "
    "(default q1=-0.5:0.5 q2=-0.15:0.15 dq1=-0.5:0.5 dq2=-0.5:0.5)"
)


_deviation = component_value(math.pi)  # a bare deviation beyond pi rad looks like degrees
_box_entry = named_range(START_NAMES, "start component", points=False, value=_deviation)  # --box, --reach-box


def _args(p: argparse.ArgumentParser) -> None:
    p.add_argument("--steps", type=positive_int, default=15, help="optimiser iterations (default 15)")
    p.add_argument("--ics", type=positive_int, default=8, help="training starts (default 8)")
    p.add_argument("--test-ics", type=positive_int, default=32, help="held-out starts (default 32)")
    p.add_argument(
        "--box",
        nargs="+",
        type=_box_entry,
        metavar="NAME=LO:HI",
        default=None,
        help=BOX_HELP,
    )
    p.add_argument("--robust", action="store_true", help="average the cost over plant draws (friction, rig)")
    p.add_argument("--spread", type=nonneg_float, default=0.2, help="relative friction spread of --robust")
    p.add_argument(
        "--rig-spread",
        type=nonneg_float,
        default=0.0,
        help="relative spread of the plant rig's masses and inertias in --robust (each a1..a4 within it; default 0)",
    )
    p.add_argument(
        "--draw-noise",
        type=float_list(None, "ARM[,PENDULUM]"),
        default=None,
        metavar="ARM[,PENDULUM]",
        help="--robust: draw the encoders' position-noise std up to these [rad] (one value for both; default: none)",
    )
    p.add_argument(
        "--draw-jitter",
        type=fraction,
        default=None,
        help="--robust: draw the sample-period jitter up to this fraction of Ts (default: none)",
    )
    p.add_argument("--draws", type=positive_int, default=3, help="plant draws of --robust (default 3)")
    p.add_argument(
        "--aggregate",
        choices=AGGREGATES,
        default="mean",
        help="--robust: the mean over the plant draws, the worst draw, or the CVaR of --cvar-alpha (default mean)",
    )
    p.add_argument(
        "--cvar-alpha",
        type=positive_float,
        default=0.5,
        help="--aggregate cvar: the mean of the worst ceil(alpha K) of the K draws (default 0.5)",
    )
    p.add_argument(
        "--reach-weight",
        type=nonneg_float,
        default=0.0,
        help="weight w of the certified-reach term -w log(A/A0), A the (q2, dq2) area of L_V(c*) (default 0)",
    )
    p.add_argument(
        "--sampled-reach-weight",
        type=nonneg_float,
        default=0.0,
        help="weight w of the sampled-reach term -w log(S/S0), S a smooth converged fraction of --reach-box (default 0)",
    )
    p.add_argument(
        "--reach-box",
        nargs="+",
        type=_box_entry,
        metavar="NAME=LO:HI",
        default=None,
        help="wide box of the reach starts, as --box (default q1=-1:1 q2=-0.6:0.6 dq1=-2:2 dq2=-4:4)",
    )
    p.add_argument(
        "--reach-ics", type=positive_int, default=128, help="training starts of the reach term (default 128)"
    )
    p.add_argument(
        "--reach-horizon", type=positive_float, default=4.0, help="rollout length of the reach term [s] (default 4)"
    )
    p.add_argument(
        "--reach-test-ics",
        type=positive_int,
        default=512,
        help="held-out reach starts, judged by the DoA sweep for 8 s when a reach term is on (default 512)",
    )
    p.add_argument(
        "--pareto",
        type=names_list(PARETO_OBJECTIVES, "objective"),
        default=None,
        metavar="OBJ,OBJ[,OBJ]",
        help=f"tune a Pareto front of 2 or 3 of {', '.join(PARETO_OBJECTIVES)} instead (pareto.json, pareto.png)",
    )
    p.add_argument("--points", type=positive_int, default=8, help="weightings on the --pareto front (default 8)")
    p.add_argument(
        "--tune-cutoff",
        action="store_true",
        help="also tune the velocity filter's corner (needs --velocity filtered; 1 rad/s to 0.9 of Nyquist)",
    )
    p.add_argument("--horizon", type=positive_float, default=5.0, help="rollout length [s] (default 5)")
    p.add_argument("--lr", type=positive_float, default=0.05, help="Adam learning rate (default 0.05)")
    p.add_argument("--mode", choices=MODES, default="sampled")
    p.add_argument("--fix", type=names_list(GAIN_NAMES, "gain"), default=(), help="gains to keep fixed, e.g. k1,k2")
    p.add_argument(
        "--halfwidth",
        type=angle(1.0, "--halfwidth"),
        default=None,
        help="require Md > 0 on |q2 - pi| <= this [rad, or deg suffix] instead of (A3) for --delta",
    )
    p.add_argument("--train-substeps", type=positive_int, default=5, help="plant sub-steps while training (default 5)")
    add_qd1_option(p)
    for name, default in (("q1", 1.0), ("q2", 4.0), ("u", 0.01), ("saturation", 1.0), ("failure", 10.0)):
        p.add_argument(f"--w-{name}", type=nonneg_float, default=default, help=f"weight of {name}")
    p.add_argument("--out", type=output_dir, required=True, help="output directory")
    add_system_options(p)  # the initial gains (--gains FILE continues a tuning), the plant's friction
    add_experiment_options(p)


MIN_HORIZON = 2.0
"""[s] Below this a rollout from the box's edge has not settled with the Table I gains."""


HELD_OUT_PLANTS = 8
"""Plant draws on which ``--robust`` results are judged: inside the spreads, none a training draw."""


def _sensor_levels(args, experiment) -> tuple[tuple[float, float], float] | None:
    """The highest drawn (arm, pendulum) noise [rad] and jitter [fraction of Ts] of --draw-noise and
    --draw-jitter (the experiment's own where one is not given), or None without either."""
    if args.draw_noise is None and args.draw_jitter is None:
        return None
    own = (float(experiment.noise_arm), float(experiment.noise_pendulum))
    noise = own if args.draw_noise is None else (args.draw_noise[0], args.draw_noise[-1])
    jitter = float(experiment.sample_jitter) if args.draw_jitter is None else args.draw_jitter
    return noise, jitter


def _held_out_plants(
    args, system, exps, starts, n, weights, res, key, levels: tuple[tuple[float, float], float] | None
) -> dict:
    """The held-out cost of both gain sets over HELD_OUT_PLANTS plant draws that training never saw
    (their own seed and, with sensor draws, their own noise; the corners, which training uses, left
    out), beside their nominal-plant cost; the controller keeps its model."""
    k, seed = 3 + HELD_OUT_PLANTS, args.seed + 2
    fr = friction_draws(system.friction, (args.spread,) * 3, k, seed)
    rg = rig_draws(system.rig, args.rig_spread, k, seed)
    sd = None if levels is None else sensor_draws(exps["initial"], *levels, k, seed)
    fr, rg, sd = (jax.tree_util.tree_map(lambda v: v[3:], d) for d in (fr, rg, sd))
    out: dict = {"draws": HELD_OUT_PLANTS, "seed": seed, "spread": args.spread, "rig_spread": args.rig_spread}
    if sd is not None:
        key = jax.random.PRNGKey(args.seed + 3)  # noise, jitter and dither not those of training
        out["noise_seed"] = args.seed + 3
        out["sensors"] = {name: np.asarray(v).tolist() for name, v in sd._asdict().items()}
    for label, g in (("initial", res.initial), ("tuned", res.tuned)):
        s = system.replace(gains=g)
        nominal = cost_report(s, exps[label], starts, n, weights, args.mode, key=key)["mean_cost"]
        r = cost_report(s, exps[label], starts, n, weights, args.mode, frictions=fr, rigs=rg, key=key, sensors=sd)
        per_draw = np.asarray(r["costs"]).reshape(HELD_OUT_PLANTS, -1).mean(axis=1)
        out[label] = {
            "nominal": nominal,
            "per_draw": per_draw.tolist(),
            "mean": float(per_draw.mean()),
            "worst": float(per_draw.max()),
            "worst_over_nominal": float(per_draw.max() / nominal),
        }
    return out


REACH_DURATION = 8.0
"""[s] How long the DoA sweep runs each held-out reach start (no start of the wide box that has not
converged by then does later, with the default tolerance: BENCHMARKS.md)."""


def _held_out_reach(args, system, exps, box, res) -> dict:
    """The real converged fraction of both gain sets (``exps``: the experiment of each, its velocity
    filter tuned or not) on ``--reach-test-ics`` held-out starts of the reach box (seed + 5), by the
    noise-free DoA sweep at its measured default fidelity, with Wilson intervals."""
    starts = RandomStarts(box, n=args.reach_test_ics, seed=args.seed + 5, relative=True).points(exps["initial"])
    fidelity = SweepFidelity()
    out: dict = {
        "starts": args.reach_test_ics,
        "seed": args.seed + 5,
        "box": {k: list(v) for k, v in box.items()},
        "duration_s": REACH_DURATION,
        "fidelity": {"integrator": fidelity.integrator, "substeps": fidelity.substeps},
        "tolerance": dataclasses.asdict(Tolerance()),
    }
    for label, g in (("initial", res.initial), ("tuned", res.tuned)):
        ex = fidelity.apply(exps[label].replace(noise_arm=0.0, noise_pendulum=0.0, sample_jitter=0.0))
        r = sweep(system.replace(gains=g), ex, starts, REACH_DURATION, Tolerance())
        k = int(np.sum(r.converged))
        out[label] = {"converged_fraction": k / starts.shape[0], "ci95": list(wilson_interval(k, starts.shape[0]))}
    f0 = out["initial"]["converged_fraction"]
    out["relative_change"] = out["tuned"]["converged_fraction"] / f0 - 1 if f0 > 0 else None  # none from nothing
    return out


def _optimiser_options(args, weights, constraints) -> dict:
    """The options TuneSettings and ParetoSettings share, from the command line."""
    return dict(
        steps=args.steps,
        learning_rate=args.lr,
        horizon=args.horizon,
        mode=args.mode,
        constraints=constraints,
        weights=weights,
        seed=args.seed,
    )


def _run_pareto(args, system, experiment, train_exp, train, test, weights, constraints, warned) -> int:
    out = args.out
    settings = ParetoSettings(**_optimiser_options(args, weights, constraints))
    progress(f"tuning a front of {args.points} weightings of {', '.join(args.pareto)} on {args.ics} starts ...")
    try:
        front = pareto_tune(
            system, train_exp, train, test, args.pareto, args.points, settings, progress=progress, evaluation=experiment
        )
    except ValueError as e:
        raise CliError(str(e)) from None
    report = {"pareto": front.as_dict()}
    report["units"] = {
        "accuracy": "held-out tracking cost without effort (J-like)",
        "reach": "rad^2/s, the (q2, dq2) area of L_V(c*) at dq1 = 0",
        "effort": "N^2 m^2 s, mean of the integral of u^2",
    }
    report["settings"] = {
        "steps": args.steps,
        "points": args.points,
        "ics": args.ics,
        "test_ics": args.test_ics,
        "horizon_s": args.horizon,
        "mode": args.mode,
        "delta": args.delta,
        "halfwidth": args.halfwidth,
        "weights": weights._asdict(),
        "train_substeps": args.train_substeps,
        "evaluation_substeps": experiment.substeps,
    }
    report.update(provenance(args, system, experiment, {"starts": args.seed, "held_out_starts": args.seed + 1}))
    report["warnings"] = warned
    write_json(out / "pareto.json", report)
    fig = plot_pareto_front(front)
    save_figure(fig, out / "pareto.png")
    lines = [
        f"{len(front.gains)} points of {', '.join(front.objectives)} in {front.seconds:.0f} s",
        f"Table I gains dominated: {'yes, by points ' + ', '.join(map(str, front.dominating)) if front.dominated else 'no'}",
    ]
    save_figure(summary_page("idapbc tune --pareto", lines, [fig]), out / "summary.png")
    head = " ".join(f"{o:>12}" for o in front.objectives)
    print(f"point {head}   gains")
    print(f"Table I {' '.join(f'{front.initial[o]:12.5g}' for o in front.objectives)}")
    for i, (g, v) in enumerate(zip(front.gains, front.values)):
        gains = ", ".join(f"{k}={x:.4g}" for k, x in g.as_dict().items())
        print(f"{i:>5} {' '.join(f'{x:12.5g}' for x in v)}   {gains}")
    print(lines[1] + f"; {front.seconds:.0f} s")
    print(f"wrote {out}/pareto.json, pareto.png, summary.png")
    return 0


def _run(args: argparse.Namespace) -> int:
    out, fixed = args.out, args.fix
    for name, v in (("--spread", args.spread), ("--rig-spread", args.rig_spread)):
        if v >= 1:
            raise CliError(f"{name} must be < 1, got {v}")
    if args.tune_cutoff and (args.velocity != "filtered" or args.mode != "sampled"):
        raise CliError("--tune-cutoff needs --velocity filtered and the sampled twin (--mode sampled)")
    if args.cvar_alpha > 1:
        raise CliError(f"--cvar-alpha must be in (0, 1], got {args.cvar_alpha}")
    sensors_on = args.draw_noise is not None or args.draw_jitter is not None
    if args.robust and args.spread == 0 and args.rig_spread == 0 and not sensors_on:
        raise CliError("--robust needs a --spread, a --rig-spread, a --draw-noise or a --draw-jitter above 0")
    if sensors_on and not args.robust:
        raise CliError("--draw-noise and --draw-jitter are draws of --robust: add --robust")
    if sensors_on and args.mode != "sampled":
        raise CliError("--draw-noise and --draw-jitter need the sampled twin (--mode sampled)")
    if args.draw_noise is not None and (len(args.draw_noise) > 2 or min(args.draw_noise) < 0):
        raise CliError(f"--draw-noise takes ARM[,PENDULUM], two non-negative numbers at most, got {args.draw_noise}")
    if args.pareto is not None:
        if not 2 <= len(args.pareto) <= 3:
            raise CliError(f"--pareto trades 2 or 3 objectives, got {','.join(args.pareto)}")
        if args.points < 2:
            raise CliError(f"--points must be >= 2 for a front, got {args.points}")
        for flag, on in (
            ("--robust", args.robust),
            ("--fix", bool(args.fix)),
            ("--reach-weight", args.reach_weight > 0),
            ("--sampled-reach-weight", args.sampled_reach_weight > 0),
        ):
            if on:
                raise CliError(f"--pareto does not combine with {flag} (the front weighs reach itself)")
    system = build_system(args)
    experiment = build_experiment(args)
    warned: list[str] = []  # each warning goes to stderr and into result.json

    def warn(msg: str) -> None:
        warned.append(msg)
        _warn(msg)

    levels = _sensor_levels(args, experiment)
    if levels is not None:
        own = (float(experiment.noise_arm), float(experiment.noise_pendulum), float(experiment.sample_jitter))
        for what, got, mine in zip(
            ("--draw-noise (arm)", "--draw-noise (pendulum)", "--draw-jitter"), (*levels[0], levels[1]), own
        ):
            if got < mine:
                raise CliError(f"{what} {got:g} is below the experiment's own {mine:g}: the draws run from it upwards")
    if args.horizon < MIN_HORIZON:
        warn(
            f"--horizon {args.horizon:g} s is shorter than the closed loop's settling (about {MIN_HORIZON:g} s or more "
            "from the box's edge): the failure term cannot tell a converging start from a failing one"
        )
    half = admissible_q2_halfwidth(system.rig, system.gains)
    train_exp = experiment.replace(substeps=args.train_substeps)
    box = dict(TRAINING_RANGES) if args.box is None else unique_names(args.box, "--box")
    weights = CostWeights(q1=args.w_q1, q2=args.w_q2, u=args.w_u, saturation=args.w_saturation, failure=args.w_failure)
    constraints = GainConstraints(delta=args.delta, halfwidth=args.halfwidth)
    settings = TuneSettings(
        **_optimiser_options(args, weights, constraints),
        fixed=fixed,
        robust_spread=(args.spread,) * 3 if args.robust and args.spread > 0 else None,
        robust_rig_spread=args.rig_spread if args.robust and args.rig_spread > 0 else None,
        robust_noise=None if levels is None else levels[0],
        robust_jitter=None if levels is None else levels[1],
        robust_draws=args.draws,
        robust_aggregate=args.aggregate,
        robust_cvar_alpha=args.cvar_alpha,
        reach_weight=args.reach_weight,
        sampled_reach_weight=args.sampled_reach_weight,
        sampled_reach_horizon=args.reach_horizon,
        tune_cutoff=args.tune_cutoff,
    )
    if args.sampled_reach_weight > 0 and args.mode != "sampled":
        raise CliError("--sampled-reach-weight needs the sampled twin (--mode sampled)")
    reach_box = dict(REACH_RANGES) if args.reach_box is None else unique_names(args.reach_box, "--reach-box")
    q2_lo, q2_hi = box.get("q2", (0.0, 0.0))
    if max(abs(q2_lo), abs(q2_hi)) >= half:
        warn(
            f"the --box q2 range {q2_lo:g}:{q2_hi:g} rad reaches beyond the interval where Md > 0 "
            f"(|q2 - pi| < {half:.4f} rad): the controller is not defined there"
        )
    train = initial_states(system, RandomStarts(box, n=args.ics, seed=args.seed, relative=True).points(experiment))
    test = initial_states(
        system, RandomStarts(box, n=args.test_ics, seed=args.seed + 1, relative=True).points(experiment)
    )
    if args.pareto is not None:
        return _run_pareto(args, system, experiment, train_exp, train, test, weights, constraints, warned)
    reach_starts = None
    if args.sampled_reach_weight > 0:
        points = RandomStarts(reach_box, n=args.reach_ics, seed=args.seed + 4, relative=True).points(experiment)
        reach_starts = initial_states(system, points)
    progress(f"tuning on {args.ics} starts ({args.horizon:g} s each{', robust' if args.robust else ''}) ...")
    try:
        res = tune(system, train_exp, train, settings, progress=progress, reach_starts=reach_starts)
    except ValueError as e:
        raise CliError(str(e)) from None
    n = sample_count(args.horizon, experiment.sample_period)
    exps = {"initial": experiment, "tuned": experiment}
    if res.velocity_cutoff is not None:
        exps["tuned"] = experiment.replace(velocity_cutoff=res.velocity_cutoff)
    key = noise_key(args, experiment)  # the experiment's own noise and jitter, where it has them
    progress("evaluating on the training and held-out starts in the sampled-data twin ...")
    report: dict = {"gains": {"initial": res.initial.as_dict(), "tuned": res.tuned.as_dict()}, "cost": {}}
    per_start = {}
    for split, starts in (("train", train), ("held_out", test)):
        report["cost"][split] = {}
        for label, g in (("initial", res.initial), ("tuned", res.tuned)):
            r = cost_report(system.replace(gains=g), exps[label], starts, n, weights, args.mode, key=key)
            report["cost"][split][label] = r["mean_cost"]
            report["cost"][split][f"{label}_converged_fraction"] = r["converged_fraction"]
            if split == "held_out":
                per_start[label] = r["costs"]
    ho = report["cost"]["held_out"]
    report["cost"]["held_out"]["relative_reduction"] = 1.0 - ho["tuned"] / ho["initial"]
    if args.robust:
        report["cost"]["held_out_plants"] = _held_out_plants(args, system, exps, test, n, weights, res, key, levels)
    if res.velocity_cutoff is not None:
        report["velocity_cutoff"] = {"initial": res.initial_velocity_cutoff, "tuned": res.velocity_cutoff}
    if args.reach_weight > 0 or args.sampled_reach_weight > 0:
        progress(f"judging the reach on {args.reach_test_ics} held-out starts of the reach box (DoA sweep) ...")
        report["sampled_reach"] = _held_out_reach(args, system, exps, reach_box, res)
    reach = jax.jit(lambda g: certified_reach(system.replace(gains=g), experiment))
    report["certified"] = {
        label: {k: float(v) for k, v in reach(g)._asdict().items()}
        for label, g in (("initial", res.initial), ("tuned", res.tuned))
    }
    report["margins"] = {
        "initial": constraint_margins(system.rig, res.initial, constraints),
        "tuned": constraint_margins(system.rig, res.tuned, constraints),
        "relative_margin": constraints.margin,
    }
    report["best_iteration"] = res.best_step
    report["settings"] = {
        "steps": args.steps,
        "ics": args.ics,
        "test_ics": args.test_ics,
        "box": {k: list(v) for k, v in box.items()},
        "box_relative_to_equilibrium": True,
        "robust": args.robust,
        "spread": args.spread,
        "rig_spread": args.rig_spread,
        "draw_noise": None if levels is None else list(levels[0]),
        "draw_jitter": None if levels is None else levels[1],
        "reach_weight": args.reach_weight,
        "sampled_reach_weight": args.sampled_reach_weight,
        "reach_box": {k: list(v) for k, v in reach_box.items()},
        "reach_ics": args.reach_ics,
        "reach_horizon_s": args.reach_horizon,
        "tune_cutoff": args.tune_cutoff,
        "aggregate": args.aggregate,
        "cvar_alpha": args.cvar_alpha,
        "horizon_s": args.horizon,
        "mode": args.mode,
        "fixed": list(fixed),
        "delta": args.delta,
        "halfwidth": args.halfwidth,
        "weights": weights._asdict(),
        "train_substeps": args.train_substeps,
        "evaluation_substeps": experiment.substeps,
    }
    report["units"] = {
        "cost": "J-like (see tuning._objective)",
        "box": "rad, rad/s (deviations)",
        "draw_noise": "rad, the highest drawn position-noise std (arm, pendulum)",
        "draw_jitter": "fraction of Ts, the highest drawn sample-period jitter",
        "certified": "halfwidth rad, level J, area rad^2/s (the (q2, dq2) slice of L_V(c*) at dq1 = 0)",
    }
    seeds = {"starts": args.seed, "held_out_starts": args.seed + 1}
    if args.sampled_reach_weight > 0:
        seeds["reach_starts"] = args.seed + 4
    if "sampled_reach" in report:
        seeds["held_out_reach_starts"] = args.seed + 5
    if args.robust:
        seeds.update(plant_draws=args.seed, held_out_plants=args.seed + 2)
        if levels is not None:
            seeds.update(training_noise=args.seed, held_out_noise=args.seed + 3)
    report.update(provenance(args, system, experiment, seeds))
    if (
        report["cost"]["held_out"]["initial_converged_fraction"] == 0
        and report["cost"]["held_out"]["tuned_converged_fraction"] == 0
    ):
        warn(
            f"no held-out start converged within --horizon {args.horizon:g} s, with either gain set: "
            "the horizon is too short or the box too wide, and the costs say little"
        )
    sr = report.get("sampled_reach")
    if sr is not None and sr["initial"]["converged_fraction"] == 0 and sr["tuned"]["converged_fraction"] == 0:
        warn(
            f"no held-out start of the reach box converged within {REACH_DURATION:g} s with either gain set: "
            "the box is too wide to compare reach (--reach-box)"
        )
    report["warnings"] = warned
    write_json(out / "result.json", report)
    write_history_csv(out / "history.csv", res.history)
    figures = {
        "cost_history": plot_cost_history(res.history),
        "held_out_costs": plot_cost_distribution(per_start["initial"], per_start["tuned"]),
    }
    show = test[: min(6, test.shape[0])]
    runs = {}
    for label, g in (("initial gains", res.initial), ("tuned gains", res.tuned)):
        s = system.replace(gains=g)
        ex = exps[label.split()[0]]
        runs[label] = np.asarray(jax.jit(jax.vmap(lambda x, s=s, ex=ex: ij.rollout(s, ex, x, n, key=key).x))(show))
    figures["responses"] = plot_responses(np.arange(n) * experiment.sample_period, runs, float(experiment.qd1))
    for name, fig in figures.items():
        save_figure(fig, out / f"{name}.png")
    lines = [
        f"held-out cost: initial {ho['initial']:.4g} -> tuned {ho['tuned']:.4g} "
        f"({100 * ho['relative_reduction']:.1f} % lower)",
        "initial gains: " + ", ".join(f"{k} = {v:.4g}" for k, v in res.initial.as_dict().items()),
        "tuned gains:   " + ", ".join(f"{k} = {v:.4g}" for k, v in res.tuned.as_dict().items()),
        f"converged held-out starts: {100 * ho['initial_converged_fraction']:.0f} % -> "
        f"{100 * ho['tuned_converged_fraction']:.0f} %",
    ]
    save_figure(summary_page("idapbc tune", lines, list(figures.values())), out / "summary.png")
    print(
        f"held-out cost: initial {ho['initial']:.4g} -> tuned {ho['tuned']:.4g} "
        f"({100 * report['cost']['held_out']['relative_reduction']:.1f} % lower)"
    )
    if args.robust:
        hp = report["cost"]["held_out_plants"]
        print(
            f"held-out cost over {hp['draws']} plants not trained on: mean initial {hp['initial']['mean']:.4g} -> "
            f"tuned {hp['tuned']['mean']:.4g}; worst / nominal initial {hp['initial']['worst_over_nominal']:.3f}, "
            f"tuned {hp['tuned']['worst_over_nominal']:.3f}"
        )
    if sr is not None:
        print(
            f"converged on {sr['starts']} held-out starts of the reach box (DoA sweep, {REACH_DURATION:g} s): "
            f"{100 * sr['initial']['converged_fraction']:.1f} % -> {100 * sr['tuned']['converged_fraction']:.1f} %"
            + ("" if sr["relative_change"] is None else f" ({100 * sr['relative_change']:+.1f} %)")
        )
    ci, ct = report["certified"]["initial"], report["certified"]["tuned"]
    print(
        f"certified L_V(c*): c* {ci['level']:.4g} -> {ct['level']:.4g} J, (q2, dq2) area {ci['area']:.4g} -> "
        f"{ct['area']:.4g} rad^2/s ({100 * (ct['area'] / ci['area'] - 1):+.1f} %)"
    )
    print("tuned gains: " + ", ".join(f"{k} = {v:.4g}" for k, v in res.tuned.as_dict().items()))
    print(f"wrote {out}/result.json, history.csv, cost_history.png, responses.png, held_out_costs.png, summary.png")
    return 0


TUNE = Command("tune", "batch-tune the gains inside the admissible set (A1)/(A3)", _args, _run)
