"""What a fit runs with (:class:`FitSettings`) and what it returns (:class:`FitResult`), which owns
identify's result.json (:meth:`FitResult.to_json`, :meth:`FitResult.from_json`)."""

from __future__ import annotations

import enum
import math
from collections.abc import Mapping
from dataclasses import dataclass, field, fields, replace
from pathlib import Path
from typing import Any

import numpy as np

from idapbc_jax import ParameterError, Rig
from idapbc_jax.io import ResultError, json_ready, kind_text, read_json, result_kind, same_values, write_json

from ._models import JOINT_KINDS, MODELS, FurutaModel, JointModel, Model, joint_model
from ._noise import MeasurementNoise

__all__ = [
    "FitSettings",
    "FitResult",
    "RESULT_KIND",
    "Objective",
    "OBJECTIVES",
    "objective_of",
    "REPROFILE_CLOSED_LOOP",
]

REPROFILE_CLOSED_LOOP = 48
"""Damped Gauss–Newton steps on the window start states between L-BFGS and Levenberg–Marquardt in
a closed-loop fit (:attr:`FitSettings.reprofile`), chosen by measurement (BENCHMARKS.md)."""


class Objective(enum.StrEnum):
    """What a fit minimises (:attr:`FitSettings.objective`); the fit compares members, never names.

    - ``WINDOWS``: the multiple-shooting windows (each from its own fitted start state);
    - ``SIMULATION``: the whole log's simulation from the state fitted on its first samples (the
      output error, the benchmark protocol's criterion);
    - ``BOTH``: the windows, then the output error from their minimum.

    Its value is the name configurations, ``--objective`` and result.json use.
    """

    WINDOWS = "windows"
    SIMULATION = "simulation"
    BOTH = "both"

    @property
    def windows(self) -> bool:
        """Whether the multiple-shooting stage runs."""
        return self is not Objective.SIMULATION

    @property
    def simulation(self) -> bool:
        """Whether the output-error stage runs."""
        return self is not Objective.WINDOWS


OBJECTIVES = tuple(o.value for o in Objective)
"""The names of the objectives (:class:`Objective`)."""


def objective_of(value: Objective | str, what: str = "objective") -> Objective:
    """The :class:`Objective` that ``value`` is or names.

    **Raises:** :class:`~idapbc_jax.ParameterError` naming ``what`` and the known names otherwise.
    """
    if isinstance(value, Objective):
        return value
    if isinstance(value, str) and value in OBJECTIVES:
        return Objective(value)
    raise ParameterError(f"{what} must be one of {', '.join(OBJECTIVES)}, got {value!r}")


@dataclass(frozen=True)
class FitSettings:
    """How a fit runs.

    **Fields:** ``window`` [s] of the multiple shooting; ``substeps`` of the integrator per
    sample; ``max_iter`` L-BFGS iterations at most; ``rtol``, ``gtol`` its stopping criteria;
    ``max_rel_std``, the relative standard error above which a parameter is flagged;
    ``gn_iter``, Levenberg–Marquardt steps after L-BFGS at most; ``objective``, an
    :class:`Objective` (or its name, one of :data:`OBJECTIVES`); ``oe_iter``, Levenberg–Marquardt steps of the output-error stage at most;
    ``multistart``, compare σ0 values about a start estimated from the log before iterating (a
    start from ``values`` or the model's own is kept); ``restarts``, with ``multistart``: when the
    fit ends above :data:`MISFIT_LOSS` (residuals over 3.2 reading errors, a local minimum or
    dynamics the model lacks), run its stages again from up to this many of the next σ0
    candidates, best scored first, and keep the run with the lowest final loss (before an
    output-error stage, not from above :data:`~identification.RESTART_CEILING_LOSS`); ``reprofile``,
    damped Gauss–Newton steps on every window's start state alone between L-BFGS and
    Levenberg–Marquardt (``None``: :data:`REPROFILE_CLOSED_LOOP` in closed loop, none otherwise);
    ``state_samples``, the samples the output-error stage fits the initial state on (the benchmark
    protocol's 20); ``oe_sigma0_decades``, with ``multistart``: the output-error stage also starts
    from σ0 moved by each of these decades and keeps the lowest loss.
    """

    window: float = 0.5
    substeps: int = 4
    max_iter: int = 60
    rtol: float = 1e-10
    gtol: float = 1e-12
    max_rel_std: float = 0.3
    gn_iter: int = 10
    objective: Objective = Objective.BOTH
    oe_iter: int = 40
    multistart: bool = True
    restarts: int = 2
    reprofile: int | None = None
    state_samples: int = 20
    oe_sigma0_decades: tuple[float, ...] = (-1.0, 1.0)

    def reprofile_steps(self, closed_loop: bool) -> int:
        """The window-state steps before the polish: ``reprofile``, or by default
        :data:`REPROFILE_CLOSED_LOOP` in closed loop and none in open loop."""
        if self.reprofile is not None:
            return self.reprofile
        return REPROFILE_CLOSED_LOOP if closed_loop else 0

    def __post_init__(self):
        object.__setattr__(self, "objective", objective_of(self.objective))


