"""A rig in a file: the TOML configuration of the closed loop, read and written at the edge.

A configuration holds everything a run needs besides its own arguments: the rig of Table I, the
plant's Dahl friction, the friction and the rig the controller believes (``[model_friction]``,
``[model_rig]``, optional), the gains, and the experiment (sample period, sub-steps, encoders, torque limit, noise, velocity
estimator, observer, compensation, saturation). Every value is in SI units, angles in rad; an
encoder count of 0 means an ideal sensor. Missing tables and keys keep their defaults (the paper's
values); an unknown table or key, a value of the wrong type or outside its range is an error that
names it. Read with the standard library's ``tomllib``.

:func:`config_dict` turns a (System, Experiment) into the same nested dict, which result files
embed as their fully resolved configuration; :func:`load_config` also reads it back from such a
result file (its ``"config"`` entry), so any result can be rerun from its own file.
"""

from __future__ import annotations

import json
import math
import tomllib
from dataclasses import fields
from pathlib import Path
from typing import Any

from ._params import GAIN_NAMES, Dahl, Experiment, Gains, ParameterError, Rig, System, is_paper_rig

__all__ = ["CONFIG_UNITS", "config_dict", "system_from_config", "load_config", "config_toml", "ConfigError"]


class ConfigError(ParameterError):
    """A configuration cannot be used; the message names the file, the table and the key."""


CONFIG_UNITS: dict[str, dict[str, str]] = {
    "rig": {
        "l1": "m, arm length",
        "m1": "kg, arm mass",
        "lc1": "m, arm centre of mass",
        "I1": "kg m^2, arm inertia",
        "l2": "m, pendulum length",
        "m2": "kg, pendulum mass",
        "lc2": "m, pendulum centre of mass",
        "I2": "kg m^2, pendulum inertia",
        "g": "m/s^2, gravity",
    },
    "friction": {"sigma0": "N m/rad, bristle stiffness", "fc": "N m, Coulomb level", "fv": "N m s/rad, viscous"},
    "model_friction": {"sigma0": "N m/rad", "fc": "N m", "fv": "N m s/rad"},
    "model_rig": {
        "l1": "m",
        "m1": "kg",
        "lc1": "m",
        "I1": "kg m^2",
        "l2": "m",
        "m2": "kg",
        "lc2": "m",
        "I2": "kg m^2",
        "g": "m/s^2",
    },
    "gains": {"k1": "-", "k2": "-", "k3": "-", "kp": "-", "kv": "-"},
    "experiment": {
        "qd1": "rad, desired arm angle",
        "sample_period": "s, controller sample period Ts",
        "substeps": "plant integrator steps per sample",
        "integrator": "etdrk4 | midpoint | semi-implicit, the plant integrator",
        "counts_arm": "encoder counts/rev of the arm, 0 = ideal",
        "counts_pendulum": "encoder counts/rev of the pendulum, 0 = ideal",
        "torque_limit": "N m, motor limit",
        "saturate": "clip the torque at the limit",
        "compensation": "friction compensation on",
        "velocity_estimator": "backward | filtered | exact",
        "velocity_cutoff": "rad/s, corner of the filtered estimator",
        "observer": "exact | euler, discretisation of the observer",
        "noise_arm": "rad, std of the arm's position noise",
        "noise_pendulum": "rad, std of the pendulum's position noise",
        "sample_jitter": "fraction of Ts, amplitude of the uniform sample-period jitter",
        "quantization": "round | dither",
    },
}
"""Tables and keys of a configuration, with each key's unit and meaning."""

_CLASSES = {"rig": Rig, "friction": Dahl, "model_friction": Dahl, "model_rig": Rig, "gains": Gains}
_OPTIONAL = ("model_friction", "model_rig")  # absent: the controller believes the plant's own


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
            out[name] = {f.name: float(getattr(model, f.name)) for f in fields(model)}
    for key in CONFIG_UNITS["experiment"]:
        v = getattr(experiment, key)
        if key.startswith("counts_"):
            v = 0 if v is None else int(v)
        out["experiment"][key] = _plain(v)
    return out


