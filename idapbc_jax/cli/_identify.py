"""``idapbc identify`` and ``idapbc excite``: friction identification from the command line."""

from __future__ import annotations

import argparse
import math
from dataclasses import replace
from pathlib import Path
from typing import Any

import numpy as np

from idapbc_jax import Dahl, Experiment, Gains, ParameterError, Rig, System
from idapbc_jax.io import CONFIG_KEYS, config_dict, write_json
from identification import (
    ALL_PARAMETERS,
    ASYMMETRIC_PARAMETERS,
    FRICTION_MODELS,
    JOINT_KINDS,
    LUGRE_PARAMETERS,
    MISFIT_LOSS,
    MODELS,
    RESTART_CEILING_LOSS,
    ClosedLoop,
    FitSettings,
    FurutaModel,
    LogError,
    Model,
    Objective,
    check_start_value,
    compare_models,
    excitation_profile,
    excitation_warnings,
    fit,
    join_logs,
    joint_model,
    load_log,
    parse_columns,
    threads,
    torque_from_voltage,
    validate,
    write_report,
)

from ._common import CliError, Command, add_config_option, configured, progress, provenance, warn
from ._types import (
    input_file,
    name_values,
    names_list,
    nonneg_int,
    objective,
    output_dir,
    output_file,
    positive_float,
    positive_int,
)

__all__ = ["IDENTIFY", "EXCITE"]

_LOG = input_file(".csv", ".npz", ".mat", ".tdms")


def _identify_args(p: argparse.ArgumentParser) -> None:
    p.add_argument(
        "log",
        type=_LOG,
        nargs="+",
        help="log file(s): .csv or .npz (t, q or q1[, q2], u), .mat (QUARC, Simulink, EMPS) or LabVIEW .tdms; several "
        "experiments on one rig are "
        "fitted together, no window spanning two of them",
    )
    p.add_argument("--model", choices=tuple(MODELS), default="joint")
    p.add_argument(
        "--friction-model",
        type=names_list(FRICTION_MODELS, "friction model"),
        default=("dahl",),
        help="dahl (default), lugre, or both as dahl,lugre: each is fitted, the first is the result, and "
        "the models are compared by AIC/BIC (on --validate's free run when given); joint model only",
    )
    p.add_argument(
        "--asymmetric",
        action="store_true",
        help="a Coulomb level of its own for negative velocities (parameter fc_neg; fc is then fc+); joint model only",
    )
    p.add_argument(
        "--joint",
        choices=JOINT_KINDS[:2],
        default=None,
        help="the joint's kind, which sets the units of the results and figures (rotary: rad, N m; prismatic: m, "
        "N); joint model only (default: the kind the log's format names, prismatic for the EMPS benchmark's .mat "
        "files; else the log's units, not named)",
    )
    p.add_argument(
        "--fit",
        type=names_list(ALL_PARAMETERS, "parameter"),
        default=None,
        help="parameters to fit (default sigma0,fc,fv); each model also fits what it adds (lugre: sigma1,fs,vs; "
        "--asymmetric: fc_neg) unless --set fixes it; with several models, a name applies to those that have it",
    )
    p.add_argument(
        "--set",
        type=name_values(ALL_PARAMETERS, "--set"),
        default={},
        help="NAME=VALUE,...: fixed values or starting values",
    )
    p.add_argument("--window", type=positive_float, default=0.5, help="multiple-shooting window [s] (default 0.5)")
    p.add_argument("--substeps", type=positive_int, default=None, help="integrator steps per sample")
    p.add_argument("--max-iter", type=positive_int, default=60, help="L-BFGS iterations at most (default 60)")
    p.add_argument(
        "--gn-iter", type=positive_int, default=40, help="Levenberg-Marquardt steps after L-BFGS at most (default 40)"
    )
    p.add_argument(
        "--oe-iter",
        type=positive_int,
        default=40,
        help="Levenberg-Marquardt steps of the output-error stage at most, for each of its starts (default 40)",
    )
    p.add_argument(
        "--restarts",
        type=nonneg_int,
        default=2,
        help=f"when the windows end above {math.sqrt(MISFIT_LOSS):.2g} reading errors, run them again from up to "
        "this many of the next sigma0 candidates and keep the lowest loss; before the output error, not from "
        f"above {math.sqrt(RESTART_CEILING_LOSS):.0f} reading errors (default 2; 0 turns it off)",
    )
    p.add_argument(
        "--objective",
        type=objective,
        choices=Objective,
        default=Objective.BOTH,
        help="multiple-shooting windows, the whole log's simulation (output error), or both in turn (default)",
    )
    p.add_argument(
        "--loop",
        choices=("open", "closed"),
        default="open",
        help="open (default): the log's torque drives the model; closed: the log was recorded under the controller "
        "of --config (gains, qd1, encoders, velocity estimator, observer), which the fit simulates sample by sample "
        "and whose torque it matches too (Furuta model only)",
    )
    p.add_argument(
        "--noise",
        type=positive_float,
        default=None,
        help="std of the reading error [rad or m] (default: measured from the log: grid step/sqrt(12) or white noise)",
    )
    p.add_argument(
        "--validate",
        type=_LOG,
        nargs="+",
        default=None,
        help="other log(s) of the rig: their k-step-ahead prediction (--validate-horizon) by the fit and by the start "
        "values, and, for one log of the joint model, the benchmark's free run (state fitted on its first 20 samples)",
    )
    p.add_argument(
        "--validate-horizon",
        type=positive_float,
        default=None,
        metavar="SECONDS",
        help="the k-step-ahead prediction of --validate's log: windows of this length, each from its measured start "
        "(default: two periods of the pendulum's swing for the Furuta model, the fit's window for the joint model)",
    )
    p.add_argument(
        "--input",
        choices=("torque", "voltage"),
        default="torque",
        help="what the logs' u is: the torque [N m] (default), or the motor's voltage [V], converted to the torque "
        "command n kt V / R by the config's [motor] (Furuta model; the model feels the motor's back-EMF either way)",
    )
    p.add_argument(
        "--columns",
        type=_columns,
        default=None,
        help="map the log's columns: t=time_s,q=theta*0.001,u=torque (NAME=COLUMN[*SCALE]; headers match in any case)",
    )
    p.add_argument("--out", type=output_dir, required=True, help="output directory")
    add_config_option(p)


