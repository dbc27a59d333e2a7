"""``idapbc tune``: batch gain tuning from the command line, an adapter of :mod:`tuning`: parse,
resolve the settings, call ``tune``/``pareto_tune`` and ``evaluate``, print and write."""

from __future__ import annotations

import argparse
import math

import tuning as tn
from idapbc_jax import GAIN_NAMES, Loop
from idapbc_jax.doa import START_NAMES, SweepFidelity, initial_states
from idapbc_jax.twin import method_names

from . import _common as c
from . import _types as ty
from ._design import UNSTABLE_EXIT

__all__ = ["TUNE"]

AGGREGATES = {"mean": lambda alpha: tn.Mean(), "max": lambda alpha: tn.Worst(), "cvar": tn.CVaR}
"""The one mapping of --aggregate's names to the library's aggregates."""
_box = ty.named_range(START_NAMES, "start component", points=False, value=ty.component_value(math.pi))
_BOXES = "q1=-0.5:0.5 q2=-0.15:0.15 dq1=-0.5:0.5 dq2=-0.5:0.5", "q1=-1:1 q2=-0.6:0.6 dq1=-2:2 dq2=-4:4"
_WEIGHTS = ("q1", "q2", "u", "saturation", "failure")
_OPTIONS = (  # flag, type, default, help (the defaults are the library's)
    ("--steps", ty.positive_int, 15, "optimiser iterations"),
    ("--ics", ty.positive_int, 8, "training starts"),
    ("--test-ics", ty.positive_int, 32, "held-out starts"),
    ("--spread", ty.nonneg_float, 0.2, "relative friction spread of --robust"),
    ("--rig-spread", ty.nonneg_float, 0.0, "--robust: relative spread of the rig's masses and inertias (a1..a4)"),
    ("--draw-noise", ty.float_list(None, "ARM[,PENDULUM]"), None, "--robust: draw the encoders' noise std up to [rad]"),
    ("--draw-jitter", ty.fraction, None, "--robust: draw the sample-period jitter up to this fraction of Ts"),
    ("--draws", ty.positive_int, 3, "plant draws of --robust"),
    ("--cvar-alpha", ty.positive_float, 0.5, "--aggregate cvar: the mean of the worst ceil(alpha K) of K draws"),
    ("--reach-weight", ty.nonneg_float, 0.0, "w of the certified-reach term -w log(A/A0), A the area of L_V(c*)"),
    ("--sampled-reach-weight", ty.nonneg_float, 0.0, "w of -w log(S/S0), S a smooth converged fraction of --reach-box"),
    ("--reach-ics", ty.positive_int, 128, "training starts of the reach term"),
    ("--reach-horizon", ty.positive_float, 4.0, "rollout length of the reach term [s]"),
    ("--reach-test-ics", ty.positive_int, 512, "held-out reach starts, judged by the DoA sweep for 8 s"),
    ("--points", ty.positive_int, 8, "weightings on the --pareto front"),
    ("--horizon", ty.positive_float, 5.0, "rollout length [s]"),
    ("--lr", ty.positive_float, 0.05, "Adam learning rate"),
    ("--train-substeps", ty.positive_int, tn.TRAINING_SCHEME.substeps, "plant sub-steps while training"),
    *((f"--w-{k}", ty.nonneg_float, getattr(tn.CostWeights(), k), f"weight of {k}") for k in _WEIGHTS),
)


