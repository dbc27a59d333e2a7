"""A rig in a file: the TOML configuration of the closed loop, read and written at the edge.

A configuration holds everything a run needs besides its own arguments: the rig of Table I, the
plant's Dahl friction, the friction and the rig the controller believes (``[model_friction]``,
``[model_rig]``, optional), the gains, and the experiment (sample period, sub-steps, encoders, torque limit, noise, velocity
estimator, observer, compensation, saturation). Every value is in SI units, angles in rad; an
encoder count of 0 means an ideal sensor. Missing tables and keys keep their defaults (the paper's
values); an unknown table or key, a value of the wrong type (``saturate = "false"``) or outside
its range is an error that names it, before any work. An angle is a number in rad or a string
with its unit (``qd1 = "-90deg"``). Tables named after a command hold that command's options
(read by the command line, :mod:`idapbc_jax.cli._options`). Read with the standard library's
``tomllib``; :func:`resolve_config` is the one resolution of defaults, files and flags.

:func:`config_dict` turns a (System, Experiment) into the same nested dict, which result files
embed as their fully resolved configuration; :func:`load_config` also reads it back from such a
result file (its ``"config"`` entry), so any result can be rerun from its own file.
"""

from __future__ import annotations

import json
import math
import tomllib
from collections.abc import Mapping, Sequence
from dataclasses import fields
from pathlib import Path
from typing import Any, NamedTuple

from ._methods import METHOD_KINDS, METHODS, method, method_names
from ._params import (
    GAIN_NAMES,
    Dahl,
    Experiment,
    Gains,
    Motor,
    ParameterError,
    Rig,
    System,
    is_paper_rig,
)

__all__ = [
    "CONFIG_KEYS",
    "CONFIG_UNITS",
    "COMMAND_TABLES",
    "ConfigKey",
    "ConfigError",
    "ConfigFile",
    "config_dict",
    "experiment_with",
    "system_from_config",
    "resolve_config",
    "read_config",
    "load_config",
    "config_toml",
    "parse_angle_text",
]


class ConfigError(ParameterError):
    """A configuration cannot be used; the message names the file, the table and the key."""


class ConfigKey(NamedTuple):
    """One key of a configuration table: its type, unit and meaning.

    ``kind``: ``"number"`` (a finite int or float), ``"angle"`` (a number in rad, or a string with
    the unit, ``"-90deg"`` / ``"1.5rad"``), ``"bool"`` (true/false, never a string), ``"counts"``
    (encoder counts/rev: 0 = ideal, else a whole number >= 2), ``"whole"`` (a whole number >= 1),
    ``"choice"`` (one of ``choices``; for a numerical method, ``method`` names its kind of
    :data:`~idapbc_jax.twin.METHOD_KINDS`, and the choices are the registry's names when the file
    is read, those registered included).
    """

    kind: str
    unit: str
    doc: str
    choices: tuple[str, ...] = ()
    method: str = ""

    def allowed(self) -> tuple[str, ...]:
        """The values a ``"choice"`` key takes now."""
        return method_names(self.method) if self.method else self.choices


def _rig_keys(doc: bool, plant: bool = True) -> dict[str, ConfigKey]:
    spec = {
        "l1": ("m", "arm length"),
        "m1": ("kg", "arm mass"),
        "lc1": ("m", "arm centre of mass"),
        "I1": ("kg m^2", "arm inertia"),
        "l2": ("m", "pendulum length (recorded; the model's a1..a4 of eq. 28 use lc2, not l2)"),
        "m2": ("kg", "pendulum mass"),
        "lc2": ("m", "pendulum centre of mass"),
        "I2": ("kg m^2", "pendulum inertia"),
        "g": ("m/s^2", "gravity"),
        "b2": ("N m s/rad", "pendulum joint viscous friction (the plant's; the controller's model has none)"),
    }
    if not plant:  # the controller's model rig: the IDA-PBC law (eqs. 28-31) has no pendulum friction
        del spec["b2"]
    return {k: ConfigKey("number", u, d if doc else "") for k, (u, d) in spec.items()}


def _friction_keys(doc: bool) -> dict[str, ConfigKey]:
    spec = {
        "sigma0": ("N m/rad", "bristle stiffness"),
        "fc": ("N m", "Coulomb level"),
        "fv": ("N m s/rad", "viscous"),
    }
    return {k: ConfigKey("number", u, d if doc else "") for k, (u, d) in spec.items()}


_BUILT_IN = {kind: tuple(METHODS[kind]) for kind in METHOD_KINDS}  # the built-in ones, for the schema's text