def _columns(text: str) -> dict[str, str]:
    try:
        return parse_columns(text)
    except LogError as e:
        raise argparse.ArgumentTypeError(str(e)) from None


def _models(args: argparse.Namespace, system) -> list[Model]:
    """The models to fit, checked against --fit and --set before any work."""
    if args.model == "joint":
        kind = args.joint or JOINT_KINDS[-1]
        models: list[Model] = [joint_model(f, args.asymmetric, kind) for f in args.friction_model]
    else:
        if args.friction_model != ("dahl",) or args.asymmetric:
            raise CliError(
                "--friction-model lugre and --asymmetric are for --model joint: the Furuta plant's friction is the "
                "core's symmetric Dahl model"
            )
        if args.joint is not None:
            raise CliError("--joint is for --model joint: the Furuta plant's joints are rotary")
        models = [FurutaModel.of(system)]  # the config's rig and friction: the fit's start
    if args.loop == "closed" and args.model != "furuta":
        raise CliError("--loop closed is for --model furuta: a log recorded under the IDA-PBC controller")
    for k, v in args.set.items():  # the values a fit cannot start from, before any work
        try:
            check_start_value(k, v)
        except ParameterError as e:
            raise CliError(f"--set {k}={v:g}: {e}") from None
    for k in list(args.fit or ()) + list(args.set):
        if not any(k in m.parameter_names for m in models):
            kinds = " or ".join(("asymmetric " if m.asymmetric_coulomb else "") + m.friction_model for m in models)
            raise CliError(
                f"{k!r} is not a parameter of the {kinds} {models[0].name} model; its parameters are "
                f"{', '.join(dict.fromkeys(n for m in models for n in m.parameter_names))}"
            )
    return models


def _fit_names(model: Model, args: argparse.Namespace) -> tuple[str, ...]:
    """What to fit in ``model``: the names of --fit (default sigma0,fc,fv) it has, and the
    parameters its friction model adds (LuGre's sigma1, fs, vs; fc_neg) unless --set fixes them."""
    asked = args.fit or ("sigma0", "fc", "fv")
    own = LUGRE_PARAMETERS + ASYMMETRIC_PARAMETERS
    extra = tuple(k for k in own if k in model.parameter_names and k not in args.set)
    return tuple(k for k in asked if k in model.parameter_names) + tuple(k for k in extra if k not in asked)


