"""The ``idapbc`` command line. It parses, validates, calls the library and
writes files; it holds no physics.

Every error is one line on stderr (``idapbc: error: ...``) and a non-zero
exit status; warnings are lines starting with ``idapbc: warning:``.
"""

from __future__ import annotations

import argparse
import math
import os
import re
import sys
from collections.abc import Callable, Sequence
from pathlib import Path

__all__ = ["main", "CliError"]

_SUBCOMMANDS: dict[str, tuple[Callable[[argparse.ArgumentParser], None], Callable]] = {}


class CliError(Exception):
    """A user error: printed as one line, exit status 2."""


class _Parser(argparse.ArgumentParser):
    def error(self, message: str):  # one line, no usage dump
        raise CliError(message)


def warn(msg: str) -> None:
    print(f"idapbc: warning: {msg}", file=sys.stderr)


def progress(msg: str) -> None:
    print(msg, file=sys.stderr, flush=True)


# ---------------------------------------------------------------------------
# argument types


def finite_float(text: str) -> float:
    try:
        v = float(text)
    except ValueError:
        raise argparse.ArgumentTypeError(f"expected a number, got {text!r}") from None
    if not math.isfinite(v):
        raise argparse.ArgumentTypeError(f"expected a finite number, got {text!r}")
    return v


def positive_float(text: str) -> float:
    v = finite_float(text)
    if v <= 0:
        raise argparse.ArgumentTypeError(f"expected a positive number, got {text!r}")
    return v


def nonneg_float(text: str) -> float:
    v = finite_float(text)
    if v < 0:
        raise argparse.ArgumentTypeError(f"expected a non-negative number, got {text!r}")
    return v


def positive_int(text: str) -> int:
    try:
        v = int(text)
    except ValueError:
        raise argparse.ArgumentTypeError(f"expected a whole number, got {text!r}") from None
    if v < 1:
        raise argparse.ArgumentTypeError(f"expected a whole number >= 1, got {text!r}")
    return v


def float_list(n: int | None = None, names: str = "") -> Callable[[str], list[float]]:
    def parse(text: str) -> list[float]:
        parts = [p.strip() for p in text.split(",")]
        vals = []
        for p in parts:
            try:
                v = float(p)
            except ValueError:
                raise argparse.ArgumentTypeError(f"expected comma-separated numbers, got {text!r}") from None
            if not math.isfinite(v):
                raise argparse.ArgumentTypeError(f"values must be finite, got {p!r} in {text!r}")
            vals.append(v)
        if n is not None and len(vals) != n:
            raise argparse.ArgumentTypeError(f"expected {n} values {names}, got {len(vals)} in {text!r}")
        return vals

    return parse


# ---------------------------------------------------------------------------
# shared option groups


def add_system_options(p: argparse.ArgumentParser) -> None:
    g = p.add_argument_group("gains and friction (defaults: the paper's Table I and Section 3.1)")
    for name in ("k1", "k2", "k3", "kp", "kv"):
        g.add_argument(f"--{name}", type=positive_float, default=None, help=f"gain {name}")
    g.add_argument("--delta", type=positive_float, default=0.15, help="δ of condition (A3) (default 0.15)")
    g.add_argument("--sigma0", type=positive_float, default=None, help="Dahl stiffness σ0 [N m/rad]")
    g.add_argument("--fc", type=positive_float, default=None, help="Coulomb level fc [N m]")
    g.add_argument("--fv", type=nonneg_float, default=None, help="viscous coefficient fv [N m s/rad]")


