"""What the subcommands share: the command record, messages, the option groups that build the
core's parameter pytrees, and the provenance every result file records.

Where the parameters come from, last wins, resolved once by :func:`idapbc_jax.io.resolve_config`:
the paper's defaults, ``--config FILE`` (TOML, or a result file of the same command),
``--friction`` / ``--model-friction`` / ``--gains FILE`` (a result of ``identify`` or ``tune``, or a
config), then the single flags (``--k1``, ``--sigma0``, ``--ts``, ``--no-compensation``, ...). A flag
that is not given leaves the file's value alone. The resolved values are what runs and what
:func:`provenance` records.
"""

from __future__ import annotations

import argparse
import datetime
import hashlib
import json
import math
import os
import sys
from collections.abc import Callable, Mapping
from pathlib import Path
from typing import Any, NamedTuple

import idapbc_jax
from idapbc_jax import GAIN_NAMES, Dahl, Experiment, Gains, System, admissibility, admissible_q2_halfwidth
from idapbc_jax.io import ConfigError, ResultError, config_dict, load_config, read_config, resolve_config, result_kind
from idapbc_jax.twin import method_names
from identification import FitResult
from tuning import GainDesign

from ._types import angle, encoder_counts, fraction, input_file, nonneg_float, positive_float, positive_int, warn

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
    "add_compensation_option",
    "configured",
    "resolved",
    "physical",
    "PHYSICAL_FILES",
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


PHYSICAL_FILES = ("config", "gains", "friction", "model_friction")
"""The options that name files of physical settings: their effect is in a result's ``config``."""


def physical(action: argparse.Action, table: str, key: str, value: Any = None) -> argparse.Action:
    """Mark ``action`` as the flag of ``[table] key`` of the configuration: given, it overrides
    the file's value (with ``value`` for a flag that takes none); not given, it leaves it alone."""
    action.physical = (table, key, value)  # type: ignore[attr-defined]
    return action


def add_gain_options(p: argparse.ArgumentParser | argparse._ArgumentGroup) -> None:
    for name in GAIN_NAMES:
        physical(p.add_argument(f"--{name}", type=positive_float, default=None, help=f"gain {name}"), "gains", name)
    p.add_argument("--delta", type=positive_float, default=0.15, help="δ of condition (A3) (default 0.15)")


def add_qd1_option(p: argparse.ArgumentParser) -> None:
    a = p.add_argument(
        "--qd1", type=angle(2 * math.pi, "--qd1"), default=None, help="desired arm angle [rad] (default -pi/2)"
    )
    physical(a, "experiment", "qd1")


def add_compensation_option(p: argparse.ArgumentParser) -> None:
    a = p.add_argument(
        "--compensation",
        action=argparse.BooleanOptionalAction,
        default=None,
        help="switch the friction compensation on or off (default on, or --config's [experiment] compensation)",
    )
    physical(a, "experiment", "compensation")


def add_system_options(p: argparse.ArgumentParser) -> None:
    add_config_option(p)
    g = p.add_argument_group("gains and friction (defaults: the paper's Table I and Section 3.1, or --config)")
    add_gain_options(g)
    g.add_argument("--gains", type=_CONFIG, default=None, help="gains from tune's result.json or a config")
    physical(g.add_argument("--sigma0", type=positive_float, help="Dahl stiffness σ0 [N m/rad]"), "friction", "sigma0")
    physical(g.add_argument("--fc", type=positive_float, help="Coulomb level fc [N m]"), "friction", "fc")
    physical(g.add_argument("--fv", type=nonneg_float, help="viscous coefficient fv [N m s/rad]"), "friction", "fv")
    g.add_argument(
        "--friction", type=_CONFIG, default=None, help="the plant's friction from identify's result.json or a config"
    )
    g.add_argument(
        "--model-friction",
        type=_CONFIG,
        default=None,
        help="the friction the controller believes (compensation, observer), same files (default: the plant's)",
    )