def _args(p: argparse.ArgumentParser) -> None:
    for flag, kind, default, text in _OPTIONS:
        meta = "ARM[,PENDULUM]" if flag == "--draw-noise" else None
        p.add_argument(flag, type=kind, default=default, metavar=meta, help=f"{text} (default {default})")
    for flag, default in (("--box", _BOXES[0]), ("--reach-box", _BOXES[1])):
        p.add_argument(flag, nargs="+", type=_box, metavar="NAME=LO:HI", default=None, help=f"default {default}")
    p.add_argument("--robust", action="store_true", help="average the cost over plant draws (friction, rig)")
    p.add_argument("--aggregate", choices=tuple(AGGREGATES), default="mean", help="--robust: over the draws")
    p.add_argument("--pareto", type=ty.names_list(tn.PARETO_OBJECTIVES, "objective"), default=None, metavar="OBJ,OBJ")
    p.add_argument("--tune-cutoff", action="store_true", help="also tune the velocity filter's corner")
    p.add_argument("--allow-unstable", action="store_true", help="exit 0 even when no held-out start converges")
    p.add_argument(
        "--initial",
        choices=tn.INITIAL_GAINS,
        default="auto",
        help="the gains tuning starts from: the configuration's (--gains, [gains]), a design for the rig (as idapbc "
        "design), or auto (default): the design where the rig is not the paper's and no gains are given",
    )
    p.add_argument("--mode", type=ty.loop, choices=Loop, default=Loop.SAMPLED)
    p.add_argument(
        "--train-integrator",
        choices=method_names("integrator"),
        default=tn.TRAINING_SCHEME.integrator.name,
        help="while training",
    )
    p.add_argument("--fix", type=ty.names_list(GAIN_NAMES, "gain"), default=(), help="gains to keep fixed, e.g. k1,k2")
    p.add_argument("--halfwidth", type=ty.angle(1.0, "--halfwidth"), default=None, help="Md > 0 on |q2 - pi| <= this")
    c.add_qd1_option(p)
    p.add_argument(
        "--out", type=ty.output_dir, required=True, help="output directory (made once the input is accepted)"
    )
    c.add_system_options(p)  # the initial gains (--gains FILE continues a tuning), the plant's friction
    c.add_experiment_options(p)


def _check_flags(args) -> None:
    sensors = args.draw_noise is not None or args.draw_jitter is not None
    if args.robust and args.spread == 0 and args.rig_spread == 0 and not sensors:
        raise c.CliError("--robust needs a --spread, a --rig-spread, a --draw-noise or a --draw-jitter above 0")
    if sensors and not args.robust:
        raise c.CliError("--draw-noise and --draw-jitter are draws of --robust: add --robust")
    if args.pareto is not None:
        if not 2 <= len(args.pareto) <= 3 or args.points < 2:
            raise c.CliError(f"--pareto trades 2 or 3 objectives on --points >= 2, got {','.join(args.pareto)}")
        for flag, on in (("--robust", args.robust), ("--fix", bool(args.fix)), ("--tune-cutoff", args.tune_cutoff)):
            if on:
                raise c.CliError(f"--pareto does not combine with {flag} (the front weighs reach itself)")
        if args.reach_weight > 0 or args.sampled_reach_weight > 0:
            raise c.CliError("--pareto does not combine with --reach-weight or --sampled-reach-weight")


def _settings(args) -> tuple[tn.TuneSettings, tn.PlantSpread | None]:
    spread = None
    if args.robust:
        noise = None if args.draw_noise is None else tuple(args.draw_noise)
        fr, rig = (args.spread,) * 3 if args.spread > 0 else None, args.rig_spread if args.rig_spread > 0 else None
        spread = tn.PlantSpread(fr, rig, noise, args.draw_jitter, args.draws)
    weights = tn.CostWeights(**{k: getattr(args, f"w_{k}") for k in _WEIGHTS})
    reach = {"reach_weight": args.reach_weight, "sampled_reach_weight": args.sampled_reach_weight}
    objective = tn.ObjectiveSettings(
        args.horizon,
        args.mode,
        weights,
        sampled_reach_horizon=args.reach_horizon,
        tune_cutoff=args.tune_cutoff,
        training=SweepFidelity(args.train_integrator, args.train_substeps),
        **reach,
    )
    optimiser = tn.OptimiserSettings(steps=args.steps, learning_rate=args.lr)
    robustness = tn.Robustness(spread, AGGREGATES[args.aggregate](args.cvar_alpha))
    constraints = tn.GainConstraints(delta=args.delta, halfwidth=args.halfwidth)
    return tn.TuneSettings(optimiser, objective, robustness, constraints, args.fix, args.seed), spread