def add_experiment_options(p: argparse.ArgumentParser) -> None:
    g = p.add_argument_group("sampled-data twin")
    g.add_argument("--ts", type=positive_float, default=None, help="sample period [s] (default 0.0025)")
    g.add_argument(
        "--substeps", type=positive_int, default=None, help="plant steps per sample (default 25, i.e. 0.1 ms)"
    )
    g.add_argument("--counts-arm", type=int, default=None, help="arm encoder counts/rev, 0 = ideal (default 655360)")
    g.add_argument(
        "--counts-pendulum", type=int, default=None, help="pendulum encoder counts/rev, 0 = ideal (default 4096)"
    )
    g.add_argument("--velocity", choices=("backward", "filtered", "exact"), default=None, help="velocity estimator")
    g.add_argument("--torque-limit", type=positive_float, default=None, help="torque limit [N m] (default 4)")
    g.add_argument("--no-saturation", action="store_true", help="do not clip the torque")
    g.add_argument("--noise-arm", type=nonneg_float, default=0.0, help="arm position noise std [rad]")
    g.add_argument("--noise-pendulum", type=nonneg_float, default=0.0, help="pendulum position noise std [rad]")
    g.add_argument("--seed", type=int, default=0, help="PRNG seed of the measurement noise")


def build_system(args):
    from ._furuta_design import admissibility
    from ._params import Dahl, Gains, System

    gains = Gains(**{k: getattr(args, k) for k in ("k1", "k2", "k3", "kp", "kv") if getattr(args, k) is not None})
    fr = Dahl(**{k: getattr(args, k) for k in ("sigma0", "fc", "fv") if getattr(args, k) is not None})
    system = System(friction=fr, gains=gains)
    adm = admissibility(system.rig, gains, args.delta)
    if not adm.a1_holds:
        raise CliError(
            f"gains violate (A1): k1*k2 = {gains.k1 * gains.k2:.6g} must be < a3/a2 = {system.rig.a3 / system.rig.a2:.6g}"
        )
    if not adm.delta_valid:
        raise CliError(f"--delta {args.delta} must lie in (0, epsilon) = (0, {adm.epsilon:.6g})")
    if not adm.a3_holds:
        raise CliError(f"gains violate (A3): k3 = {gains.k3:.6g} must be > {adm.k3_bound:.6g} (delta = {args.delta})")
    return system


def build_experiment(args, **overrides):
    from ._params import Experiment

    kw: dict = {}
    if getattr(args, "qd1", None) is not None:
        kw["qd1"] = args.qd1
    if args.ts is not None:
        kw["sample_period"] = args.ts
    if args.substeps is not None:
        kw["substeps"] = args.substeps
    for opt, field in (("counts_arm", "counts_arm"), ("counts_pendulum", "counts_pendulum")):
        v = getattr(args, opt)
        if v is not None:
            if v < 0 or v == 1:
                raise CliError(f"--{opt.replace('_', '-')} must be 0 (ideal) or >= 2, got {v}")
            kw[field] = None if v == 0 else v
    if args.velocity is not None:
        kw["velocity_estimator"] = args.velocity
    if args.torque_limit is not None:
        kw["torque_limit"] = args.torque_limit
    if args.no_saturation:
        kw["saturate"] = False
    kw["noise_arm"] = args.noise_arm
    kw["noise_pendulum"] = args.noise_pendulum
    kw.update(overrides)
    return Experiment(**kw)


def noise_key(args):
    if args.noise_arm > 0 or args.noise_pendulum > 0:
        import jax

        return jax.random.PRNGKey(args.seed)
    return None


def check_start(system, q2: float) -> None:
    from ._furuta_design import admissible_q2_halfwidth

    half = admissible_q2_halfwidth(system.rig, system.gains)
    if abs(q2 - math.pi) >= half:
        warn(
            f"q2(0) = {q2:.6g} rad ({math.degrees(q2):.2f} deg) lies outside the interval where Md > 0, "
            f"({math.pi - half:.4f}, {math.pi + half:.4f}) rad; the stability proof does not cover this start"
        )


def out_dir(path: str) -> Path:
    p = Path(path)
    if p.exists() and not p.is_dir():
        raise CliError(f"--out {path} exists and is not a directory")
    try:
        p.mkdir(parents=True, exist_ok=True)
    except OSError as e:
        raise CliError(f"cannot create --out {path}: {e.strerror}") from None
    return p


def out_file(path: str, suffix: str, flag: str) -> Path:
    p = Path(path)
    if p.suffix.lower() != suffix:
        raise CliError(f"{flag} must name a {suffix} file, got {path!r}")
    if p.is_dir():
        raise CliError(f"{flag} {path} is a directory")
    try:
        p.parent.mkdir(parents=True, exist_ok=True)
    except OSError as e:
        raise CliError(f"cannot create the folder of {flag} {path}: {e.strerror}") from None
    return p


