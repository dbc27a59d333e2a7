"""``idapbc simulate``, ``reproduce``, ``info`` and ``config``: the core from the command line."""

from __future__ import annotations

import argparse
import json
import math
from pathlib import Path

import jax
import jax.numpy as jnp
import numpy as np

from idapbc_jax import (
    PAPER_DURATION,
    TABLE_COLUMNS,
    Experiment,
    Loop,
    System,
    design_report,
    is_paper_rig,
    loop_verdict,
    momenta,
    reproduce_experiment,
    rig_proportions,
    rollout,
    sample_count,
    simulate,
)
from idapbc_jax.io import config_toml, json_ready, read_table_csv, save_figure, write_table_csv
from idapbc_jax.plots import fmt, plot_reproduction, plot_trajectory, summary_page
from idapbc_jax.twin import method_names

from ._common import (
    CliError,
    Command,
    add_compensation_option,
    add_config_option,
    add_experiment_options,
    add_gain_options,
    add_qd1_option,
    add_system_options,
    build_experiment,
    build_system,
    check_memory,
    check_start,
    meta_path,
    noise_key,
    physical,
    progress,
    provenance,
    resolved,
    warn,
    write_result,
)
from ._types import float_list, input_file, loop, output_dir, output_file, positive_float

__all__ = ["SIMULATE", "REPRODUCE", "INFO", "CONFIG"]

TABLE_UNITS = {
    "t": "s",
    "q1": "rad",
    "q2": "rad",
    "dq1": "rad/s",
    "dq2": "rad/s",
    "u": "N m",
    "z": "rad",
    "z_hat": "rad",
    "Hd": "J",
    "V": "V",
}
LOG_COLUMNS = ("t", "q1", "q2", "u")
_BYTES_PER_ROW = 400  # the scan's states, the columns, their numpy copies and the text


def _simulate_args(p: argparse.ArgumentParser) -> None:
    p.add_argument("--mode", type=loop, choices=Loop, default=Loop.SAMPLED)
    p.add_argument(
        "--x0",
        type=float_list(4, "(Q1,Q2,DQ1,DQ2)", angles=2),
        default=None,
        help="Q1,Q2,DQ1,DQ2 [rad (or deg suffix), rad/s]; with --torque default 0,0,0,0 (hanging, at rest)",
    )
    add_qd1_option(p)
    p.add_argument("--duration", type=positive_float, default=None, help="simulated time [s] (--torque: its length)")
    p.add_argument(
        "--torque",
        type=input_file(".csv"),
        default=None,
        help="drive the rig open loop with this torque profile (CSV t,u, e.g. from idapbc excite): writes a log "
        "t,q1,q2,u of the encoder readings for idapbc identify",
    )
    add_compensation_option(p)
    physical(
        p.add_argument(
            "--observer", choices=method_names("observer"), default=None, help="observer discretisation (sampled)"
        ),
        "experiment",
        "observer",
    )
    p.add_argument("--output-dt", type=positive_float, default=1e-3, help="output spacing in continuous mode [s]")
    p.add_argument("--out", type=output_file(".csv"), required=True, help="CSV file to write (and its .meta.json)")
    p.add_argument("--plot", type=output_file(".png"), default=None, help="PNG file to write")
    add_system_options(p)
    add_experiment_options(p)


def _open_loop(args: argparse.Namespace, system, experiment) -> int:
    try:
        prof = read_table_csv(args.torque)
    except (OSError, ValueError) as e:
        raise CliError(f"--torque {args.torque}: cannot read ({e})") from None
    if "t" not in prof or "u" not in prof or prof["t"].size < 2:
        raise CliError(f"--torque {args.torque}: needs columns t,u and at least two rows")
    dt = float(np.median(np.diff(prof["t"])))
    if abs(dt - experiment.sample_period) > 1e-6 * experiment.sample_period:
        raise CliError(
            f"--torque {args.torque} is sampled every {dt:.6g} s, the twin every {experiment.sample_period:.6g} s: "
            f"pass --ts {dt:.6g}"
        )
    u = prof["u"]
    if args.duration is not None:
        u = u[: sample_count(args.duration, dt)]
    if not np.all(np.isfinite(u)):
        raise CliError(f"--torque {args.torque}: the torque has non-finite values")
    check_memory(u.size * _BYTES_PER_ROW, "this run", "use a shorter profile")
    limit = float(system.torque_limit(experiment))  # the motor's, where there is one
    if experiment.saturate and np.abs(u).max() > limit:
        warn(f"the profile reaches {np.abs(u).max():.3g} N m and is clipped at the limit {limit:g} N m")
    x0 = np.zeros(4) if args.x0 is None else np.asarray(args.x0)
    q0 = jnp.asarray(x0[:2])
    start = jnp.concatenate([q0, momenta(system.rig, q0, jnp.asarray(x0[2:])), jnp.zeros(2)])
    progress(f"driving the rig open loop with {u.size} samples of {args.torque} ...")
    key = noise_key(args, experiment)
    run = jax.jit(rollout, static_argnums=(3,))(system, experiment, start, u.size, key=key, torque=jnp.asarray(u))
    qm, applied = np.asarray(run.q_meas), np.asarray(run.u)  # the readings, and the torque the plant felt
    table = {"t": np.arange(u.size) * dt, "q1": qm[:, 0], "q2": qm[:, 1], "u": applied}
    write_table_csv(args.out, table, LOG_COLUMNS)
    meta = {
        "columns": {k: TABLE_UNITS[k] for k in LOG_COLUMNS},
        "what": "encoder readings of the open-loop rig under the torque profile (a log for idapbc identify)",
        **provenance(args, system, experiment, {"noise": args.seed if key is not None else None}),
    }
    write_result(meta_path(args.out), meta)
    print(f"wrote {args.out} ({u.size} rows) and {meta_path(args.out).name}")
    return 0


