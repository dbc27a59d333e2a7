"""``idapbc design``: admissible gains for the configured rig, checked in its sampled twin."""

from __future__ import annotations

import argparse

from tuning import WIDE_CANDIDATES, DesignSettings, design_gains

from ._common import (
    CliError,
    Command,
    add_compensation_option,
    add_experiment_options,
    add_qd1_option,
    add_system_options,
    build_experiment,
    progress,
    provenance,
    resolved,
    warn,
    write_result,
)
from ._types import fraction, nonneg_int, output_dir, positive_float, positive_int

__all__ = ["DESIGN", "UNSTABLE_EXIT"]

UNSTABLE_EXIT = 3
"""Exit status of a run that finished but whose result failed its own check (a design that does
not stabilise its box)."""


def _args(p: argparse.ArgumentParser) -> None:
    p.add_argument("--starts", type=positive_int, default=48, help="random starts of the check box (default 48)")
    p.add_argument(
        "--box-fraction",
        type=positive_float,
        default=0.5,
        help="the box's q2 half-width as a fraction of the interval where Md > 0 (default 0.5)",
    )
    p.add_argument(
        "--box-rate",
        type=positive_float,
        default=1.0,
        help="the box's dq2 half-width in units of w/tau, w its q2 half-width (default 1)",
    )
    p.add_argument(
        "--required",
        type=fraction,
        default=None,
        help="the converged fraction of the check box that counts as stabilised (default 0.9)",
    )
    p.add_argument(
        "--no-adopt",
        action="store_true",
        help="design with the scaled paper's gains, the configured velocity estimator and box alone: where they do "
        "not stabilise, report the filter's, the half box's or the wide search instead of designing with it",
    )
    p.add_argument(
        "--wide-search",
        type=nonneg_int,
        default=WIDE_CANDIDATES,
        metavar="N",
        help="where the scaled paper's gains and the filter's or half box's searches do not stabilise the box, try up to "
        f"N random admissible sets of all five gains around the best (default {WIDE_CANDIDATES}; 0: none)",
    )
    p.add_argument("--out", type=output_dir, required=True, help="folder for result.json")
    add_qd1_option(p)
    add_compensation_option(p)
    add_system_options(p)
    add_experiment_options(p)


def _run(args: argparse.Namespace) -> int:
    if args.box_fraction > 1:
        raise CliError(f"--box-fraction must be at most 1 (the whole interval where Md > 0), got {args.box_fraction:g}")
    system, _ = resolved(args)
    experiment = build_experiment(args)
    settings = DesignSettings(
        starts=args.starts,
        seed=args.seed,
        box_fraction=args.box_fraction,
        box_rate=args.box_rate,
        required=0.9 if args.required is None or args.required == 0 else args.required,
        adopt=not args.no_adopt,
        wide_candidates=args.wide_search,
    )
    progress(
        f"designing gains for the rig (a2 = {float(system.rig.a2):.4g} kg m^2, a4 = {float(system.rig.a4):.4g} N m) ..."
    )
    d = design_gains(system.rig, experiment, system, settings)
    report = {**d.to_json(), **provenance(args, system.replace(gains=d.gains), experiment, {"starts": args.seed})}
    path = write_result(args.out / "result.json", report)
    u = d.units
    print(
        f"natural units: inertia a2 = {u.inertia:.4g} kg m^2, torque a4 = {u.torque:.4g} N m, time tau = {u.time:.4g} s"
    )
    print("gains: " + ", ".join(f"{k} = {v:.6g}" for k, v in d.gains.as_dict().items()))
    print("in the rig's units: " + ", ".join(f"{k}' = {v:.4g}" for k, v in d.scaled.items()))
    conf = f"--config {args.config} " if args.config is not None else ""
    box = " ".join(f"{k}={lo:.6g}:{hi:.6g}" for k, (lo, hi) in d.box.items())
    adopted = {
        "filter": " with the filtered velocity estimate",
        "box": " on a box half as wide",
        "gains": " with the wide search's gains",
    }.get(d.adopted or "", "")
    if d.adopted == "gains" and d.wide_search is not None and "box_fraction" in d.wide_search:
        adopted += f", on a smaller box ({d.wide_search['box_fraction']:g} of the strip where Md > 0)"
    print(
        f"{d.status}{adopted}: {100 * d.converged_fraction:.0f} % of the check box converged in the sampled twin "
        f"({len(d.tried)} candidate(s)); check it with: idapbc doa {conf}--gains {path} --samples 1000 --box {box}"
        f" --duration {d.duration:.6g} --velocity-tol {d.tolerance.velocity:.3g} --angle-tol {d.tolerance.angle:.3g}"
        f" --window {d.tolerance.window:.3g}"
    )
    for w in d.warnings:
        warn(w)
    print(f"wrote {path}")
    return 0 if d.ok else UNSTABLE_EXIT


DESIGN = Command(
    "design",
    "admissible gains for the configured rig, scaled to its own units and checked in its sampled twin",
    _args,
    _run,
)