CONFIG_KEYS: dict[str, dict[str, ConfigKey]] = {
    "rig": _rig_keys(True),
    "friction": _friction_keys(True),
    "model_friction": _friction_keys(False),
    "model_rig": _rig_keys(False, plant=False),
    "gains": {k: ConfigKey("number", "-", "") for k in GAIN_NAMES},
    "motor": {
        "kt": ConfigKey("number", "N m/A", "torque constant"),
        "km": ConfigKey("number", "V s/rad", "back-EMF constant"),
        "R": ConfigKey("number", "ohm", "armature resistance"),
        "gear": ConfigKey("number", "-", "gear ratio n, motor to arm (1 = direct drive)"),
        "voltage_limit": ConfigKey("number", "V", "the driver's voltage limit (sets the torque limit n kt V/R)"),
        "compensate_back_emf": ConfigKey("bool", "-", "the driver adds the estimated back-EMF n km v1 to the voltage"),
    },
    "experiment": {
        "qd1": ConfigKey("angle", "rad", 'desired arm angle (a number in rad, or a string such as "-90deg")'),
        "sample_period": ConfigKey("number", "s", "controller sample period Ts"),
        "substeps": ConfigKey("whole", "-", "plant integrator steps per sample"),
        "integrator": ConfigKey("choice", "-", "the plant integrator", _BUILT_IN["integrator"], "integrator"),
        "counts_arm": ConfigKey("counts", "counts/rev", "encoder counts/rev of the arm, 0 = ideal"),
        "counts_pendulum": ConfigKey("counts", "counts/rev", "encoder counts/rev of the pendulum, 0 = ideal"),
        "torque_limit": ConfigKey("number", "N m", "torque limit (with a [motor]: its gear kt voltage_limit / R)"),
        "saturate": ConfigKey("bool", "-", "clip the torque at the limit"),
        "compensation": ConfigKey("bool", "-", "friction compensation on"),
        "velocity_estimator": ConfigKey(
            "choice", "-", "the velocity estimator", _BUILT_IN["velocity_estimator"], "velocity_estimator"
        ),
        "velocity_cutoff": ConfigKey(
            "number", "rad/s", 'corner of the filtered estimator (velocity_estimator = "filtered" only)'
        ),
        "observer": ConfigKey("choice", "-", "discretisation of the observer", _BUILT_IN["observer"], "observer"),
        "noise_arm": ConfigKey("number", "rad", "std of the arm's position noise"),
        "noise_pendulum": ConfigKey("number", "rad", "std of the pendulum's position noise"),
        "sample_jitter": ConfigKey("number", "-", "fraction of Ts, amplitude of the uniform sample-period jitter"),
        "quantization": ConfigKey(
            "choice",
            "-",
            "the encoders' rounding or its dithered surrogate",
            _BUILT_IN["quantization"],
            "quantization",
        ),
    },
}
"""Tables and keys of a configuration: each key's type, unit and meaning. The one schema that
:func:`resolve_config` checks and :func:`config_toml` writes."""


def _describe(key: ConfigKey) -> str:
    what = " | ".join(key.choices) if key.kind == "choice" else key.unit
    return f"{what}, {key.doc}" if key.doc else what


CONFIG_UNITS: dict[str, dict[str, str]] = {
    table: {k: _describe(key) for k, key in keys.items()} for table, keys in CONFIG_KEYS.items()
}
"""Tables and keys of a configuration, with each key's unit and meaning (text of :data:`CONFIG_KEYS`)."""

_CLASSES = {"rig": Rig, "friction": Dahl, "model_friction": Dahl, "model_rig": Rig, "gains": Gains, "motor": Motor}
_OPTIONAL = ("model_friction", "model_rig", "motor")  # absent: the controller believes the plant's own; no motor


def parse_angle_text(text: str) -> float:
    """An angle in rad from text: a number (rad), or a number followed by ``deg`` or ``rad``.

    **Raises:** ``ValueError`` naming the text when it is not such an angle or not finite.
    """
    num, unit = text.strip(), "rad"
    if num.lower().endswith(("deg", "rad")):
        num, unit = num[:-3].strip(), num[-3:].lower()
    try:
        v = float(num)
    except ValueError:
        raise ValueError(f"expected an angle (a number, optionally followed by deg or rad), got {text!r}") from None
    if not math.isfinite(v):
        raise ValueError(f"expected a finite angle, got {text!r}")
    return math.radians(v) if unit == "deg" else v


def _plain(v: Any) -> Any:
    return v if isinstance(v, bool | str) or v is None else float(v) if not isinstance(v, int) else v


