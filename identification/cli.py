"""``idapbc identify`` and ``idapbc excite``."""

from __future__ import annotations

import argparse
import math

from idapbc_jax._cli import CliError, out_dir, out_file, positive_float, positive_int, progress, register

from ._models import PARAMETERS


def _names(text: str) -> tuple[str, ...]:
    names = tuple(s.strip() for s in text.split(",") if s.strip())
    for n in names:
        if n not in PARAMETERS:
            raise argparse.ArgumentTypeError(f"unknown parameter {n!r}; choose from {', '.join(PARAMETERS)}")
    if not names or len(set(names)) != len(names):
        raise argparse.ArgumentTypeError(f"name each parameter once, got {text!r}")
    return names


def _assignments(text: str) -> dict[str, float]:
    out = {}
    for part in (s.strip() for s in text.split(",") if s.strip()):
        if "=" not in part:
            raise argparse.ArgumentTypeError(f"--set takes NAME=VALUE pairs, got {part!r}")
        k, v = part.split("=", 1)
        k = k.strip()
        if k not in PARAMETERS:
            raise argparse.ArgumentTypeError(f"unknown parameter {k!r} in --set; choose from {', '.join(PARAMETERS)}")
        try:
            val = float(v)
        except ValueError:
            raise argparse.ArgumentTypeError(f"--set {k}: {v!r} is not a number") from None
        if not math.isfinite(val):
            raise argparse.ArgumentTypeError(f"--set {k}: value must be finite")
        out[k] = val
    return out


def _identify_args(p: argparse.ArgumentParser) -> None:
    p.add_argument("log", help="log file: .csv or .npz (t, q or q1[, q2], u) or the EMPS .mat")
    p.add_argument("--model", choices=("joint", "furuta"), default="joint")
    p.add_argument(
        "--fit", type=_names, default=("sigma0", "fc", "fv"), help="parameters to fit (default sigma0,fc,fv)"
    )
    p.add_argument("--set", type=_assignments, default={}, help="NAME=VALUE,...: fixed values or starting values")
    p.add_argument("--window", type=positive_float, default=0.5, help="multiple-shooting window [s] (default 0.5)")
    p.add_argument("--substeps", type=positive_int, default=None, help="integrator steps per sample")
    p.add_argument("--max-iter", type=positive_int, default=60, help="L-BFGS iterations at most (default 60)")
    p.add_argument("--validate", default=None, help="a second log to validate on")
    p.add_argument("--out", required=True, help="output directory")


def _identify(args) -> int:
    from ._fit import FitSettings, evaluate_free_run, fit
    from ._logs import LogError, load_log
    from ._report import result_dict, write_plots

    out = out_dir(args.out)
    try:
        log = load_log(args.log, args.model)
        val_log = load_log(args.validate, args.model) if args.validate else None
    except LogError as e:
        raise CliError(str(e)) from None
    sub = args.substeps or max(1, int(round(log.dt / 2.5e-4)))
    settings = FitSettings(window=args.window, substeps=sub, max_iter=args.max_iter, rtol=1e-8)
    progress(f"fitting {','.join(args.fit)} of the {args.model} model to {log.t.size} samples ...")
    try:
        res = fit(log, args.model, args.fit, args.set, settings, progress=progress)
    except (ValueError, FloatingPointError) as e:
        raise CliError(str(e)) from None
    validation = None
    if val_log is not None:
        try:
            validation = evaluate_free_run(res, val_log, settings)
        except ValueError as e:
            raise CliError(str(e)) from None
    from idapbc_jax._io import write_json

    write_json(out / "result.json", result_dict(res, validation, settings, log.source))
    write_plots(res, out)
    for k in res.names:
        print(f"{k:>8} = {res.values[k]:.6g} ± {res.std[k]:.3g}")
    print(f"RMS error {res.rms:.4g}, R² {res.r2:.6f}, {len(res.history) - 1} iterations ({res.stopped})")
    if validation:
        print(f"validation on {val_log.source}: RMS {validation['rms']:.4g}, R² {validation['r2']:.6f}")
    for w in res.warnings:
        print(f"idapbc: warning: {w}", flush=True)
    print(f"wrote {out}/result.json, positions.png, residuals.png, friction_hysteresis.png, loss_history.png")
    return 0


def _excite_args(p: argparse.ArgumentParser) -> None:
    p.add_argument("--duration", type=positive_float, required=True, help="profile length [s]")
    p.add_argument("--ts", type=positive_float, default=2.5e-3, help="sample period [s] (default 0.0025)")
    p.add_argument("--fc", type=positive_float, default=0.745, help="expected Coulomb level [N m] (default 0.745)")
    p.add_argument("--torque-limit", type=positive_float, default=4.0, help="[N m] (default 4)")
    p.add_argument("--out", required=True, help="CSV file to write (columns t,u)")


def _excite(args) -> int:
    import numpy as np

    from ._excite import excitation_profile

    out = out_file(args.out, ".csv", "--out")
    try:
        t, u = excitation_profile(args.duration, args.ts, args.fc, args.torque_limit)
    except ValueError as e:
        raise CliError(str(e)) from None
    np.savetxt(out, np.column_stack([t, u]), delimiter=",", header="t,u", comments="", fmt="%.12g")
    print(f"wrote {out} ({t.size} samples, |u| <= {np.abs(u).max():.3g} N m)")
    return 0


register("identify", _identify_args, _identify, "fit Dahl friction (and inertia, offset) to a log")
register("excite", _excite_args, _excite, "write a torque profile for identifying the Dahl parameters")