def _run(args: argparse.Namespace) -> int:
    _check_flags(args)
    system, experiment = c.build_system(args), c.build_experiment(args)
    settings, spread = _settings(args)  # a ParameterError (exit 2) before anything is written
    designed = tn.designs_initial_gains(system, args.initial)
    settings.check(system, experiment, gains=not designed)  # the designed gains are admissible by construction
    warned: list[str] = []  # each warning goes to stderr and into result.json

    def warn(msg: str) -> None:
        warned.append(msg)
        c.warn(msg)

    system, initial, design_warnings = tn.initial_gains(system, experiment, args.initial, progress=c.progress)
    if designed:
        settings.check(system, experiment)  # the designed gains, as the config's were above
    for msg in design_warnings:
        warn(f"the initial design: {msg}")

    box = dict(tn.TRAINING_RANGES) if args.box is None else c.unique_names(args.box, "--box")
    reach_box = dict(tn.REACH_RANGES) if args.reach_box is None else c.unique_names(args.reach_box, "--reach-box")
    for msg in tn.setup_warnings(system, box, args.horizon):
        warn(msg)
    counts = dict(training_starts=args.ics, held_out_starts=args.test_ics, reach_starts=args.reach_ics)
    counts.update(held_out_reach_starts=args.reach_test_ics)
    sets = tn.start_sets(box, reach_box, counts, args.sampled_reach_weight > 0, args.reach_weight > 0)
    drawn = tn.draw_starts(experiment, sets, args.seed)
    train, test = initial_states(system, drawn["training_starts"]), initial_states(system, drawn["held_out_starts"])
    out = args.out
    recorded = dict(ics=args.ics, test_ics=args.test_ics, box=box, reach_box=reach_box, reach_ics=args.reach_ics)
    # the training scheme is recorded once, as objective.training
    recorded.update(delta=args.delta, evaluation_substeps=experiment.substeps)
    recorded.update(initial_gains=initial)
    if args.pareto is not None:
        return _run_pareto(args, system, experiment, train, test, settings, recorded, warned)
    reach_starts = initial_states(system, drawn["reach_starts"]) if "reach_starts" in drawn else None
    c.progress(f"tuning on {args.ics} starts ({args.horizon:g} s each{', robust' if args.robust else ''}) ...")
    res = tn.tune(system, experiment, train, settings, progress=c.progress, reach_starts=reach_starts)
    c.progress("evaluating on the training and held-out starts in the sampled-data twin ...")
    o = settings.objective
    held = None if spread is None else spread.replace(draws=tn.HELD_OUT_PLANTS)
    spec = tn.HeldOut(
        system, experiment, test, o.horizon, o.weights, o.mode, train, held, drawn.get("held_out_reach_starts")
    )
    res = tn.evaluate(res, spec.replace(constraints=settings.constraints, seed=args.seed))
    res = res.replace(settings={**(res.settings or {}), **recorded}, streams=(*drawn, *res.streams))
    for msg in tn.evaluation_warnings(res, spec):
        warn(msg)
    report = {**res.to_json(), "units": {"cost": "J-like (see tuning._objective)", "box": "rad, rad/s (deviations)"}}
    report.update(
        c.provenance(args, system, experiment, report["seeds"]), warnings=warned, stabilised=tn.stabilised(res)
    )
    c.write_result(out / "result.json", report)
    lines = tn.write_outputs(out, report, res, spec)
    print("\n".join(line for line in lines if not line.startswith(("initial gains", "tuned gains"))))
    print("tuned gains: " + ", ".join(f"{k} = {v:.4g}" for k, v in res.tuned.as_dict().items()))
    print(f"wrote {out}/" + ", ".join(("result.json", *tn.OUTPUT_FILES)))
    return 0 if report["stabilised"] or args.allow_unstable else UNSTABLE_EXIT


def _run_pareto(args, system, experiment, train, test, settings, recorded, warned) -> int:
    ps = tn.ParetoSettings(settings.optimiser, settings.objective, settings.constraints, settings.seed)
    c.progress(f"tuning a front of {args.points} weightings of {', '.join(args.pareto)} on {args.ics} starts ...")
    front = tn.pareto_tune(system, experiment, train, test, args.pareto, args.points, ps, progress=c.progress)
    report = {"result": "tune-pareto", "pareto": front.as_dict(), "settings": {**recorded, "points": args.points}}
    report["units"] = {"accuracy": "held-out tracking cost without effort", "reach": "rad^2/s", "effort": "N^2 m^2 s"}
    seeds = {"seed": args.seed, "streams": ["training_starts", "held_out_starts", "dither", "pareto_weights"]}
    report.update(c.provenance(args, system, experiment, seeds), warnings=warned)
    c.write_result(args.out / "pareto.json", report)
    print("\n".join(front.save(args.out)) + f"\nwrote {args.out}/pareto.json, pareto.png, summary.png")
    return 0


TUNE = c.Command("tune", "batch-tune the gains inside the admissible set (A1)/(A3)", _args, _run)