def config_dict(system: System, experiment: Experiment) -> dict[str, dict[str, Any]]:
    """The fully resolved configuration of a run as a nested dict of plain values."""
    out: dict[str, dict[str, Any]] = {
        "rig": {f.name: float(getattr(system.rig, f.name)) for f in fields(Rig)},
        "friction": {f.name: float(getattr(system.friction, f.name)) for f in fields(Dahl)},
        "gains": system.gains.as_dict(),
        "experiment": {},
    }
    for name in _OPTIONAL:
        model = getattr(system, name)
        if model is not None:
            out[name] = {k: _plain(getattr(model, k)) for k in CONFIG_KEYS[name]}
    for key in CONFIG_KEYS["experiment"]:
        if key == CUTOFF_KEY:  # the estimator's own setting, written where it has one
            if experiment.velocity_estimator.uses_cutoff:
                out["experiment"][key] = float(experiment.velocity_estimator.cutoff)
            continue
        v = getattr(experiment, key)
        if key.startswith("counts_"):
            v = 0 if v is None else int(v)
        elif key in METHOD_KINDS:
            v = v.name  # a method is written by its name in the registry
        out["experiment"][key] = _plain(v)
    return out


def _value(table: str, key: str, value: Any, source: str) -> Any:
    """``value`` of ``[table] key`` checked against its :class:`ConfigKey`, as the pytrees take it."""
    spec = CONFIG_KEYS[table][key]
    where = f"{source}: [{table}] {key}"
    number = isinstance(value, int | float) and not isinstance(value, bool)
    if spec.kind in ("number", "angle"):
        if spec.kind == "angle" and isinstance(value, str):
            try:
                return parse_angle_text(value)
            except ValueError as e:
                raise ConfigError(f"{where}: {e}") from None
        if not number:
            want = 'a number in rad or a string such as "-90deg"' if spec.kind == "angle" else "a number"
            raise ConfigError(f"{where} must be {want}, got {value!r}")
        if not math.isfinite(value):
            raise ConfigError(f"{where} must be finite, got {value}")
        return float(value)
    if spec.kind == "bool":
        if not isinstance(value, bool):
            raise ConfigError(f"{where} must be true or false (not a string or number), got {value!r}")
        return value
    if spec.kind == "counts":
        if not isinstance(value, int) or isinstance(value, bool) or value < 0 or value == 1:
            raise ConfigError(f"{where} must be 0 (ideal) or a whole number >= 2, got {value!r}")
        return None if value == 0 else value
    if spec.kind == "whole":
        if not isinstance(value, int) or isinstance(value, bool) or value < 1:
            raise ConfigError(f"{where} must be a whole number >= 1, got {value!r}")
        return value
    if not isinstance(value, str) or value not in spec.allowed():
        raise ConfigError(f"{where} must be one of {', '.join(map(repr, spec.allowed()))}, got {value!r}")
    return value


def _checked(doc: Mapping[str, Any], source: str) -> dict[str, dict[str, Any]]:
    """The physical tables of ``doc``, every key known and every value of its type."""
    out: dict[str, dict[str, Any]] = {}
    for name, table in doc.items():
        if name not in CONFIG_KEYS:
            raise ConfigError(f"{source}: unknown table [{name}]; known: {', '.join(CONFIG_KEYS)}")
        if not isinstance(table, Mapping):
            raise ConfigError(f"{source}: [{name}] must be a table")
        for key in table:
            if key not in CONFIG_KEYS[name]:
                raise ConfigError(f"{source}: unknown key {key!r} in [{name}]; known: {', '.join(CONFIG_KEYS[name])}")
        out[name] = {k: _value(name, k, v, source) for k, v in table.items()}
        _build_table(name, out[name], source, final=False)  # each layer's values checked where they come from
    return out


CUTOFF_KEY = "velocity_cutoff"
"""The ``[experiment]`` key of the filtered velocity estimator's corner, ``FilteredDifference.cutoff``."""