def _simulate(args: argparse.Namespace) -> int:
    if args.mode is Loop.CONTINUOUS and args.observer is not None:
        raise CliError("--observer chooses the observer's discretisation and applies to --mode sampled only")
    system, experiment = build_system(args), build_experiment(args)
    if args.torque is not None:
        return _open_loop(args, system, experiment)
    if args.x0 is None or args.duration is None:
        raise CliError("simulate needs --x0 and --duration (or --torque PROFILE for an open-loop run)")
    dt = args.output_dt if args.mode is Loop.CONTINUOUS else experiment.sample_period
    check_memory(
        sample_count(args.duration, dt) * _BYTES_PER_ROW, "this run", "shorten --duration or raise --output-dt"
    )
    check_start(system, args.x0[1])
    progress(f"simulating {args.duration:g} s in {args.mode} mode ...")
    key = noise_key(args, experiment)
    table = simulate(
        system, experiment, args.x0, args.duration, mode=args.mode, key=key, output_dt=args.output_dt, check=False
    )
    finite_rows = np.all(np.isfinite(np.column_stack([table[k] for k in TABLE_COLUMNS])), axis=1)
    if not finite_rows.all():
        bad = int(np.argmin(finite_rows))
        warn(
            f"the simulation diverged (non-finite state from t = {table['t'][bad]:.6g} s); rows from there are nan/inf"
        )
    verdict = loop_verdict(system, table)
    for msg in verdict.messages():
        if verdict.finite:
            warn(msg)
    columns = TABLE_COLUMNS + (("V",) if "V" in table else ())  # a motor's voltage
    write_table_csv(args.out, table, columns)
    meta = {
        "columns": {k: TABLE_UNITS[k] for k in columns},
        "mode": args.mode.value,
        "x0": list(args.x0),
        "duration_s": args.duration,
        "verdict": verdict.as_dict(),
        **provenance(args, system, experiment, {"noise": args.seed if key is not None else None}),
    }
    write_result(meta_path(args.out), meta)
    print(f"wrote {args.out} ({len(table['t'])} rows) and {meta_path(args.out).name}")
    if args.plot is not None:
        title = f"{args.mode}, {'' if experiment.compensation else 'no '}compensation"
        limit = float(experiment.torque_limit) if experiment.saturate else None
        save_figure(plot_trajectory(table, title=title, qd1=float(experiment.qd1), torque_limit=limit), args.plot)
        print(f"wrote {args.plot}")
    return 0


def reproduce_lines(summary: dict, system: System, experiment: Experiment, window: float) -> list[str]:
    """The text of reproduce's summary page: what was run, then a table of the statistics of
    :func:`idapbc_jax.reproduce_experiment`'s ``summary`` over the last ``window`` [s]."""
    rig = "the paper's rig (Table I)" if is_paper_rig(system.rig) else "the configured rig"
    gains = ", ".join(f"{k} = {fmt(v)}" for k, v in system.gains.as_dict().items())
    lines = [
        f"{rig}; gains {gains}; qd1 = {fmt(math.degrees(float(experiment.qd1)))} deg",
        f"sampled-data twin: Ts = {fmt(1e3 * experiment.sample_period)} ms, torque limit "
        f"{fmt(float(experiment.torque_limit))} N m; statistics over the last {fmt(window)} s",
        "",
        f"{'':>14}  {'q1 mean error':>14}  {'q1 peak-to-peak':>15}  {'q2 peak-to-peak':>15}  {'max |u|':>9}",
    ]
    for case in ("compensated", "uncompensated"):
        c = summary[case]
        err = c["q1_mean_error_deg"]
        lines.append(
            f"{case:>14}  {('+' if err >= 0 else '') + fmt(err) + ' deg':>14}  {fmt(c['q1_peak_to_peak_deg']) + ' deg':>15}"
            f"  {fmt(c['q2_peak_to_peak_deg']) + ' deg':>15}  {fmt(c['u_max']) + ' N m':>9}"
        )
    return lines


def _reproduce_args(p: argparse.ArgumentParser) -> None:
    p.add_argument("--out", type=output_dir, required=True, help="directory for the figures, CSVs and summary.json")
    p.add_argument("--duration", type=positive_float, default=None, help="experiment length [s] (default 20)")
    p.add_argument("--window", type=positive_float, default=5.0, help="final window of the summary [s] (default 5)")
    add_system_options(p)
    add_experiment_options(p)