def add_experiment_options(p: argparse.ArgumentParser, fidelity: bool = True) -> None:
    """The twin's flags; ``fidelity=False`` leaves out ``--integrator`` and ``--substeps`` (a
    command whose own options of those names set something else)."""
    g = p.add_argument_group("sampled-data twin (defaults: the paper's rig, or --config)")

    def flag(key: str, *names: str, value: Any = None, **kw) -> None:
        physical(g.add_argument(*names, **kw), "experiment", key, value)

    flag("sample_period", "--ts", type=positive_float, help="sample period [s] (default 0.0025)")
    if fidelity:
        flag("substeps", "--substeps", type=positive_int, help="plant steps per sample (default 25, i.e. 0.1 ms)")
        flag("integrator", "--integrator", choices=method_names("integrator"), help="plant integrator (default etdrk4)")
    flag(
        "counts_arm",
        "--counts-arm",
        type=encoder_counts,
        help="arm encoder counts/rev, 0 = ideal (default 655360)",
    )
    flag(
        "counts_pendulum",
        "--counts-pendulum",
        type=encoder_counts,
        help="pendulum encoder counts/rev, 0 = ideal (default 4096)",
    )
    flag("velocity_estimator", "--velocity", choices=method_names("velocity_estimator"), help="velocity estimator")
    flag("torque_limit", "--torque-limit", type=positive_float, help="torque limit [N m] (default 4)")
    flag("saturate", "--no-saturation", value=False, action="store_true", default=None, help="do not clip the torque")
    flag("noise_arm", "--noise-arm", type=nonneg_float, help="arm position noise std [rad] (default 0)")
    flag("noise_pendulum", "--noise-pendulum", type=nonneg_float, help="pendulum position noise std [rad] (default 0)")
    flag(
        "sample_jitter",
        "--jitter",
        type=fraction,
        help="sample-period jitter: each hold lasts Ts (1 + J e), e uniform in [-1, 1] (a fraction < 1; default 0)",
    )
    g.add_argument("--seed", type=int, default=0, help="PRNG seed of the measurement noise, jitter and random draws")


def configured(args: argparse.Namespace) -> tuple[System, Experiment]:
    """The System and Experiment of ``--config`` alone, or the defaults (the file is read once)."""
    cached = getattr(args, "configured_", None)
    if cached is not None:
        return cached
    conf = _config_file(args)
    try:
        pair = (System(), Experiment()) if conf is None else resolve_config((str(conf.path), conf.physical))
    except ConfigError as e:
        raise CliError(str(e)) from None
    args.configured_ = pair
    return pair


def _config_file(args: argparse.Namespace):
    """The ``--config`` file as read (once: the command line reads it before parsing), or None."""
    if getattr(args, "config", None) is None:
        return None
    if getattr(args, "config_file_", None) is None:
        try:
            args.config_file_ = read_config(args.config)
        except ConfigError as e:
            raise CliError(str(e)) from None
    return args.config_file_


def _json(path: Path) -> dict | None:
    if path.suffix.lower() != ".json":
        return None
    try:
        doc = json.loads(path.read_text())
    except (OSError, json.JSONDecodeError) as e:
        raise CliError(f"{path}: cannot read as JSON ({e})") from None
    return doc if isinstance(doc, dict) else None


def _friction_file(path: Path, flag: str) -> Dahl:
    """The Dahl friction of identify's result.json (:meth:`identification.FitResult.from_json`:
    the fitted and fixed values) or of a configuration; any other result file is refused."""
    doc = _json(path)
    if doc is None or result_kind(doc) == "config":
        try:
            return load_config(path)[0].friction
        except ConfigError as e:
            raise CliError(f"{flag}: {e}") from None
    try:
        model = FitResult.from_json(doc, source=str(path)).model
    except ResultError as e:
        raise CliError(f"{flag} {e}; give identify's result.json or a configuration") from None
    if not model.symmetric_dahl:
        raise CliError(
            f"{flag} {path}: an identification with {model.friction_label} friction; the plant and the controller of "
            "idapbc use the symmetric Dahl model: give a fit made with --friction-model dahl and without --asymmetric"
        )
    try:
        return model.friction
    except ValueError as e:  # a ParameterError of the Dahl friction
        raise CliError(f"{flag} {path}: {e}") from None