def experiment_with(experiment: Experiment, settings: Mapping[str, Any], source: str = "settings") -> Experiment:
    """``experiment`` with the ``[experiment]`` keys ``settings`` of a configuration applied
    (``velocity_cutoff`` is the corner of the velocity estimator they leave in place).

    **Raises:** :class:`ConfigError` naming ``source`` where ``velocity_cutoff`` is given for an
    estimator without a corner (other than the default corner, which earlier versions wrote for
    every estimator).
    """
    values = dict(settings)
    cutoff = values.pop(CUTOFF_KEY, None)
    try:
        out = experiment.replace(**values) if values else experiment
        if cutoff is None:
            return out
        estimator = out.velocity_estimator
        if estimator.uses_cutoff:
            return out.replace(velocity_estimator=estimator.replace(cutoff=cutoff))
    except (TypeError, ValueError) as e:
        raise ConfigError(f"{source}: [experiment] {e}") from None
    if math.isclose(float(cutoff), _DEFAULT_CUTOFF, rel_tol=1e-12):
        return out
    raise ConfigError(
        f"{source}: [experiment] {CUTOFF_KEY} = {float(cutoff):g} rad/s is the corner of the filtered velocity "
        f'estimator, but velocity_estimator is {estimator.name!r}: set velocity_estimator = "filtered", or leave '
        f"{CUTOFF_KEY} out"
    )


_DEFAULT_CUTOFF = float(METHODS["velocity_estimator"]["filtered"].cutoff)


def _build_table(name: str, values: Mapping[str, Any], source: str, final: bool = True) -> Any:
    """The pytree of table ``name`` from its checked ``values``; an ``[experiment]`` table that is
    one layer of several (``final`` False) and does not name the estimator leaves the corner's
    consistency with it to the merged table, since another layer may name it."""
    if name == "experiment":
        values = dict(values)
        cutoff = values.get(CUTOFF_KEY)
        if cutoff is not None and not cutoff > 0:
            raise ConfigError(f"{source}: [experiment] {CUTOFF_KEY} must be > 0 rad/s, got {cutoff:g}")
        if not final and "velocity_estimator" not in values:
            values.pop(CUTOFF_KEY, None)
        return experiment_with(Experiment(), values, source)
    try:
        return _CLASSES[name](**values)
    except (TypeError, ValueError) as e:
        raise ConfigError(f"{source}: [{name}] {e}") from None


def resolve_config(*layers: tuple[str, Mapping[str, Any]]) -> tuple[System, Experiment]:
    """The one resolution of a run's physical settings: the defaults (the paper's values), then
    each layer in turn, the last winning key by key.

    **Arguments:**
    - ``layers``: ``(source, doc)`` pairs, ``doc`` a nested dict {table: {key: value}} of
      :data:`CONFIG_KEYS` (a configuration file, a friction or gains file, the command line's
      flags); ``source`` names it in errors (a path, or the flags).

    **Returns:** the (System, Experiment) that runs. A layer that names a velocity estimator
    without a corner drops the ``velocity_cutoff`` of the layers before it. A key of no table, a value of the wrong type
    (``saturate = "false"``), an angle without a known unit or a value out of its range raises
    :class:`ConfigError` naming the source, the table and the key, before any work.
    """
    merged: dict[str, dict[str, Any]] = {}
    for source, doc in layers:
        for name, table in _checked(doc, source).items():
            if name == "experiment" and "velocity_estimator" in table and CUTOFF_KEY not in table:
                if not method("velocity_estimator", table["velocity_estimator"]).uses_cutoff:
                    merged.get(name, {}).pop(CUTOFF_KEY, None)  # an estimator without a corner drops the earlier one
            merged.setdefault(name, {}).update(table)
    built: dict[str, Any] = {}
    for name in _CLASSES:
        t = merged.get(name, {})
        built[name] = None if name in _OPTIONAL and not t else _build_table(name, t, "config")
    exp_table = dict(merged.get("experiment", {}))
    motor = built["motor"]
    if motor is not None:  # the torque limit is the motor's: n kt voltage_limit / R
        limit = float(motor.torque_limit)
        given = exp_table.get("torque_limit")
        if given is not None and not math.isclose(given, limit, rel_tol=1e-9):
            raise ConfigError(
                f"config: [experiment] torque_limit = {given:g} N m conflicts with [motor]: a motor's torque limit is "
                f"gear kt voltage_limit / R = {limit:g} N m; leave torque_limit out, or set [motor] voltage_limit"
            )
        exp_table["torque_limit"] = limit
    experiment = _build_table("experiment", exp_table, "config")
    return System(**built), experiment


def system_from_config(doc: dict, source: str = "config") -> tuple[System, Experiment]:
    """(System, Experiment) from a configuration dict; defaults where a table or key is missing."""
    return resolve_config((source, doc))


class ConfigFile(NamedTuple):
    """A configuration as read from a file: its physical tables, the tables of commands'
    options (``[simulate]``, ``[doa]``, ...), and, for a result file of idapbc, the command that
    wrote it (``None`` for a TOML configuration)."""

    path: Path
    physical: dict[str, Any]
    commands: dict[str, dict[str, Any]]
    result_of: str | None