_READ_FROM_THE_LOG = (
    *("sample_period", "substeps", "counts_arm", "counts_pendulum"),
    *("noise_arm", "noise_pendulum", "sample_jitter", "quantization"),
)
"""The [experiment] keys a closed-loop fit takes from elsewhere: the log's sample period and its
readings (their own quantisation, noise and timing), and the fit's own sub-steps (--substeps)."""


def _set_keys(system: System, experiment: Experiment) -> dict[str, list[str]]:
    """The configuration's keys, by table, whose values are not the defaults."""
    objects: dict[str, tuple[Any, Any]] = {
        "rig": (system.rig, Rig()),
        "friction": (system.friction, Dahl()),
        "gains": (system.gains, Gains()),
        "model_rig": (system.controller_rig, system.rig),
        "model_friction": (system.controller_friction, system.friction),
    }
    if system.motor is not None:  # every key of a [motor] table is set: a motor is not a default
        objects["motor"] = (system.motor, None)
    keys = {
        table: [k for k in CONFIG_KEYS[table] if default is None or getattr(obj, k) != getattr(default, k)]
        for table, (obj, default) in objects.items()
    }
    # the twin's settings as the configuration writes them (a method's own, such as the filter's corner, too)
    written, default_twin = (
        config_dict(system, experiment)["experiment"],
        config_dict(System(), Experiment())["experiment"],
    )
    keys["experiment"] = [k for k in CONFIG_KEYS["experiment"] if written.get(k) != default_twin.get(k)]
    if system.motor is not None:  # the torque limit is the motor's, not a key of the user's
        keys["experiment"] = [k for k in keys["experiment"] if k != "torque_limit"]
    return keys


def _unused_settings(system: System, experiment: Experiment, model: Model, closed: bool, log_dt: float) -> list[str]:
    """A warning for each group of configuration keys that this fit does not use (none when all are)."""
    keys = _set_keys(system, experiment)
    unused: list[str] = []
    why = ""
    if model.name != "furuta":
        unused = [f"[{t}] {k}" for t, ks in keys.items() for k in ks]
        why = "they describe the Furuta rig and its controller; the joint model starts from the log alone (IDIM-LS)"
    elif not closed:
        unused = [f"[{t}] {k}" for t in ("gains", "model_rig", "model_friction", "experiment") for k in keys[t]]
        why = "they set the controller and the twin, which identify uses only with --loop closed"
    else:
        unused = [f"[experiment] {k}" for k in keys["experiment"] if k in _READ_FROM_THE_LOG]
        why = (
            "a closed-loop fit takes the sample period and the readings' quantisation, noise and timing from the "
            "log, and integrates with --substeps"
        )
    out = [f"the configuration's {', '.join(unused)} are not used by this fit: {why}"] if unused else []
    if closed and "sample_period" in keys["experiment"] and abs(float(experiment.sample_period) - log_dt) > 1e-9:
        out.append(
            f"the controller runs at the log's sample period {log_dt:.6g} s, not [experiment] sample_period "
            f"{float(experiment.sample_period):.6g} s"
        )
    return out


