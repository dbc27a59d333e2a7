"""``idapbc simulate``, ``idapbc reproduce`` and ``idapbc info``: the core from the command line."""

from __future__ import annotations

import argparse
import json

import numpy as np

from idapbc_jax import (
    MODES,
    PAPER_DURATION,
    TABLE_COLUMNS,
    Experiment,
    Rig,
    design_report,
    reproduce_experiment,
    simulate,
)
from idapbc_jax.io import json_ready, save_figure, write_json, write_table_csv
from idapbc_jax.plots import plot_reproduction, plot_trajectory

from ._common import (
    CliError,
    Command,
    add_experiment_options,
    add_gain_options,
    add_qd1_option,
    add_system_options,
    build_experiment,
    build_system,
    check_start,
    gains_from,
    noise_key,
    progress,
    warn,
)
from ._types import float_list, output_dir, output_file, positive_float

__all__ = ["SIMULATE", "REPRODUCE", "INFO"]


def _simulate_args(p: argparse.ArgumentParser) -> None:
    p.add_argument("--mode", choices=MODES, default="sampled")
    p.add_argument("--x0", type=float_list(4, "(Q1,Q2,DQ1,DQ2)"), required=True, help="Q1,Q2,DQ1,DQ2 [rad, rad/s]")
    add_qd1_option(p)
    p.add_argument("--duration", type=positive_float, required=True, help="simulated time [s]")
    p.add_argument("--no-compensation", action="store_true", help="switch the friction compensation off")
    p.add_argument("--observer", choices=("exact", "euler"), default=None, help="observer discretisation (sampled)")
    p.add_argument("--output-dt", type=positive_float, default=1e-3, help="output spacing in continuous mode [s]")
    p.add_argument("--out", type=output_file(".csv"), required=True, help="CSV file to write")
    p.add_argument("--plot", type=output_file(".png"), default=None, help="PNG file to write")
    add_system_options(p)
    add_experiment_options(p)


def _simulate(args: argparse.Namespace) -> int:
    if args.mode == "continuous" and args.observer is not None:
        raise CliError("--observer chooses the observer's discretisation and applies to --mode sampled only")
    system = build_system(args)
    overrides = {"compensation": not args.no_compensation}
    if args.observer is not None:
        overrides["observer"] = args.observer
    experiment = build_experiment(args, **overrides)
    check_start(system, args.x0[1])
    progress(f"simulating {args.duration:g} s in {args.mode} mode ...")
    table = simulate(
        system, experiment, args.x0, args.duration, mode=args.mode, key=noise_key(args), output_dt=args.output_dt
    )
    finite_rows = np.all(np.isfinite(np.column_stack([table[k] for k in TABLE_COLUMNS])), axis=1)
    if not finite_rows.all():
        bad = int(np.argmin(finite_rows))
        warn(
            f"the simulation diverged (non-finite state from t = {table['t'][bad]:.6g} s); rows from there are nan/inf"
        )
    write_table_csv(args.out, table, TABLE_COLUMNS)
    print(f"wrote {args.out} ({len(table['t'])} rows)")
    if args.plot is not None:
        title = f"{args.mode}, {'no ' if args.no_compensation else ''}compensation"
        save_figure(plot_trajectory(table, title=title, qd1=args.qd1), args.plot)
        print(f"wrote {args.plot}")
    return 0


def _reproduce_args(p: argparse.ArgumentParser) -> None:
    p.add_argument("--out", type=output_dir, required=True, help="directory for the figures, CSVs and summary.json")
    p.add_argument("--duration", type=positive_float, default=None, help="experiment length [s] (default 20)")
    p.add_argument("--window", type=positive_float, default=5.0, help="final window of the summary [s] (default 5)")


def _reproduce(args: argparse.Namespace) -> int:
    out = args.out
    duration = PAPER_DURATION if args.duration is None else args.duration
    if args.window > duration:
        raise CliError(f"--window {args.window:g} is longer than the experiment ({duration:g} s)")
    experiment = Experiment()
    progress(f"running the paper's experiment ({duration:g} s, with and without compensation) ...")
    result = reproduce_experiment(experiment=experiment, duration=duration, window=args.window)
    for case in ("compensated", "uncompensated"):
        write_table_csv(out / f"{case}.csv", result[case], TABLE_COLUMNS)
    for name, fig in plot_reproduction(result, float(experiment.qd1)).items():
        save_figure(fig, out / f"{name}.png")
    write_json(out / "summary.json", result["summary"])
    s = result["summary"]
    for case in ("compensated", "uncompensated"):
        c = s[case]
        print(
            f"{case:>14}: q1 mean error {c['q1_mean_error_deg']:+.3f} deg, q1 p-p {c['q1_peak_to_peak_deg']:.3f} deg, "
            f"q2 p-p {c['q2_peak_to_peak_deg']:.3f} deg (last {args.window:g} s), |u|max {c['u_max']:.3f} N m"
        )
    print(f"wrote {out}/summary.json, compensated.csv, uncompensated.csv, fig3..fig6 and overview.png")
    return 0


def _info_args(p: argparse.ArgumentParser) -> None:
    p.add_argument("--json", action="store_true", help="print JSON")
    add_gain_options(p)


def _info(args: argparse.Namespace) -> int:
    rep = design_report(Rig(), gains_from(args), args.delta)  # reports (A1)/(A3), holds or not
    if args.json:
        print(json.dumps(json_ready(rep), indent=2))
        return 0
    print(
        f"a1 = {rep['a1']:.6g}  a2 = {rep['a2']:.6g}  a3 = {rep['a3']:.6g}  a4 = {rep['a4']:.6g}  (a3/a2 = {rep['a3_over_a2']:.4f})"
    )
    print("gains: " + ", ".join(f"{k} = {v:g}" for k, v in rep["gains"].items()))
    print(f"epsilon = {rep['epsilon_rad']:.6f} rad = {rep['epsilon_deg']:.4f} deg")
    print(
        f"(A1) k1 k2 = {rep['A1']['k1k2']:.4g} < a3/a2 = {rep['A1']['limit_a3_over_a2']:.4g}: {'holds' if rep['A1']['holds'] else 'VIOLATED'}"
    )
    print(
        f"(A3) k3 = {rep['A3']['k3']:.4g} > {rep['k3_bound']:.6f} (delta = {rep['delta']:g}): {'holds' if rep['A3']['holds'] else 'VIOLATED'}"
    )
    lo, hi = rep["guaranteed_q2_interval_deg"]
    print(f"q2 interval of (A3), pi -+ (epsilon - delta): ({lo:.2f}, {hi:.2f}) deg")
    lo, hi = rep["md_positive_q2_interval_deg"]
    print(f"Md > 0 for these gains on q2 in ({lo:.2f}, {hi:.2f}) deg")
    print("where the printed paper differs:")
    for d in rep["discrepancies"]:
        print(f"  - {d['what']}: printed {d['printed']}; used {d['used']} ({d['why']})")
    return 0


SIMULATE = Command(
    "simulate", "simulate one start in continuous time or in the sampled-data twin", _simulate_args, _simulate
)
REPRODUCE = Command(
    "reproduce", "reproduce the paper's experiment (Figs. 3-6) in the sampled-data twin", _reproduce_args, _reproduce
)
INFO = Command("info", "design constants, epsilon, the k3 bound, admissible interval, paper errata", _info_args, _info)