COMMAND_TABLES = ("simulate", "reproduce", "info", "config", "design", "identify", "excite", "tune", "doa")
"""The tables that hold a command's own options (``[doa] samples = 4000``): one per ``idapbc``
command, read by the command line; every other table is physical and checked here."""


def read_config(path: str | Path, commands: Sequence[str] = COMMAND_TABLES) -> ConfigFile:
    """Read a TOML configuration, or the ``"config"`` entry of a result JSON written by ``idapbc``.

    **Arguments:** ``path``; ``commands``: the names of the tables that hold a command's options
    (kept apart, unchecked here: their command checks them).

    **Returns:** a :class:`ConfigFile`; its physical tables are checked (:func:`resolve_config`).
    """
    path = Path(path)
    try:
        text = path.read_text()
    except OSError as e:
        raise ConfigError(f"{path}: cannot read ({e.strerror or e})") from None
    result_of = None
    if path.suffix.lower() == ".json":
        try:
            doc = json.loads(text)
        except json.JSONDecodeError as e:
            raise ConfigError(f"{path}: not JSON ({e})") from None
        if not isinstance(doc, dict) or not isinstance(doc.get("config"), dict):
            raise ConfigError(f"{path}: a result file of idapbc holds its configuration under 'config'; none here")
        prov = doc.get("provenance")
        result_of = str(prov.get("command")) if isinstance(prov, dict) and prov.get("command") else "unknown"
        doc = doc["config"]
    else:
        try:
            doc = tomllib.loads(text)
        except tomllib.TOMLDecodeError as e:
            raise ConfigError(f"{path}: not valid TOML ({e})") from None
    physical = {k: v for k, v in doc.items() if k not in commands}
    command_tables = {k: v for k, v in doc.items() if k in commands}
    for name, table in command_tables.items():
        if not isinstance(table, dict):
            raise ConfigError(f"{path}: [{name}] must be a table")
    resolve_config((str(path), physical))  # checked now, before any work
    return ConfigFile(path, physical, command_tables, result_of)


def load_config(path: str | Path) -> tuple[System, Experiment]:
    """The (System, Experiment) of a TOML configuration or of a result JSON's ``"config"``."""
    conf = read_config(path)
    return resolve_config((str(conf.path), conf.physical))


def _toml_value(v: Any) -> str:
    if isinstance(v, bool):
        return "true" if v else "false"
    if isinstance(v, str):
        return json.dumps(v)
    if isinstance(v, int):
        return str(v)
    return repr(float(v))


def config_toml(system: System | None = None, experiment: Experiment | None = None) -> str:
    """A commented TOML configuration of ``system`` and ``experiment`` (defaults: the paper's)."""
    system = System() if system is None else system
    d = config_dict(system, Experiment() if experiment is None else experiment)
    lines = [
        "# idapbc configuration. SI units; angles in rad. Every key is optional (default: the paper's value).",
        "# Command-line flags override these values. A table named after a command ([simulate], [doa], [tune],",
        "# [identify], ...) holds that command's own options under their long names (e.g. [doa] samples = 4000).",
    ]
    heads = {
        "rig": "the Furuta pendulum (Table I)"
        if is_paper_rig(system.rig)
        else "the Furuta pendulum (configured; the defaults are Table I's)",
        "friction": "the plant's Dahl friction at the arm (eqs. 2-3)",
        "model_friction": "the friction the controller believes (compensation and observer); omit = [friction]",
        "model_rig": "the rig the controller believes (its law, passive output, momenta); omit = [rig]",
        "gains": f"IDA-PBC gains {', '.join(GAIN_NAMES)}",
        "motor": "a voltage-driven DC motor at the arm; omit = a torque drive (the paper's)",
        "experiment": "the sampled-data twin of the rig (Section 3.1)",
    }
    for name in CONFIG_UNITS:
        lines += ["", f"# {heads[name]}"]
        if name not in d:
            lines += [f"# [{name}]"] + [f"# {k} = ...  # {u}" for k, u in CONFIG_UNITS[name].items()]
            continue
        lines.append(f"[{name}]")
        for key in CONFIG_UNITS[name]:
            if key in d[name]:
                lines.append(f"{key} = {_toml_value(d[name][key])}  # {CONFIG_UNITS[name][key]}")
            else:  # a setting the configured method does not have
                lines.append(f"# {key} = ...  # {CONFIG_UNITS[name][key]}")
    return "\n".join(lines) + "\n"