def _gains_file(path: Path) -> dict[str, dict[str, Any]]:
    """The configuration layer of ``--gains FILE``: the gains of tune's result.json
    (:meth:`tuning.TuneResult.from_json`), of design's (:meth:`tuning.GainDesign.from_json`: with
    the ``[experiment]`` settings its gains were designed for, where it adopted the filtered
    velocity estimate), or of a TOML configuration; any other JSON (identify's result.json, another
    command's file) is refused."""
    if path.suffix.lower() == ".json":
        from tuning import TuneResult

        doc = _json(path)
        try:
            if doc is not None and result_kind(doc) == "design":
                design = GainDesign.from_json(doc, str(path))
                layer: dict[str, dict[str, Any]] = {"gains": design.gains.as_dict()}
                if design.experiment_settings:
                    layer["experiment"] = dict(design.experiment_settings)
                    progress(
                        f"--gains {path}: the gains with the settings they were designed for, "
                        + ", ".join(f"{k} = {v}" for k, v in design.experiment_settings.items())
                        + " (a flag or a later layer overrides them)"
                    )
                return layer
            return {"gains": TuneResult.from_json(path).tuned.as_dict()}
        except ValueError as e:
            raise CliError(f"--gains {e}") from None
    try:
        return {"gains": load_config(path)[0].gains.as_dict()}
    except ConfigError as e:
        raise CliError(f"--gains: {e}") from None


def _flag_layers(args: argparse.Namespace) -> list[tuple[str, dict]]:
    """One layer per physical flag given on the command line, named by the flag."""
    layers = []
    for dest, (table, key, value, flag) in getattr(args, "physical_", {}).items():
        given = getattr(args, dest, None)
        if given is None or given is False and value is not None:
            continue
        layers.append((flag, {table: {key: given if value is None else value}}))
    return layers


def resolved(args: argparse.Namespace) -> tuple[System, Experiment]:
    """The run's (System, Experiment): the defaults, then ``--config``, then the friction and
    gains files, then the flags that were given, resolved once (:func:`idapbc_jax.io.resolve_config`)
    and kept on ``args``. Not yet checked against (A1)/(A3): see :func:`build_system`."""
    cached = getattr(args, "resolved_", None)
    if cached is not None:
        return cached
    layers: list[tuple[str, Any]] = []
    conf = _config_file(args)
    if conf is not None:
        layers.append((str(conf.path), conf.physical))
    if getattr(args, "friction", None) is not None:
        fr = _friction_file(args.friction, "--friction")
        layers.append((f"--friction {args.friction}", {"friction": _as_table(fr)}))
    if getattr(args, "model_friction", None) is not None:
        fr = _friction_file(args.model_friction, "--model-friction")
        layers.append((f"--model-friction {args.model_friction}", {"model_friction": _as_table(fr)}))
    if getattr(args, "gains", None) is not None:
        layers.append((f"--gains {args.gains}", _gains_file(args.gains)))
    layers += _flag_layers(args)
    try:
        pair = resolve_config(*layers)
    except ConfigError as e:
        raise CliError(str(e)) from None
    args.resolved_ = pair
    return pair


def _as_table(friction: Dahl) -> dict[str, float]:
    return {k: float(getattr(friction, k)) for k in ("sigma0", "fc", "fv")}


def gains_from(args: argparse.Namespace) -> Gains:
    """The gains of the command line over ``--gains FILE`` over ``--config`` (not yet checked)."""
    return resolved(args)[0].gains