# ---------------------------------------------------------------------------
# subcommands


def _simulate_args(p: argparse.ArgumentParser) -> None:
    p.add_argument("--mode", choices=("continuous", "sampled"), default="sampled")
    p.add_argument("--x0", type=float_list(4, "(Q1,Q2,DQ1,DQ2)"), required=True, help="Q1,Q2,DQ1,DQ2 [rad, rad/s]")
    p.add_argument("--qd1", type=finite_float, default=-math.pi / 2, help="desired arm angle [rad] (default -pi/2)")
    p.add_argument("--duration", type=positive_float, required=True, help="simulated time [s]")
    p.add_argument("--no-compensation", action="store_true", help="switch the friction compensation off")
    p.add_argument("--observer", choices=("exact", "euler"), default=None, help="observer discretisation (sampled)")
    p.add_argument("--output-dt", type=positive_float, default=1e-3, help="output spacing in continuous mode [s]")
    p.add_argument("--out", required=True, help="CSV file to write")
    p.add_argument("--plot", default=None, help="PNG file to write")
    add_system_options(p)
    add_experiment_options(p)


def _simulate(args) -> int:
    import numpy as np

    from ._io import write_table_csv
    from ._simulate import TABLE_COLUMNS, simulate

    out = out_file(args.out, ".csv", "--out")
    plot = out_file(args.plot, ".png", "--plot") if args.plot else None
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
    write_table_csv(out, table, TABLE_COLUMNS)
    print(f"wrote {out} ({len(table['t'])} rows)")
    if plot is not None:
        from ._plots import plot_trajectory

        title = f"{args.mode}, {'no ' if args.no_compensation else ''}compensation"
        plot_trajectory(table, plot, title=title, qd1=args.qd1)
        print(f"wrote {plot}")
    return 0


def _reproduce_args(p: argparse.ArgumentParser) -> None:
    p.add_argument("--out", required=True, help="directory for the figures, CSVs and summary.json")
    p.add_argument("--duration", type=positive_float, default=None, help="experiment length [s] (default 20)")
    p.add_argument("--window", type=positive_float, default=5.0, help="final window of the summary [s] (default 5)")


def _reproduce(args) -> int:
    from ._experiment import PAPER_DURATION, reproduce_experiment
    from ._io import write_json, write_table_csv
    from ._params import Experiment
    from ._plots import plot_reproduction
    from ._simulate import TABLE_COLUMNS

    out = out_dir(args.out)
    duration = PAPER_DURATION if args.duration is None else args.duration
    if args.window > duration:
        raise CliError(f"--window {args.window:g} is longer than the experiment ({duration:g} s)")
    experiment = Experiment()
    progress(f"running the paper's experiment ({duration:g} s, with and without compensation) ...")
    result = reproduce_experiment(experiment=experiment, duration=duration, window=args.window)
    for case in ("compensated", "uncompensated"):
        write_table_csv(out / f"{case}.csv", result[case], TABLE_COLUMNS)
    plot_reproduction(result, out, float(experiment.qd1))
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
    for name in ("k1", "k2", "k3", "kp", "kv"):
        p.add_argument(f"--{name}", type=positive_float, default=None, help=f"gain {name}")
    p.add_argument("--delta", type=positive_float, default=0.15, help="δ of (A3) (default 0.15)")


def _info(args) -> int:
    import json

    from ._info import design_report
    from ._io import _clean
    from ._params import Gains, Rig

    gains = Gains(**{k: getattr(args, k) for k in ("k1", "k2", "k3", "kp", "kv") if getattr(args, k) is not None})
    rep = design_report(Rig(), gains, args.delta)
    if args.json:
        print(json.dumps(_clean(rep), indent=2))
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


_HELP = {
    "simulate": "simulate one start in continuous time or in the sampled-data twin",
    "reproduce": "reproduce the paper's experiment (Figs. 3-6) in the sampled-data twin",
    "info": "design constants, epsilon, the k3 bound, admissible interval, paper errata",
}

