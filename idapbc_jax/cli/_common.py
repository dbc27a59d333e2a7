"""What the subcommands share: the command record, messages, and the option groups that build the
core's parameter pytrees (gains, friction, the sampled-data twin)."""

from __future__ import annotations

import argparse
import math
import sys
from collections.abc import Callable
from typing import NamedTuple

from idapbc_jax import GAIN_NAMES, Dahl, Experiment, Gains, System, admissibility, admissible_q2_halfwidth

from ._types import finite_float, nonneg_float, nonneg_int, positive_float, positive_int

__all__ = [
    "Command",
    "CliError",
    "warn",
    "progress",
    "show_progress",
    "add_gain_options",
    "add_system_options",
    "add_experiment_options",
    "add_qd1_option",
    "gains_from",
    "build_gains",
    "build_system",
    "build_experiment",
    "noise_key",
    "check_start",
]


class Command(NamedTuple):
    """One ``idapbc`` subcommand: its name, help line, options and what it runs."""

    name: str
    help: str
    add_arguments: Callable[[argparse.ArgumentParser], None]
    run: Callable[[argparse.Namespace], int]


class CliError(Exception):
    """A user error: printed as one line, exit status 2."""


def warn(msg: str) -> None:
    print(f"idapbc: warning: {msg}", file=sys.stderr)


def progress(msg: str) -> None:
    print(msg, file=sys.stderr, flush=True)


def show_progress(done: int, total: int, elapsed: float, eta: float, what: str = "starts") -> None:
    """One progress line with the time left."""
    progress(f"  {done}/{total} {what} ({100 * done / total:.0f} %), {elapsed:.0f} s elapsed, ~{eta:.0f} s left")


def add_gain_options(p: argparse.ArgumentParser | argparse._ArgumentGroup) -> None:
    for name in GAIN_NAMES:
        p.add_argument(f"--{name}", type=positive_float, default=None, help=f"gain {name}")
    p.add_argument("--delta", type=positive_float, default=0.15, help="δ of condition (A3) (default 0.15)")


def add_qd1_option(p: argparse.ArgumentParser) -> None:
    p.add_argument("--qd1", type=finite_float, default=-math.pi / 2, help="desired arm angle [rad] (default -pi/2)")


def add_system_options(p: argparse.ArgumentParser) -> None:
    g = p.add_argument_group("gains and friction (defaults: the paper's Table I and Section 3.1)")
    add_gain_options(g)
    g.add_argument("--sigma0", type=positive_float, default=None, help="Dahl stiffness σ0 [N m/rad]")
    g.add_argument("--fc", type=positive_float, default=None, help="Coulomb level fc [N m]")
    g.add_argument("--fv", type=nonneg_float, default=None, help="viscous coefficient fv [N m s/rad]")


def add_experiment_options(p: argparse.ArgumentParser) -> None:
    g = p.add_argument_group("sampled-data twin")
    g.add_argument("--ts", type=positive_float, default=None, help="sample period [s] (default 0.0025)")
    g.add_argument(
        "--substeps", type=positive_int, default=None, help="plant steps per sample (default 25, i.e. 0.1 ms)"
    )
    g.add_argument(
        "--counts-arm", type=nonneg_int, default=None, help="arm encoder counts/rev, 0 = ideal (default 655360)"
    )
    g.add_argument(
        "--counts-pendulum", type=nonneg_int, default=None, help="pendulum encoder counts/rev, 0 = ideal (default 4096)"
    )
    g.add_argument("--velocity", choices=("backward", "filtered", "exact"), default=None, help="velocity estimator")
    g.add_argument("--torque-limit", type=positive_float, default=None, help="torque limit [N m] (default 4)")
    g.add_argument("--no-saturation", action="store_true", help="do not clip the torque")
    g.add_argument("--noise-arm", type=nonneg_float, default=0.0, help="arm position noise std [rad]")
    g.add_argument("--noise-pendulum", type=nonneg_float, default=0.0, help="pendulum position noise std [rad]")
    g.add_argument("--seed", type=int, default=0, help="PRNG seed of the measurement noise")


def gains_from(args: argparse.Namespace) -> Gains:
    """The gains of the command line, Table I where not given (not checked for admissibility)."""
    return Gains(**{k: getattr(args, k) for k in GAIN_NAMES if getattr(args, k) is not None})


def build_gains(args: argparse.Namespace) -> Gains:
    """The gains of the command line, Table I where not given, checked against (A1) and (A3)."""
    gains = gains_from(args)
    rig = System().rig
    adm = admissibility(rig, gains, args.delta)
    if not adm.a1_holds:
        raise CliError(f"gains violate (A1): k1*k2 = {gains.k1 * gains.k2:.6g} must be < a3/a2 = {rig.a3 / rig.a2:.6g}")
    if not adm.delta_valid:
        raise CliError(f"--delta {args.delta} must lie in (0, epsilon) = (0, {adm.epsilon:.6g})")
    if not adm.a3_holds:
        raise CliError(f"gains violate (A3): k3 = {gains.k3:.6g} must be > {adm.k3_bound:.6g} (delta = {args.delta})")
    return gains


def build_system(args: argparse.Namespace) -> System:
    """The closed loop's parameters from the gain and friction options."""
    fr = Dahl(**{k: getattr(args, k) for k in ("sigma0", "fc", "fv") if getattr(args, k) is not None})
    return System(friction=fr, gains=build_gains(args))


def build_experiment(args: argparse.Namespace, **overrides) -> Experiment:
    """The experiment from the twin's options (and ``--qd1`` where the command has it)."""
    kw: dict = {}
    if getattr(args, "qd1", None) is not None:
        kw["qd1"] = args.qd1
    if args.ts is not None:
        kw["sample_period"] = args.ts
    if args.substeps is not None:
        kw["substeps"] = args.substeps
    for opt in ("counts_arm", "counts_pendulum"):
        v = getattr(args, opt)
        if v is not None:
            if v == 1:
                raise CliError(f"--{opt.replace('_', '-')} must be 0 (ideal) or >= 2, got {v}")
            kw[opt] = None if v == 0 else v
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


def noise_key(args: argparse.Namespace):
    """A PRNG key of ``--seed`` when measurement noise is on, else None."""
    if args.noise_arm > 0 or args.noise_pendulum > 0:
        import jax

        return jax.random.PRNGKey(args.seed)
    return None


def check_start(system: System, q2: float) -> None:
    """Warn when q2(0) [rad] lies outside the interval where Md ≻ 0."""
    half = admissible_q2_halfwidth(system.rig, system.gains)
    if abs(q2 - math.pi) >= half:
        warn(
            f"q2(0) = {q2:.6g} rad ({math.degrees(q2):.2f} deg) lies outside the interval where Md > 0, "
            f"({math.pi - half:.4f}, {math.pi + half:.4f}) rad; the stability proof does not cover this start"
        )