def _reproduce(args: argparse.Namespace) -> int:
    out = args.out
    duration = PAPER_DURATION if args.duration is None else args.duration
    if args.window > duration:
        raise CliError(f"--window {args.window:g} is longer than the experiment ({duration:g} s)")
    system, experiment = build_system(args), build_experiment(args)
    progress(f"running the paper's experiment ({duration:g} s, with and without compensation) ...")
    result = reproduce_experiment(system, experiment, duration=duration, window=args.window)
    for case in ("compensated", "uncompensated"):
        write_table_csv(out / f"{case}.csv", result[case], TABLE_COLUMNS)
    limit = float(experiment.torque_limit) if experiment.saturate else None
    figures = plot_reproduction(result, float(experiment.qd1), limit)
    for name, fig in figures.items():
        save_figure(fig, out / f"{name}.png")
    s = result["summary"]
    page = summary_page(
        f"idapbc reproduce: {fmt(duration)} s",
        reproduce_lines(s, system, experiment, args.window),
        [figures["overview"]],
    )
    save_figure(page, out / "summary.png")
    write_result(out / "summary.json", {**s, "columns": TABLE_UNITS, **provenance(args, system, experiment)})
    for case in ("compensated", "uncompensated"):
        c = s[case]
        print(
            f"{case:>14}: q1 mean error {c['q1_mean_error_deg']:+.3f} deg, q1 p-p {c['q1_peak_to_peak_deg']:.3f} deg, "
            f"q2 p-p {c['q2_peak_to_peak_deg']:.3f} deg (last {args.window:g} s), |u|max {c['u_max']:.3f} N m"
        )
    print(f"wrote {out}/summary.json, compensated.csv, uncompensated.csv, fig3..fig6, overview.png and summary.png")
    return 0


def _info_args(p: argparse.ArgumentParser) -> None:
    p.add_argument("--json", action="store_true", help="print JSON")
    add_config_option(p)
    add_gain_options(p)
    p.add_argument("--gains", type=input_file(".toml", ".json"), default=None, help="gains from a file")


def _info(args: argparse.Namespace) -> int:
    system, experiment = resolved(args)
    rig = system.rig
    rep = design_report(rig, system.gains, args.delta)  # reports (A1)/(A3), holds or not
    rep["scales"] = rig_proportions(rig, system.plant_friction, system.gains, experiment)  # with a motor's back-EMF
    if system.motor is not None:
        m = system.motor
        rep["motor"] = {
            **{k: float(getattr(m, k)) for k in ("kt", "km", "R", "gear", "voltage_limit")},
            "compensate_back_emf": m.compensate_back_emf,
            "torque_per_volt": float(m.torque_per_volt),
            "back_emf_damping": float(m.back_emf_damping),
            "torque_limit": float(m.torque_limit),
        }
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
    if "motor" in rep:
        m = rep["motor"]
        print(
            f"motor: g = n kt/R = {m['torque_per_volt']:.4g} N m/V, torque limit g x {m['voltage_limit']:g} V = "
            f"{m['torque_limit']:.4g} N m, back-EMF damping b = n^2 kt km/R = {m['back_emf_damping']:.4g} N m s/rad "
            f"({'compensated by the driver' if m['compensate_back_emf'] else 'not compensated'}; fv below includes it)"
        )
    sc = rep["scales"]
    print(
        f"the rig's scales: inertia a2 = {sc['inertia']:.4g} kg m^2, torque a4 = {sc['torque']:.4g} N m, "
        f"time tau = sqrt(a2/a4) = {sc['time']:.4g} s; in them (the paper's rig in brackets):"
    )
    for r in sc["ratios"]:
        flag = f"  <- {r['times']:.3g} x the paper's: {r['meaning']}" if r["out_of_proportion"] else ""
        print(f"  {r['what']:>18} = {r['value']:.4g} ({r['paper']:.4g}){flag}")
    for r in sc["ratios"]:
        if r["out_of_proportion"]:
            warn(f"{r['what']} is {r['times']:.3g} x the paper's rig's: {r['meaning']}")
    return 0


def _config_args(p: argparse.ArgumentParser) -> None:
    p.add_argument("--out", type=output_file(".toml"), required=True, help="TOML file to write")
    add_system_options(p)
    add_experiment_options(p)
    add_qd1_option(p)


def _config(args: argparse.Namespace) -> int:
    system, experiment = build_system(args), build_experiment(args)
    Path(args.out).write_text(config_toml(system, experiment))
    print(f"wrote {args.out}: edit it and pass it to any command with --config {args.out}")
    return 0


SIMULATE = Command(
    "simulate", "simulate one start in continuous time or in the sampled-data twin", _simulate_args, _simulate
)
REPRODUCE = Command(
    "reproduce", "reproduce the paper's experiment (Figs. 3-6) in the sampled-data twin", _reproduce_args, _reproduce
)
INFO = Command("info", "design constants, epsilon, the k3 bound, admissible interval, paper errata", _info_args, _info)
CONFIG = Command(
    "config",
    "write a configuration (rig, friction, gains, experiment) with units and comments",
    _config_args,
    _config,
)
