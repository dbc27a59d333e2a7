"""What the subcommands share: the command record, messages, the option groups that build the
core's parameter pytrees, and the provenance every result file records.

Where the parameters come from, last wins: the paper's defaults, ``--config FILE`` (TOML, or a
result file of idapbc), ``--friction`` / ``--model-friction`` / ``--gains FILE`` (a result of
``identify`` or ``tune``, or a config), then the single flags (``--k1``, ``--sigma0``, ``--ts``, ...).
"""

from __future__ import annotations

import argparse
import datetime
import hashlib
import json
import math
import sys
from collections.abc import Callable, Mapping
from pathlib import Path
from typing import Any, NamedTuple

import idapbc_jax
from idapbc_jax import GAIN_NAMES, Dahl, Experiment, Gains, System, admissibility, admissible_q2_halfwidth
from idapbc_jax.integrate import INTEGRATORS
from idapbc_jax.io import ConfigError, config_dict, load_config

from ._types import angle, fraction, input_file, nonneg_float, nonneg_int, positive_float, positive_int, warn

__all__ = [
    "Command",
    "CliError",
    "warn",
    "progress",
    "show_progress",
    "add_config_option",
    "add_gain_options",
    "add_system_options",
    "add_experiment_options",
    "add_qd1_option",
    "configured",
    "gains_from",
    "build_gains",
    "build_system",
    "build_experiment",
    "noise_key",
    "check_start",
    "provenance",
    "file_sha256",
    "check_memory",
    "unique_names",
    "write_result",
    "meta_path",
    "UNITS",
]

UNITS = {
    "angle": "rad",
    "angular_rate": "rad/s",
    "torque": "N m",
    "time": "s",
    "energy": "J",
    "sigma0": "N m/rad (N/m prismatic)",
    "fc": "N m (N prismatic)",
    "fv": "N m s/rad (N s/m prismatic)",
    "inertia": "kg m^2 (kg prismatic)",
}
"""The units of every number in the files idapbc writes."""


class Command(NamedTuple):
    """One ``idapbc`` subcommand: its name, help line, options and what it runs."""

    name: str
    help: str
    add_arguments: Callable[[argparse.ArgumentParser], None]
    run: Callable[[argparse.Namespace], int]


class CliError(Exception):
    """A user error: printed as one line, exit status 2."""


def progress(msg: str) -> None:
    print(msg, file=sys.stderr, flush=True)


def show_progress(done: int, total: int, elapsed: float, eta: float, what: str = "starts") -> None:
    """One progress line with the time left."""
    progress(f"  {done}/{total} {what} ({100 * done / total:.0f} %), {elapsed:.0f} s elapsed, ~{eta:.0f} s left")


_CONFIG = input_file(".toml", ".json")


def add_config_option(p: argparse.ArgumentParser) -> None:
    p.add_argument(
        "--config",
        type=_CONFIG,
        default=None,
        help="rig, friction, gains and experiment from a TOML file (idapbc config) or a result file",
    )


def add_gain_options(p: argparse.ArgumentParser | argparse._ArgumentGroup) -> None:
    for name in GAIN_NAMES:
        p.add_argument(f"--{name}", type=positive_float, default=None, help=f"gain {name}")
    p.add_argument("--delta", type=positive_float, default=0.15, help="δ of condition (A3) (default 0.15)")


def add_qd1_option(p: argparse.ArgumentParser) -> None:
    p.add_argument(
        "--qd1", type=angle(2 * math.pi, "--qd1"), default=None, help="desired arm angle [rad] (default -pi/2)"
    )


def add_system_options(p: argparse.ArgumentParser) -> None:
    add_config_option(p)
    g = p.add_argument_group("gains and friction (defaults: the paper's Table I and Section 3.1, or --config)")
    add_gain_options(g)
    g.add_argument("--gains", type=_CONFIG, default=None, help="gains from tune's result.json or a config")
    g.add_argument("--sigma0", type=positive_float, default=None, help="Dahl stiffness σ0 [N m/rad]")
    g.add_argument("--fc", type=positive_float, default=None, help="Coulomb level fc [N m]")
    g.add_argument("--fv", type=nonneg_float, default=None, help="viscous coefficient fv [N m s/rad]")
    g.add_argument(
        "--friction", type=_CONFIG, default=None, help="the plant's friction from identify's result.json or a config"
    )
    g.add_argument(
        "--model-friction",
        type=_CONFIG,
        default=None,
        help="the friction the controller believes (compensation, observer), same files (default: the plant's)",
    )


