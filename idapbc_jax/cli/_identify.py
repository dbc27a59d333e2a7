"""``idapbc identify`` and ``idapbc excite``: friction identification from the command line."""

from __future__ import annotations

import argparse

import numpy as np

from identification import (
    MODELS,
    OBJECTIVES,
    PARAMETERS,
    FitSettings,
    FurutaModel,
    LogError,
    evaluate_free_run,
    excitation_profile,
    excitation_warnings,
    fit,
    free_run,
    load_log,
    parse_columns,
    write_report,
)

from ._common import CliError, Command, add_config_option, configured, progress, provenance, warn
from ._types import input_file, name_values, names_list, output_dir, output_file, positive_float, positive_int

__all__ = ["IDENTIFY", "EXCITE"]

_LOG = input_file(".csv", ".npz", ".mat")


def _identify_args(p: argparse.ArgumentParser) -> None:
    p.add_argument("log", type=_LOG, help="log file: .csv or .npz (t, q or q1[, q2], u) or the EMPS .mat")
    p.add_argument("--model", choices=tuple(MODELS), default="joint")
    p.add_argument(
        "--fit",
        type=names_list(PARAMETERS, "parameter"),
        default=("sigma0", "fc", "fv"),
        help="parameters to fit (default sigma0,fc,fv)",
    )
    p.add_argument(
        "--set",
        type=name_values(PARAMETERS, "--set"),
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
        default=30,
        help="Levenberg-Marquardt steps of the output-error stage at most (default 30)",
    )
    p.add_argument(
        "--objective",
        choices=OBJECTIVES,
        default="both",
        help="multiple-shooting windows, the whole log's simulation (output error), or both in turn (default)",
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
        default=None,
        help="a second log: multiple-shooting windows and the benchmark's free run (state fitted on its first 20 samples)",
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


def _identify(args: argparse.Namespace) -> int:
    system, experiment = configured(args)
    model = MODELS[args.model]() if args.model == "joint" else FurutaModel(rig=system.rig)
    try:
        log = load_log(args.log, model.n_joints, args.columns)
        val_log = load_log(args.validate, model.n_joints, args.columns) if args.validate else None
    except LogError as e:
        raise CliError(str(e)) from None
    sub = args.substeps or max(1, int(round(log.dt / 2.5e-4)))
    settings = FitSettings(
        window=args.window,
        substeps=sub,
        max_iter=args.max_iter,
        gn_iter=args.gn_iter,
        oe_iter=args.oe_iter,
        rtol=1e-8,
        objective=args.objective,
    )
    progress(f"fitting {','.join(args.fit)} of the {model.name} model to {log.t.size} samples ...")
    try:
        res = fit(log, model, args.fit, args.set, settings, progress=progress, noise=args.noise)
        validation = None
        run = None
        if val_log is not None:
            validation = evaluate_free_run(res, val_log, settings)
            if model.open_loop_stable:
                run = free_run(res, val_log, settings, noise=args.noise)
                validation["free_run"] = run.as_dict()
    except (ValueError, FloatingPointError) as e:
        raise CliError(str(e)) from None
    paths = write_report(res, args.out, settings, log.source, validation, provenance(args, system, experiment), run)
    for n, j in zip(res.noise, range(len(res.noise))):
        print(f"reading error of column {j + 1}: {n.kind}, std {n.std:.3g}")
    for k in res.names:
        print(f"{k:>8} = {res.values[k]:.6g} ± {res.std[k]:.3g}")
    for stage, q in res.stages.items():
        print(f"{stage:>10} stage: RMS error {q['rms']:.4g}, R² {q['r2']:.6f} ({q['stopped']})")
    if validation and val_log is not None:
        print(f"validation on {val_log.source}: windows RMS {validation['rms']:.4g}, R² {validation['r2']:.6f}")
        if run is not None:
            print(f"free run of {val_log.source}: RMSE {run.rmse:.4g}, fit {run.fit_percent:.2f} %, R² {run.r2:.6f}")
    for w in res.warnings:
        warn(w)
    print(f"wrote {args.out}/" + ", ".join(p.name for p in paths))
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


IDENTIFY = Command("identify", "fit Dahl friction (and inertia, offset) to a log", _identify_args, _identify)
EXCITE = Command("excite", "write a torque profile for identifying the Dahl parameters", _excite_args, _excite)