def build_gains(args: argparse.Namespace) -> Gains:
    """:func:`gains_from`, checked against (A1) and (A3)."""
    system = resolved(args)[0]
    gains, rig = system.gains, system.rig
    adm = admissibility(rig, gains, args.delta)
    if not adm.a1_holds:
        raise CliError(f"gains violate (A1): k1*k2 = {gains.k1 * gains.k2:.6g} must be < a3/a2 = {rig.a3 / rig.a2:.6g}")
    if not adm.delta_valid:
        raise CliError(f"--delta {args.delta} must lie in (0, epsilon) = (0, {adm.epsilon:.6g})")
    if not adm.a3_holds:
        raise CliError(f"gains violate (A3): k3 = {gains.k3:.6g} must be > {adm.k3_bound:.6g} (delta = {args.delta})")
    return gains


def build_system(args: argparse.Namespace) -> System:
    """The closed loop's parameters as resolved (:func:`resolved`), the gains checked against (A1), (A3)."""
    build_gains(args)
    return resolved(args)[0]


def build_experiment(args: argparse.Namespace, **overrides) -> Experiment:
    """The experiment as resolved (:func:`resolved`); ``overrides`` are a command's own choices
    (never a value that the configuration or a flag sets)."""
    return resolved(args)[1].replace(**overrides)


def noise_key(args: argparse.Namespace, experiment: Experiment):
    """A PRNG key of ``--seed`` when the experiment draws anything (measurement noise, sample-period
    jitter, dithered quantisation), else None."""
    noisy = float(experiment.noise_arm) > 0 or float(experiment.noise_pendulum) > 0
    if noisy or float(experiment.sample_jitter) > 0 or experiment.quantization.needs_key:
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
        if name in ("out", "plot"):
            continue
        for v in value if isinstance(value, list | tuple) else (value,):
            if isinstance(v, Path) and v.is_file():
                out[str(v)] = file_sha256(v)
    return out


def _created_utc() -> str:
    """The time a result is written, ISO 8601 UTC; ``SOURCE_DATE_EPOCH`` (seconds) fixes it, so
    that a rerun can be compared byte for byte."""
    epoch = os.environ.get("SOURCE_DATE_EPOCH")
    when = (
        datetime.datetime.fromtimestamp(int(epoch), datetime.UTC)
        if epoch and epoch.strip().isdigit()
        else datetime.datetime.now(datetime.UTC)
    )
    return when.isoformat(timespec="seconds")


def _option_value(v: Any) -> Any:
    if isinstance(v, Path):
        return str(v)
    if isinstance(v, tuple | list):
        return [_option_value(x) for x in v]
    if isinstance(v, dict):
        return {str(k): _option_value(x) for k, x in v.items()}
    if isinstance(v, float) and not math.isfinite(v):
        return None
    return v if v is None or isinstance(v, bool | int | float | str) else str(v)


def resolved_options(args: argparse.Namespace) -> dict[str, Any]:
    """The run's own options as they ran (defaults included), plain values, for reading; the
    physical settings are in ``config``."""
    skip = {"argv", "command", "no_cache", "traceback", *PHYSICAL_FILES, *getattr(args, "physical_", {})}
    return {k: _option_value(v) for k, v in vars(args).items() if not k.endswith("_") and k not in skip}


def provenance(
    args: argparse.Namespace,
    system: System | None,
    experiment: Experiment | None,
    seeds: Mapping[str, Any] | None = None,
) -> dict:
    """What makes a result file rerunnable, to merge into it: ``config``, the fully resolved
    configuration with the run's own options as given under the command's name (``--config`` of the
    same command takes the file back and runs the run again), and ``provenance``: the version, the
    command line, every option as it ran, the seeds, the SHA-256 of every input file, the units and
    the time."""
    out: dict[str, Any] = {
        "provenance": {
            "idapbc_version": idapbc_jax.__version__,
            "command": args.command,
            "argv": list(getattr(args, "argv", sys.argv[1:])),
            "options": resolved_options(args),
            "seeds": dict(seeds or {}),
            "inputs_sha256": _inputs(args),
            "units": UNITS,
            "created_utc": _created_utc(),
        }
    }
    if system is not None and experiment is not None:
        out["config"] = config_dict(system, experiment)
        out["config"][args.command] = dict(getattr(args, "options_", {}))
    return out