def _table(doc: dict, name: str, source: str) -> dict[str, Any]:
    t = doc.get(name, {})
    if not isinstance(t, dict):
        raise ConfigError(f"{source}: [{name}] must be a table")
    for key, value in t.items():
        if key not in CONFIG_UNITS[name]:
            raise ConfigError(f"{source}: unknown key {key!r} in [{name}]; known: {', '.join(CONFIG_UNITS[name])}")
        if isinstance(value, float) and not math.isfinite(value):
            raise ConfigError(f"{source}: [{name}] {key} must be finite, got {value}")
    return t


def system_from_config(doc: dict, source: str = "config") -> tuple[System, Experiment]:
    """(System, Experiment) from a configuration dict; defaults where a table or key is missing."""
    unknown = set(doc) - set(CONFIG_UNITS)
    if unknown:
        raise ConfigError(f"{source}: unknown table(s) {', '.join(sorted(unknown))}; known: {', '.join(CONFIG_UNITS)}")
    built: dict[str, Any] = {}
    for name, cls in _CLASSES.items():
        t = _table(doc, name, source)
        if name in _OPTIONAL and not t:
            built[name] = None
            continue
        try:
            built[name] = cls(**{k: float(v) for k, v in t.items()})
        except (TypeError, ValueError) as e:
            raise ConfigError(f"{source}: [{name}] {e}") from None
    exp = dict(_table(doc, "experiment", source))
    for key in ("counts_arm", "counts_pendulum"):
        if key in exp:
            v = exp[key]
            if not isinstance(v, int) or isinstance(v, bool) or v < 0 or v == 1:
                raise ConfigError(f"{source}: [experiment] {key} must be 0 (ideal) or a whole number >= 2, got {v!r}")
            exp[key] = None if v == 0 else v
    try:
        experiment = Experiment(**exp)
    except (TypeError, ValueError) as e:
        raise ConfigError(f"{source}: [experiment] {e}") from None
    system = System(**built)
    return system, experiment


def load_config(path: str | Path) -> tuple[System, Experiment]:
    """Read a TOML configuration, or the ``"config"`` entry of a result JSON written by ``idapbc``."""
    path = Path(path)
    try:
        text = path.read_text()
    except OSError as e:
        raise ConfigError(f"{path}: cannot read ({e.strerror or e})") from None
    if path.suffix.lower() == ".json":
        try:
            doc = json.loads(text)
        except json.JSONDecodeError as e:
            raise ConfigError(f"{path}: not JSON ({e})") from None
        if not isinstance(doc, dict) or "config" not in doc:
            raise ConfigError(f"{path}: a result file of idapbc holds its configuration under 'config'; none here")
        doc = doc["config"]
    else:
        try:
            doc = tomllib.loads(text)
        except tomllib.TOMLDecodeError as e:
            raise ConfigError(f"{path}: not valid TOML ({e})") from None
    return system_from_config(doc, str(path))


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
        "# Command-line flags override these values.",
    ]
    heads = {
        "rig": "the Furuta pendulum (Table I)"
        if is_paper_rig(system.rig)
        else "the Furuta pendulum (configured; the defaults are Table I's)",
        "friction": "the plant's Dahl friction at the arm (eqs. 2-3)",
        "model_friction": "the friction the controller believes (compensation and observer); omit = [friction]",
        "model_rig": "the rig the controller believes (its law, passive output, momenta); omit = [rig]",
        "gains": f"IDA-PBC gains {', '.join(GAIN_NAMES)}",
        "experiment": "the sampled-data twin of the rig (Section 3.1)",
    }
    for name in CONFIG_UNITS:
        lines += ["", f"# {heads[name]}"]
        if name not in d:
            lines += [f"# [{name}]"] + [f"# {k} = ...  # {u}" for k, u in CONFIG_UNITS[name].items()]
            continue
        lines.append(f"[{name}]")
        for key, value in d[name].items():
            lines.append(f"{key} = {_toml_value(value)}  # {CONFIG_UNITS[name][key]}")
    return "\n".join(lines) + "\n"