def _identify(args: argparse.Namespace) -> int:
    try:
        threads()  # IDAPBC_THREADS, checked before any work
    except ParameterError as e:
        raise CliError(str(e)) from None
    system, experiment = configured(args)
    models = _models(args, system)
    model = models[0]
    if args.input == "voltage" and system.motor is None:
        raise CliError("--input voltage needs the motor that turns volts into torque: a [motor] table in --config")
    if args.input == "voltage" and model.name != "furuta":
        raise CliError("--input voltage is for the Furuta model (--model furuta): the joint model's input is a force")
    if args.validate_horizon is not None and not args.validate:
        raise CliError("--validate-horizon is the prediction horizon on --validate's log: give --validate")
    try:
        log = join_logs([load_log(p, model.n_joints, args.columns) for p in args.log])
        val_log = (
            join_logs([load_log(p, model.n_joints, args.columns) for p in args.validate]) if args.validate else None
        )
        if val_log is not None and abs(val_log.dt - log.dt) > 1e-3 * log.dt:
            raise LogError(
                f"{val_log.sources[0]}: sample period {val_log.dt:.6g} s, the fitted log's is {log.dt:.6g} s: "
                "validate on logs of the same sample period"
            )
    except LogError as e:
        raise CliError(str(e)) from None
    if args.model == "joint" and args.joint is None and log.joint is not None:  # the units the format names
        models = [joint_model(f, args.asymmetric, log.joint) for f in args.friction_model]
        model = models[0]
    if args.input == "voltage":  # volts to the torque command g V; the model of the rig adds the back-EMF
        log = torque_from_voltage(log, system.motor)
        val_log = None if val_log is None else torque_from_voltage(val_log, system.motor)
    several = len(log.segments) > 1
    if several and args.loop == "closed":
        raise CliError("--loop closed takes one log: the controller is replayed over the whole record")
    if several and args.objective is Objective.SIMULATION:
        raise CliError(
            f"--objective simulation simulates one whole log; {len(log.segments)} logs are fitted on their windows "
            "(--objective windows or both)"
        )
    if val_log is not None and len(val_log.segments) > 1 and args.loop == "closed":
        raise CliError("--loop closed validates on one log: the controller is replayed over the whole record")
    if args.validate_horizon is not None and val_log is not None:
        for (a, b), src in zip(val_log.segments, val_log.sources):
            duration = float(val_log.t[b - 1] - val_log.t[a])
            if args.validate_horizon > duration:
                raise CliError(
                    f"--validate-horizon {args.validate_horizon:g} s is longer than {src} ({duration:.3g} s)"
                )
    sub = args.substeps or max(1, int(round(log.dt / 2.5e-4)))
    settings = FitSettings(
        window=args.window,
        substeps=sub,
        max_iter=args.max_iter,
        gn_iter=args.gn_iter,
        oe_iter=args.oe_iter,
        restarts=args.restarts,
        rtol=1e-8,
        objective=args.objective,
    )
    loop = ClosedLoop(system, experiment) if args.loop == "closed" else None
    if loop is not None:
        try:  # the controller's settings checked against the logged torque before any fit
            loop.prepare(log)
            if val_log is not None:
                loop.prepare(val_log)
        except (ParameterError, LogError) as e:
            raise CliError(str(e)) from None
    unused = tuple(_unused_settings(system, experiment, model, loop is not None, float(log.dt)))
    for w in unused:  # said before the fit, and kept in the result
        warn(w)
    fits, runs, predicted = [], [], []
    for m in models:
        names = _fit_names(m, args)
        values = {k: v for k, v in args.set.items() if k in m.parameter_names}
        progress(
            f"fitting {','.join(names)} of the {m.name} model ({m.friction_model} friction) to {log.t.size} samples"
            + (f" of {len(log.segments)} logs" if several else "")
            + " ..."
        )
        try:
            r = fit(log, m, names, values, settings, progress=progress, noise=args.noise, loop=loop)
            run, predictions = None, None
            if val_log is not None:
                # the start: the config's values, and --set's
                start = m.with_parameters(**values) if values else m
                checked = validate(r, start, val_log, settings, loop, args.validate_horizon, noise=args.noise)
                r, run = checked.result, checked.free_run
                predictions = (checked.prediction, checked.start_prediction)
        except (ParameterError, LogError, FloatingPointError) as e:  # the log or the settings, or a diverged fit
            raise CliError(str(e)) from None
        fits.append(r)
        runs.append(run)
        predicted.append(predictions)
    comparison = None
    if len(fits) > 1:
        have_runs = all(r is not None for r in runs)
        comparison = compare_models(fits, [r for r in runs if r is not None] if have_runs else None)
    meta = provenance(args, system, experiment)  # {"provenance": ..., "config": ...}: fields of the result
    fits = [replace(r, **meta, warnings=(*unused, *r.warnings)) for r in fits]
    res, run = fits[0], runs[0]
    paths = write_report(res, args.out, run, comparison, predicted[0])
    for r, fr, pr in zip(fits[1:], runs[1:], predicted[1:]):
        paths += write_report(r, Path(args.out) / r.model.friction_model, fr, predictions=pr)
    if comparison is not None:
        write_json(Path(args.out) / "comparison.json", {**comparison.as_dict(), **meta})
        paths.append(Path(args.out) / "comparison.json")
    for r in fits[1:]:
        print(f"[{r.model.friction_model}] " + ", ".join(f"{k} = {r.values[k]:.6g} ± {r.std[k]:.3g}" for k in r.names))
        for w in r.warnings[len(unused) :]:
            warn(f"[{r.model.friction_model}] {w}")
    if comparison is not None:
        for line in comparison.table():
            print(line)
    if len(fits) > 1:
        print(f"[{res.model.friction_model}] (the result in {args.out}/result.json):")
    if res.loop.get("loop") == "closed":
        lp = res.loop
        print(
            f"closed loop: controller replayed on the readings to {100 * lp['replay_torque_mismatch']:.2g} % of the "
            f"logged torque, compensation on {100 * lp['compensation_on_fraction']:.0f} % of the samples; "
            f"torque RMS error {lp['torque_rms_error']:.4g} N m (torque std {lp['torque_std']:.3g} N m)"
        )
    for n, j in zip(res.noise, range(len(res.noise))):
        print(f"reading error of column {j + 1}: {n.kind}, std {n.std:.3g}")
    for k in res.names:
        print(f"{k:>8} = {res.values[k]:.6g} ± {res.std[k]:.3g}")
    for stage, q in res.stages.items():
        print(f"{stage:>10} stage: RMS error {q['rms']:.4g}, R² {q['r2']:.6f} ({q['stopped']})")
    if res.training_free_run is not None:
        tr = res.training_free_run
        print(
            f"free run of the fitted log (state from its first {tr['state_samples']} samples): RMSE {tr['rmse']:.4g}, "
            f"fit {tr['fit_percent']:.2f} %"
        )
    if res.validation and val_log is not None:
        v = res.validation
        print(
            f"validation on {val_log.source}: {v['steps']}-step ({v['horizon_s']:.3g} s) prediction RMS {v['rms']:.4g}, "
            f"R² {v['r2']:.6f}; from the start values: RMS {v['start_values']['rms']:.4g}, "
            f"R² {v['start_values']['r2']:.6f}"
        )
        if run is not None:
            print(f"free run of {val_log.source}: RMSE {run.rmse:.4g}, fit {run.fit_percent:.2f} %, R² {run.r2:.6f}")
    for w in res.warnings[len(unused) :]:  # the configuration's were said before the fit
        warn(w)
    print(f"wrote {args.out}/" + ", ".join(str(Path(p).relative_to(Path(args.out))) for p in paths))
    return 0