@dataclass(frozen=True, eq=False)
class FitResult:
    """A fit's outcome: ``model`` carries every parameter at its fitted or fixed value.

    ``stages`` holds, per stage run ('windows', 'simulation'), its RMS error [log units], R²,
    iterations and how it stopped; ``rms`` and ``r2`` are the last stage's. ``noise`` is the
    reading error used for each joint, ``start`` the starting values and how σ0 was found.
    ``loop``: {"loop": "open"}, or the closed loop's controller settings, the compensation
    schedule read from the log, the replay's agreement and the torque's RMS error.

    What the file records besides (:meth:`to_json`): ``source``, the log fitted; ``settings``,
    the :class:`FitSettings` the fit ran with (``reprofile`` None is resolved to the steps that ran); ``windows``, the
    multiple-shooting windows (``count``, ``samples`` each, ``window_s``, and the log's tail
    they leave out, ``dropped_tail_samples``, ``dropped_tail_s``), None where no windows stage
    ran; ``validation``, :func:`evaluate_free_run` on another log (and its ``free_run``);
    ``comparison``, :meth:`ModelComparison.as_dict`; ``config`` and ``provenance``, what makes
    the run repeatable (the command line's); ``uncertainty``, which estimate each standard error
    is (:meth:`~identification.Uncertainty.as_dict`); ``training_free_run``, the benchmark
    protocol's free run of the fitted log itself (:func:`free_run`; open-loop-stable models). ``t``, ``q_meas``, ``q_sim``, ``v_sim`` and
    ``friction`` are the fitted trajectories, for the figures: they are not in the file and not
    compared by ``==``, which compares everything else (NaN equal to NaN).

    Frozen: a changed result is a new one (``dataclasses.replace``).
    """

    model: Model
    names: tuple[str, ...]
    values: dict[str, float]
    std: dict[str, float]
    correlation: np.ndarray
    fixed: dict[str, float]
    loss: float
    rms: float
    r2: float
    history: tuple[float, ...] = ()
    stopped: str = ""
    warnings: tuple[str, ...] = ()
    identifiable: dict[str, bool] = field(default_factory=dict)
    t: np.ndarray | None = field(default=None, compare=False)
    q_meas: np.ndarray | None = field(default=None, compare=False)
    q_sim: np.ndarray | None = field(default=None, compare=False)
    v_sim: np.ndarray | None = field(default=None, compare=False)
    friction: np.ndarray | None = field(default=None, compare=False)
    seconds: float = 0.0
    noise: tuple[MeasurementNoise, ...] = ()
    stages: dict[str, dict] = field(default_factory=dict)
    start: dict = field(default_factory=dict)
    objective: Objective = Objective.WINDOWS
    loop: dict = field(default_factory=lambda: {"loop": "open"})
    source: str = ""
    settings: FitSettings | None = None
    windows: dict | None = None
    validation: dict | None = None
    comparison: dict | None = None
    config: dict | None = None
    provenance: dict | None = None
    uncertainty: dict | None = None
    training_free_run: dict | None = None

    def __post_init__(self):
        for name in ("names", "history", "warnings", "noise"):
            object.__setattr__(self, name, tuple(getattr(self, name)))
        object.__setattr__(self, "correlation", np.asarray(self.correlation, dtype=float))
        if self.settings is not None and self.settings.reprofile is None:  # the steps the fit ran
            steps = self.settings.reprofile_steps(self.loop.get("loop") == "closed")
            object.__setattr__(self, "settings", replace(self.settings, reprofile=steps))
        names = set(self.names)
        if len(names) != len(self.names):
            raise ParameterError(f"FitResult.names names a parameter twice: {self.names}")
        for what in ("values", "std", "identifiable"):
            keys = set(getattr(self, what))
            if keys != names and not (what == "identifiable" and not keys):
                raise ParameterError(
                    f"FitResult.{what} must have one entry per fitted name {self.names}, has {sorted(keys)}"
                )
        params = self.model.parameters()
        given = {**self.fixed, **self.values}
        unknown = [k for k in given if k not in params]
        if unknown:
            raise ParameterError(
                f"FitResult: {', '.join(unknown)} not a parameter of the {self.model.friction_label} {self.model.name} model"
            )
        differ = [k for k, v in given.items() if not same_values(float(params[k]), v)]
        if differ:
            raise ParameterError(f"FitResult: the model's {', '.join(differ)} differ from the fitted or fixed values")
        n = len(self.names)
        if self.correlation.shape != (n, n):
            raise ParameterError(f"FitResult.correlation must be ({n}, {n}), got {self.correlation.shape}")
        object.__setattr__(self, "objective", objective_of(self.objective, "FitResult.objective"))

    def __eq__(self, other) -> bool:
        return isinstance(other, FitResult) and same_values(self, other)

    __hash__ = None  # type: ignore[assignment]  # holds dicts and arrays

    @property
    def units(self) -> dict[str, str]:
        """The units of result.json's numbers, by model (:attr:`Model.units`)."""
        m = self.model
        known = m.joint_kind != "rotary or prismatic"
        return {
            "position": m.units["position"] if known else "rad (rotary) or m (prismatic), as in the log",
            "rms": m.units["position"] if known else "the log's position units",
            "loss": "squared reading-error standard deviations",
            **{k: m.units[k] for k in m.parameter_names},
        }

    def to_json(self) -> dict[str, Any]:
        """The contents of result.json (plain JSON values; non-finite numbers as None).

        **Returns:** a dict: ``kind`` ("identify"), ``model``, ``friction_model``, ``asymmetric``,
        ``joint`` (rotary, prismatic, or rotary or prismatic: the units), ``log``, ``params`` ({name: {value, std, identifiable}}), ``fixed``, ``correlation``
        ({names, matrix}), ``loss``, ``rms``, ``r2``, ``iterations``, ``stopped``, ``warnings``,
        ``objective``, ``loop``, ``stages``, ``noise``, ``start``, ``units``, ``settings``,
        ``window_s``, ``windows``, ``seconds``, ``history`` (the loss per iteration), ``rig``
        (the Furuta model's), and, where set, ``validation``, ``comparison``, ``config``,
        ``provenance``.
        """
        m, s = self.model, self.settings
        out: dict[str, Any] = {
            "kind": RESULT_KIND,
            "model": m.name,
            "friction_model": m.friction_model,
            "asymmetric": m.asymmetric_coulomb,
            "joint": m.joint_kind,
            "log": self.source,
            "params": {
                k: {"value": self.values[k], "std": self.std[k], "identifiable": self.identifiable.get(k, False)}
                for k in self.names
            },
            "fixed": self.fixed,
            "correlation": {"names": list(self.names), "matrix": self.correlation.tolist()},
            "loss": self.loss,
            "rms": self.rms,
            "r2": self.r2,
            "iterations": max(len(self.history) - 1, 0),
            "stopped": self.stopped,
            "warnings": list(self.warnings),
            "objective": self.objective.value,
            "loop": self.loop,
            "stages": self.stages,
            "noise": [n.as_dict() for n in self.noise],
            "start": self.start,
            "units": self.units,
            "settings": None
            if s is None
            else {
                "window_s": s.window,
                "substeps": s.substeps,
                "max_iter": s.max_iter,
                "gn_iter": s.gn_iter,
                "oe_iter": s.oe_iter,
                "rtol": s.rtol,
                "gtol": s.gtol,
                "max_rel_std": s.max_rel_std,
                "multistart": s.multistart,
                "restarts": s.restarts,
                "reprofile": s.reprofile,
                "objective": s.objective.value,
                "state_samples": s.state_samples,
                "oe_sigma0_decades": list(s.oe_sigma0_decades),
            },
            "window_s": None if s is None else s.window,
            "windows": self.windows,
            "seconds": self.seconds,
            "history": list(self.history),
        }
        if isinstance(m, FurutaModel):
            out["rig"] = {f.name: float(getattr(m.rig, f.name)) for f in fields(m.rig)}
        for name in ("validation", "comparison", "config", "provenance", "uncertainty", "training_free_run"):
            if getattr(self, name) is not None:
                out[name] = getattr(self, name)
        return json_ready(out)

    @classmethod
    def from_json(cls, doc: Mapping[str, Any], source: str = "the document") -> FitResult:
        """The result that :meth:`to_json` wrote (from files of earlier versions too, which lack
        ``kind``, ``history``, ``windows``; numbers written as null read back as NaN).

        **Arguments:** ``doc``, the parsed result.json; ``source``, its name for the messages.

        **Returns:** a :class:`FitResult` without the trajectories (``t``, ``q_sim``, ... None).

        Raises :class:`~idapbc_jax.io.ResultError`, one line, for a document that is not the
        result of an identification (a tune or doa result, a configuration) or lacks an entry.
        """
        kind = result_kind(doc)
        if kind != RESULT_KIND:
            raise ResultError(f"{source}: {kind_text(kind)}, not a result of idapbc identify")
        try:
            return cls._read(doc)
        except KeyError as e:
            raise ResultError(f"{source}: a result of idapbc identify without the entry {e}") from None
        except (TypeError, ValueError, AttributeError) as e:
            text = " ".join(str(e).split())
            raise ResultError(f"{source}: a result of idapbc identify that cannot be read ({text})") from None

    @classmethod
    def _read(cls, doc: Mapping[str, Any]) -> FitResult:
        model: Model
        if doc["model"] == JointModel.name:
            model = joint_model(doc["friction_model"], bool(doc["asymmetric"]), str(doc.get("joint", JOINT_KINDS[-1])))
        elif doc["model"] == FurutaModel.name:
            if doc["friction_model"] != "dahl" or doc["asymmetric"]:
                raise ParameterError("the Furuta model's friction is the symmetric Dahl model")
            rig = doc.get("rig") or (doc.get("config") or {}).get("rig") or {}
            model = FurutaModel(rig=Rig(**{k: float(v) for k, v in rig.items()}))
        else:
            raise ParameterError(f"unknown model {doc['model']!r}; known: {', '.join(MODELS)}")
        params = doc["params"]
        names = tuple(params)
        values = {k: _number(params[k]["value"]) for k in names}
        fixed = {k: _number(v) for k, v in doc.get("fixed", {}).items()}
        unknown = [k for k in {**fixed, **values} if k not in model.parameter_names]
        if unknown:
            raise ParameterError(
                f"{', '.join(unknown)} not a parameter of the {model.friction_label} {model.name} model"
            )
        s = doc.get("settings")
        settings = None
        if s is not None:
            settings = FitSettings(
                window=float(s["window_s"]),
                substeps=int(s["substeps"]),
                max_iter=int(s["max_iter"]),
                rtol=float(s["rtol"]),
                gtol=float(s["gtol"]),
                max_rel_std=float(s["max_rel_std"]),
                gn_iter=int(s["gn_iter"]),
                objective=objective_of(str(s.get("objective", doc["objective"]))),
                oe_iter=int(s["oe_iter"]),
                multistart=bool(s["multistart"]),
                restarts=int(s["restarts"]),
                reprofile=None if s.get("reprofile") is None else int(s["reprofile"]),
                state_samples=int(s.get("state_samples", FitSettings.state_samples)),
                oe_sigma0_decades=tuple(float(d) for d in s.get("oe_sigma0_decades", ())),
            )
        matrix = doc["correlation"]["matrix"]
        corr = np.array([[_number(v) for v in row] for row in matrix], dtype=float).reshape(len(names), len(names))
        return cls(
            model=model.with_parameters(**fixed, **values),
            names=names,
            values=values,
            std={k: _number(params[k]["std"]) for k in names},
            correlation=corr,
            fixed=fixed,
            loss=_number(doc["loss"]),
            rms=_number(doc["rms"]),
            r2=_number(doc["r2"]),
            history=tuple(_number(v) for v in doc.get("history", ())),
            stopped=str(doc.get("stopped", "")),
            warnings=tuple(str(w) for w in doc.get("warnings", ())),
            identifiable={k: bool(params[k]["identifiable"]) for k in names},
            seconds=_number(doc.get("seconds", 0.0)),
            noise=tuple(MeasurementNoise(str(n["kind"]), float(n["step"]), float(n["sigma"])) for n in doc["noise"]),
            stages=dict(doc.get("stages", {})),
            start=dict(doc.get("start", {})),
            objective=objective_of(str(doc["objective"]), "FitResult.objective"),
            loop=dict(doc.get("loop", {"loop": "open"})),
            source=str(doc.get("log", "")),
            settings=settings,
            windows=doc.get("windows"),
            validation=doc.get("validation"),
            comparison=doc.get("comparison"),
            config=doc.get("config"),
            provenance=doc.get("provenance"),
            uncertainty=doc.get("uncertainty"),
            training_free_run=doc.get("training_free_run"),
        )

    def save(self, path: str | Path) -> Path:
        """Write :meth:`to_json` to ``path`` (folders created); returns the path."""
        write_json(path, self.to_json())
        return Path(path)

    @classmethod
    def load(cls, path: str | Path) -> FitResult:
        """:meth:`from_json` of the file ``path`` (ResultError, one line, for an unreadable file)."""
        return cls.from_json(read_json(path), source=str(path))


RESULT_KIND = "identify"
"""The ``kind`` of identify's result.json (:func:`idapbc_jax.io.result_kind`)."""


def _number(v: Any) -> float:
    """A number of a result file: null (a non-finite number written) reads as NaN."""
    return math.nan if v is None else float(v)