def add_experiment_options(p: argparse.ArgumentParser) -> None:
    g = p.add_argument_group("sampled-data twin (defaults: the paper's rig, or --config)")
    g.add_argument("--ts", type=positive_float, default=None, help="sample period [s] (default 0.0025)")
    g.add_argument(
        "--substeps", type=positive_int, default=None, help="plant steps per sample (default 25, i.e. 0.1 ms)"
    )
    g.add_argument(
        "--integrator",
        choices=INTEGRATORS,
        default=None,
        help="plant integrator (default etdrk4; doa: the measured sweep default, see README)",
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
    g.add_argument("--noise-arm", type=nonneg_float, default=None, help="arm position noise std [rad] (default 0)")
    g.add_argument(
        "--noise-pendulum", type=nonneg_float, default=None, help="pendulum position noise std [rad] (default 0)"
    )
    g.add_argument(
        "--jitter",
        type=fraction,
        default=None,
        help="sample-period jitter: each hold lasts Ts (1 + J e), e uniform in [-1, 1] (a fraction < 1; default 0)",
    )
    g.add_argument("--seed", type=int, default=0, help="PRNG seed of the measurement noise, jitter and random draws")


def configured(args: argparse.Namespace) -> tuple[System, Experiment]:
    """The System and Experiment of ``--config``, or the defaults (the file is read once per run)."""
    cached = getattr(args, "configured_", None)
    if cached is not None:
        return cached
    path = getattr(args, "config", None)
    try:
        pair = (System(), Experiment()) if path is None else load_config(path)
    except ConfigError as e:
        raise CliError(str(e)) from None
    args.configured_ = pair
    return pair


def _json(path: Path) -> dict | None:
    if path.suffix.lower() != ".json":
        return None
    try:
        doc = json.loads(path.read_text())
    except (OSError, json.JSONDecodeError) as e:
        raise CliError(f"{path}: cannot read as JSON ({e})") from None
    return doc if isinstance(doc, dict) else None


def _friction_file(path: Path, flag: str) -> Dahl:
    """A Dahl friction from identify's result.json (fitted and fixed values) or a configuration."""
    doc = _json(path)
    if doc is not None and "params" in doc:
        if doc.get("friction_model", "dahl") != "dahl" or doc.get("asymmetric", False):
            kind = ("asymmetric " if doc.get("asymmetric") else "") + str(doc.get("friction_model", "dahl"))
            raise CliError(
                f"{flag} {path}: an identification with {kind} friction; the plant and the controller of idapbc use "
                "the symmetric Dahl model: give a fit made with --friction-model dahl and without --asymmetric"
            )
        values = {**doc.get("fixed", {}), **{k: v["value"] for k, v in doc["params"].items()}}
        missing = [k for k in ("sigma0", "fc", "fv") if k not in values]
        if missing:
            raise CliError(f"{flag} {path}: the identification result has no {', '.join(missing)}")
        return Dahl(**{k: float(values[k]) for k in ("sigma0", "fc", "fv")})
    try:
        return load_config(path)[0].friction
    except ConfigError as e:
        raise CliError(f"{flag}: {e}") from None


def _gains_file(path: Path) -> Gains:
    """The tuned gains of tune's result.json (:meth:`tuning.TuneResult.from_json`), or the gains of a
    TOML configuration; any other JSON (identify's result.json, another command's file) is refused."""
    if path.suffix.lower() == ".json":
        from tuning import TuneResult

        try:
            return TuneResult.from_json(path).tuned
        except ValueError as e:
            raise CliError(f"--gains {e}") from None
    try:
        return load_config(path)[0].gains
    except ConfigError as e:
        raise CliError(f"--gains: {e}") from None


def gains_from(args: argparse.Namespace) -> Gains:
    """The gains of the command line over ``--gains FILE`` over ``--config`` (not yet checked)."""
    gains = configured(args)[0].gains
    if getattr(args, "gains", None) is not None:
        gains = _gains_file(args.gains)
    return gains.replace(**{k: getattr(args, k) for k in GAIN_NAMES if getattr(args, k) is not None})


def build_gains(args: argparse.Namespace) -> Gains:
    """:func:`gains_from`, checked against (A1) and (A3)."""
    gains = gains_from(args)
    rig = configured(args)[0].rig
    adm = admissibility(rig, gains, args.delta)
    if not adm.a1_holds:
        raise CliError(f"gains violate (A1): k1*k2 = {gains.k1 * gains.k2:.6g} must be < a3/a2 = {rig.a3 / rig.a2:.6g}")
    if not adm.delta_valid:
        raise CliError(f"--delta {args.delta} must lie in (0, epsilon) = (0, {adm.epsilon:.6g})")
    if not adm.a3_holds:
        raise CliError(f"gains violate (A3): k3 = {gains.k3:.6g} must be > {adm.k3_bound:.6g} (delta = {args.delta})")
    return gains


def build_system(args: argparse.Namespace) -> System:
    """The closed loop's parameters: --config, then the friction and gains files, then the flags."""
    system = configured(args)[0]
    friction = system.friction
    if args.friction is not None:
        friction = _friction_file(args.friction, "--friction")
    friction = friction.replace(**{k: getattr(args, k) for k in ("sigma0", "fc", "fv") if getattr(args, k) is not None})
    model = system.model_friction
    if args.model_friction is not None:
        model = _friction_file(args.model_friction, "--model-friction")
    return system.replace(friction=friction, gains=build_gains(args), model_friction=model)


def build_experiment(args: argparse.Namespace, **overrides) -> Experiment:
    """The experiment of --config with the twin's options (and ``--qd1``) over it."""
    kw: dict = {}
    for opt, field in (
        ("qd1", "qd1"),
        ("ts", "sample_period"),
        ("substeps", "substeps"),
        ("integrator", "integrator"),
        ("velocity", "velocity_estimator"),
        ("torque_limit", "torque_limit"),
        ("noise_arm", "noise_arm"),
        ("noise_pendulum", "noise_pendulum"),
        ("jitter", "sample_jitter"),
    ):
        if getattr(args, opt, None) is not None:
            kw[field] = getattr(args, opt)
    for opt in ("counts_arm", "counts_pendulum"):
        v = getattr(args, opt, None)
        if v is not None:
            if v == 1:
                raise CliError(f"--{opt.replace('_', '-')} must be 0 (ideal) or >= 2, got {v}")
            kw[opt] = None if v == 0 else v
    if getattr(args, "no_saturation", False):
        kw["saturate"] = False
    kw.update(overrides)
    return configured(args)[1].replace(**kw)


def noise_key(args: argparse.Namespace, experiment: Experiment):
    """A PRNG key of ``--seed`` when the experiment has measurement noise or sample-period jitter, else None."""
    if float(experiment.noise_arm) > 0 or float(experiment.noise_pendulum) > 0 or float(experiment.sample_jitter) > 0:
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


def unique_names(entries: list[tuple[str, Any]], flag: str) -> dict[str, Any]:
    """{name: value} of parsed NAME=... entries of ``flag``; a name given twice is an error."""
    out: dict[str, Any] = {}
    for name, value in entries:
        if name in out:
            raise CliError(f"{flag} names {name} twice")
        out[name] = value
    return out


def _available_memory() -> int | None:
    """Bytes of memory available now (Linux: MemAvailable), or None where unknown."""
    try:
        with open("/proc/meminfo") as fh:
            for line in fh:
                if line.startswith("MemAvailable:"):
                    return int(line.split()[1]) * 1024
    except OSError:
        pass
    return None


def check_memory(n_bytes: float, what: str, hint: str) -> None:
    """Refuse, before any work, a run whose arrays would need more than half the available memory."""
    avail = _available_memory()
    if avail is not None and n_bytes > 0.5 * avail:
        raise CliError(f"{what} would need about {n_bytes / 1e9:.3g} GB, {avail / 1e9:.3g} GB are available: {hint}")


def write_result(path: Path, result: Mapping[str, Any]) -> Path:
    """Write a result JSON (non-finite numbers as null) and return its path."""
    from idapbc_jax.io import write_json

    write_json(path, result)
    return path


def meta_path(table: Path) -> Path:
    """The JSON beside a CSV table that records its units, configuration and provenance."""
    return table.with_suffix(".meta.json")


def file_sha256(path: str | Path) -> str:
    """The SHA-256 of a file's bytes, hex."""
    h = hashlib.sha256()
    with open(path, "rb") as fh:
        for block in iter(lambda: fh.read(1 << 20), b""):
            h.update(block)
    return h.hexdigest()


def _inputs(args: argparse.Namespace) -> dict[str, str]:
    out = {}
    for name, value in vars(args).items():
        if isinstance(value, Path) and value.is_file() and name not in ("out", "plot"):
            out[str(value)] = file_sha256(value)
    return out


def provenance(
    args: argparse.Namespace,
    system: System | None,
    experiment: Experiment | None,
    seeds: Mapping[str, Any] | None = None,
) -> dict:
    """What makes a result file rerunnable, to merge into it: ``config``, the fully resolved
    configuration (``--config`` takes the file back), and ``provenance``: the version, the command
    line, the seeds, the SHA-256 of every input file, the units and the time."""
    out: dict[str, Any] = {
        "provenance": {
            "idapbc_version": idapbc_jax.__version__,
            "command": args.command,
            "argv": list(getattr(args, "argv", sys.argv[1:])),
            "seeds": dict(seeds or {}),
            "inputs_sha256": _inputs(args),
            "units": UNITS,
            "created_utc": datetime.datetime.now(datetime.UTC).isoformat(timespec="seconds"),
        }
    }
    if system is not None and experiment is not None:
        out["config"] = config_dict(system, experiment)
    return out