_SUBCOMMANDS["simulate"] = (_simulate_args, _simulate)
_SUBCOMMANDS["reproduce"] = (_reproduce_args, _reproduce)
_SUBCOMMANDS["info"] = (_info_args, _info)


def register(name: str, add_args: Callable, run: Callable, help: str = "") -> None:
    """Add a subcommand (used by the identification and tuning packages)."""
    _SUBCOMMANDS[name] = (add_args, run)
    _HELP[name] = help


def _load_plugins() -> None:
    for mod in ("identification.cli", "tuning.cli", "idapbc_jax._doa_cli"):
        try:
            __import__(mod)
        except ModuleNotFoundError as e:
            if e.name is None or not mod.startswith(e.name):
                raise


def build_parser() -> argparse.ArgumentParser:
    _load_plugins()
    parser = _Parser(
        prog="idapbc",
        allow_abbrev=False,
        description="IDA-PBC with Dahl friction compensation: Furuta pendulum simulator",
    )
    sub = parser.add_subparsers(dest="command", metavar="COMMAND", parser_class=_Parser)
    for name, (add_args, _) in _SUBCOMMANDS.items():
        sp = sub.add_parser(name, help=_HELP.get(name, ""), description=_HELP.get(name, ""), allow_abbrev=False)
        add_args(sp)
    return parser


def _check_unknown_options(parser: argparse.ArgumentParser, argv: list[str]) -> None:
    """Name an unknown flag before argparse complains about missing required ones."""
    if not argv or argv[0] not in _SUBCOMMANDS:
        return
    sub = next(a for a in parser._actions if isinstance(a, argparse._SubParsersAction)).choices[argv[0]]
    known = set(sub._option_string_actions)
    for tok in argv[1:]:
        if tok == "--":
            break
        if tok.startswith("-") and not re.fullmatch(r"-[0-9.]+(e-?[0-9]+)?(,.*)?", tok):
            name = tok.split("=", 1)[0]
            if name not in known:
                raise CliError(f"unknown option {name} for 'idapbc {argv[0]}' (see idapbc {argv[0]} --help)")


def _join_negative_values(argv: list[str]) -> list[str]:
    """``--x0 -0.1,3,0,0`` -> ``--x0=-0.1,3,0,0`` (argparse would take the value for a flag)."""
    out: list[str] = []
    i = 0
    while i < len(argv):
        tok = argv[i]
        nxt = argv[i + 1] if i + 1 < len(argv) else None
        if tok.startswith("--") and "=" not in tok and nxt is not None and re.match(r"-[0-9.]", nxt):
            out.append(f"{tok}={nxt}")
            i += 2
            continue
        out.append(tok)
        i += 1
    return out


def main(argv: Sequence[str] | None = None) -> int:
    argv = list(sys.argv[1:] if argv is None else argv)
    try:
        parser = build_parser()
        argv = _join_negative_values(argv)
        _check_unknown_options(parser, argv)
        args = parser.parse_args(argv)
        if args.command is None:
            parser.print_help(sys.stderr)
            raise CliError("a command is required: " + ", ".join(_SUBCOMMANDS))
        import jax

        if not os.environ.get("IDAPBC_FLOAT32"):
            jax.config.update("jax_enable_x64", True)
        return _SUBCOMMANDS[args.command][1](args) or 0
    except CliError as e:
        print(f"idapbc: error: {e}", file=sys.stderr)
        return 2
    except KeyboardInterrupt:
        print("idapbc: interrupted", file=sys.stderr)
        return 130
    except Exception as e:  # noqa: BLE001 - one line, never a traceback
        from ._params import ParameterError

        kind = "error" if isinstance(e, (ParameterError, ValueError, OSError)) else f"error ({type(e).__name__})"
        print(f"idapbc: {kind}: {e}".splitlines()[0], file=sys.stderr)
        return 2 if isinstance(e, (ParameterError, ValueError)) else 1


if __name__ == "__main__":
    sys.exit(main())