def _excite_args(p: argparse.ArgumentParser) -> None:
    p.add_argument("--duration", type=positive_float, required=True, help="profile length [s]")
    p.add_argument("--ts", type=positive_float, default=2.5e-3, help="sample period [s] (default 0.0025)")
    p.add_argument(
        "--fc", type=positive_float, default=None, help="expected Coulomb level [N m] (default 0.745, or --config)"
    )
    p.add_argument("--torque-limit", type=positive_float, default=None, help="[N m] (default 4, or --config)")
    p.add_argument("--out", type=output_file(".csv"), required=True, help="CSV file to write (columns t,u)")
    add_config_option(p)


def _excite(args: argparse.Namespace) -> int:
    system, experiment = configured(args)
    fc = float(system.friction.fc) if args.fc is None else args.fc
    limit = float(experiment.torque_limit) if args.torque_limit is None else args.torque_limit
    for w in excitation_warnings(args.duration, fc, limit):
        warn(w)
    try:
        t, u = excitation_profile(args.duration, args.ts, fc, limit)
    except ValueError as e:
        raise CliError(str(e)) from None
    np.savetxt(args.out, np.column_stack([t, u]), delimiter=",", header="t,u", comments="", fmt="%.12g")
    print(f"wrote {args.out} ({t.size} samples, |u| <= {np.abs(u).max():.3g} N m)")
    return 0


IDENTIFY = Command("identify", "fit Dahl or LuGre friction (and inertia, offset) to a log", _identify_args, _identify)
EXCITE = Command("excite", "write a torque profile for identifying the Dahl parameters", _excite_args, _excite)
