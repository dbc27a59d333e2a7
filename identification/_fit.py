"""Multiple-shooting fit of the friction (and inertia, offset) through the simulator, and its
uncertainty.

The log is cut into windows of ``window`` seconds. Each window is simulated from its own start
state: the measured position, a velocity and a bristle state z0. Neither of the last two is
measured, so both are free parameters of the window (started from a local quadratic fit of the
positions and from 0.9 of the sliding value sign(v)·fc/σ0; z0 = (fc/σ0)·ζ with ζ free).
The global parameters are log-parametrised (σ0, fc, fv, J stay positive); the offset is free.

The loss is the mean squared simulated-minus-measured position, each joint's residual in units of
the standard deviation of its reading error (:func:`measurement_noise`: the grid step/√12 of a
quantised log, the white-noise level of a noisy one, or ``noise=``; a weighted least squares, so
a loss near 1 is a fit down to the noise), minimised with optax's L-BFGS (zoom line search).
Before it iterates, the fit compares σ0 about its start (over :data:`SIGMA0_DECADES` about a
bounded guess, :data:`SIGMA0_DECADES_PRESLIDING` about a presliding estimate; batched with
``jax.vmap``) and keeps the best. Stopping criterion: the relative loss
change stays below ``rtol`` (1e-10) for 5 iterations, the gradient's infinity norm falls below
``gtol`` (1e-12), or ``max_iter`` iterations are reached (the result says which). L-BFGS is then
polished by at most ``gn_iter`` Levenberg–Marquardt steps on the residuals (the slow directions,
such as σ0 against the per-window bristle states, converge there in a few steps), which stop when
the sum of squares changes by less than ``rtol`` relatively. A fit that a cap stopped says so
in its warnings, with the setting to raise. A fit that ends above :data:`MISFIT_LOSS` runs its
stages again from up to ``restarts`` of the next σ0 candidates and keeps the lowest final loss.
In closed loop (``loop``), a fit of σ0 without a given start first fits the other parameters with
σ0 held at the model's (the controller's belief), compares the σ0 candidates at those, and
profiles the window states by ``reprofile`` Gauss–Newton steps before the Levenberg–Marquardt
polish.

Output error (``objective="both"``, the default for the joint model, or ``"simulation"``): the
multiple-shooting optimum is refined by Levenberg–Marquardt on the simulation of the whole log
from one initial state (its velocity and bristle state free), which weighs the slow drift that
short windows cannot see. The RMS error of each stage is reported. The Furuta plant is unstable
upright in open loop, so its whole-log simulation diverges; its fits stay on windows, unless the
log was recorded under the controller and ``loop`` closes the simulated loop
(:mod:`identification._loop`).

Uncertainty: Gauss–Newton at the optimum, with J the Jacobian of the residuals with respect to
every free parameter (the per-window ones too, so the global standard errors account for them):
Cov(θ) = s² (JᵀJ)⁻¹, s² = SSR/(N − p), and the cluster-robust sandwich
(JᵀJ)⁻¹ (Σ_b g_b g_bᵀ) (JᵀJ)⁻¹ with g_b = J_bᵀ r_b the score of window b; the larger of the two is
reported (within a window the residuals are correlated — model error, quantisation — and the
plain formula then claims far too much precision). Standard errors of positive parameters are value × std of
their logarithm. A parameter is flagged as practically unidentifiable when its relative standard
error exceeds ``max_rel_std`` (30 %), and σ0 also when the presliding displacement fc/σ0 is below
twice the resolution of the readings (:attr:`MeasurementNoise.resolution`: the encoder cannot see
presliding). For a single simulated trajectory, contiguous blocks of ``window`` seconds are the
clusters of the sandwich.
"""

from __future__ import annotations

import functools
import math
import sys
import time
from collections.abc import Callable, Mapping, Sequence
from dataclasses import dataclass, field, fields, replace
from pathlib import Path
from typing import Any

import jax
import jax.numpy as jnp
import numpy as np
import optax

from idapbc_jax import ParameterError, Rig, sample_count
from idapbc_jax.io import ResultError, json_ready, kind_text, read_json, result_kind, same_values, write_json

from ._logs import Log
from ._loop import ClosedLoop, LoopData
from ._models import ALL_PARAMETERS, MODELS, POSITIVE, FurutaModel, JointModel, Model, joint_model
from ._noise import MeasurementNoise, measurement_noise
from ._start import SIGMA0_DECADES, SIGMA0_DECADES_PRESLIDING, SMOOTHING_S, local_velocity

__all__ = [
    "FitSettings",
    "FitResult",
    "RESULT_KIND",
    "FreeRun",
    "OBJECTIVES",
    "fit",
    "evaluate_free_run",
    "free_run",
    "fit_quality",
    "noise_of",
]

OBJECTIVES = ("windows", "simulation", "both")
"""What a fit minimises: multiple-shooting windows, the whole log's simulation, or the first then the second."""


@dataclass(frozen=True)
class FitSettings:
    """How a fit runs.

    **Fields:** ``window`` [s] of the multiple shooting; ``substeps`` of the integrator per
    sample; ``max_iter`` L-BFGS iterations at most; ``rtol``, ``gtol`` its stopping criteria;
    ``max_rel_std``, the relative standard error above which a parameter is flagged;
    ``gn_iter``, Levenberg–Marquardt steps after L-BFGS at most; ``objective``, one of
    :data:`OBJECTIVES`; ``oe_iter``, Levenberg–Marquardt steps of the output-error stage at most;
    ``multistart``, compare σ0 values about a start estimated from the log before iterating (a
    start from ``values`` or the model's own is kept); ``restarts``, with ``multistart``: when the
    fit ends above :data:`MISFIT_LOSS` (residuals over 3.2 reading errors, a local minimum or
    dynamics the model lacks), run its stages again from up to this many of the next σ0
    candidates, best scored first, and keep the run with the lowest final loss; ``reprofile``,
    damped Gauss–Newton steps on every window's start state alone between L-BFGS and
    Levenberg–Marquardt (``None``: :data:`REPROFILE_CLOSED_LOOP` in closed loop, none otherwise).
    """

    window: float = 0.5
    substeps: int = 4
    max_iter: int = 60
    rtol: float = 1e-10
    gtol: float = 1e-12
    max_rel_std: float = 0.3
    gn_iter: int = 10
    objective: str = "both"
    oe_iter: int = 30
    multistart: bool = True
    restarts: int = 2
    reprofile: int | None = None

    def reprofile_steps(self, closed_loop: bool) -> int:
        """The window-state steps before the polish: ``reprofile``, or by default
        :data:`REPROFILE_CLOSED_LOOP` in closed loop and none in open loop."""
        if self.reprofile is not None:
            return self.reprofile
        return REPROFILE_CLOSED_LOOP if closed_loop else 0

    def __post_init__(self):
        if self.objective not in OBJECTIVES:
            raise ValueError(f"objective must be one of {', '.join(OBJECTIVES)}, got {self.objective!r}")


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
    the run repeatable (the command line's). ``t``, ``q_meas``, ``q_sim``, ``v_sim`` and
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
    objective: str = "windows"
    loop: dict = field(default_factory=lambda: {"loop": "open"})
    source: str = ""
    settings: FitSettings | None = None
    windows: dict | None = None
    validation: dict | None = None
    comparison: dict | None = None
    config: dict | None = None
    provenance: dict | None = None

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
        if self.objective not in OBJECTIVES:
            raise ParameterError(f"FitResult.objective must be one of {', '.join(OBJECTIVES)}, got {self.objective!r}")

    def __eq__(self, other) -> bool:
        return isinstance(other, FitResult) and same_values(self, other)

    __hash__ = None  # type: ignore[assignment]  # holds dicts and arrays

    @property
    def units(self) -> dict[str, str]:
        """The units of result.json's numbers, by model (:attr:`Model.units`)."""
        m = self.model
        known = m.joint != "rotary or prismatic"
        return {
            "position": m.units["position"] if known else "rad (rotary) or m (prismatic), as in the log",
            "rms": m.units["position"] if known else "the log's position units",
            "loss": "squared reading-error standard deviations",
            **{k: m.units[k] for k in m.parameter_names},
        }

    def to_json(self) -> dict[str, Any]:
        """The contents of result.json (plain JSON values; non-finite numbers as None).

        **Returns:** a dict: ``kind`` ("identify"), ``model``, ``friction_model``, ``asymmetric``,
        ``log``, ``params`` ({name: {value, std, identifiable}}), ``fixed``, ``correlation``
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
            "objective": self.objective,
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
                "objective": s.objective,
            },
            "window_s": None if s is None else s.window,
            "windows": self.windows,
            "seconds": self.seconds,
            "history": list(self.history),
        }
        if isinstance(m, FurutaModel):
            out["rig"] = {f.name: float(getattr(m.rig, f.name)) for f in fields(m.rig)}
        for name in ("validation", "comparison", "config", "provenance"):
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
            model = joint_model(doc["friction_model"], bool(doc["asymmetric"]))
        elif doc["model"] == FurutaModel.name:
            if doc["friction_model"] != "dahl" or doc["asymmetric"]:
                raise ValueError("the Furuta model's friction is the symmetric Dahl model")
            rig = doc.get("rig") or (doc.get("config") or {}).get("rig") or {}
            model = FurutaModel(rig=Rig(**{k: float(v) for k, v in rig.items()}))
        else:
            raise ValueError(f"unknown model {doc['model']!r}; known: {', '.join(MODELS)}")
        params = doc["params"]
        names = tuple(params)
        values = {k: _number(params[k]["value"]) for k in names}
        fixed = {k: _number(v) for k, v in doc.get("fixed", {}).items()}
        unknown = [k for k in {**fixed, **values} if k not in model.parameter_names]
        if unknown:
            raise ValueError(f"{', '.join(unknown)} not a parameter of the {model.friction_label} {model.name} model")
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
                objective=str(s.get("objective", doc["objective"])),
                oe_iter=int(s["oe_iter"]),
                multistart=bool(s["multistart"]),
                restarts=int(s["restarts"]),
                reprofile=None if s.get("reprofile") is None else int(s["reprofile"]),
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
            objective=str(doc["objective"]),
            loop=dict(doc.get("loop", {"loop": "open"})),
            source=str(doc.get("log", "")),
            settings=settings,
            windows=doc.get("windows"),
            validation=doc.get("validation"),
            comparison=doc.get("comparison"),
            config=doc.get("config"),
            provenance=doc.get("provenance"),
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


def noise_of(log: Log, noise: float | Sequence[float] | None = None) -> list[MeasurementNoise]:
    """The reading error of each position column of ``log``: measured, or ``noise`` (one value
    for every joint, or one per joint) when given."""
    if noise is None:
        given: list[float | None] = [None] * log.joints
    elif isinstance(noise, int | float):
        given = [float(noise)] * log.joints
    else:
        given = [float(v) for v in noise]
        if len(given) != log.joints:
            raise ValueError(f"{len(given)} noise levels for a log of {log.joints} position column(s)")
    return [measurement_noise(log.q[:, j], g) for j, g in enumerate(given)]


class _Problem:
    """Everything the residual function needs, prepared once: windows of W samples (the whole
    log as one window when ``samples`` says so), each from its own start state."""

    def __init__(
        self,
        log: Log,
        model: Model,
        names,
        start: dict[str, float],
        settings: FitSettings,
        noise: Sequence[MeasurementNoise] | None = None,
        samples: int | None = None,
        loop: ClosedLoop | None = None,
        loop_data: LoopData | None = None,
    ):
        self.log, self.model, self.names, self.settings = log, model, tuple(names), settings
        self._jitted: dict[str, Callable] = {}
        self.nj = model.n_joints
        if log.joints != self.nj:
            raise ValueError(
                f"{log.source}: the {model.name} model needs {self.nj} position column(s), the log has {log.joints}"
            )
        W = samples if samples is not None else max(2, sample_count(settings.window, log.dt))
        nwin = (log.t.size - 1) // W
        if nwin < 1:
            raise ValueError(
                f"{log.source}: the log ({log.t[-1] - log.t[0]:.3g} s) is shorter than one window ({settings.window:g} s)"
            )
        self.W, self.nwin = W, nwin
        starts = np.arange(nwin) * W
        self.starts = starts
        self.q0 = jnp.asarray(log.q[starts])
        self.u = jnp.asarray(np.stack([log.u[s : s + W] for s in starts]))
        self.q_meas = jnp.asarray(np.stack([log.q[s + 1 : s + W + 1] for s in starts]))
        self.loop = None if loop is None else loop.for_log(log)
        if self.loop is not None:  # the controller's state at each window's start, from its replay
            data = loop_data if loop_data is not None else self.loop.prepare(log)
            idx = starts[:, None] + np.arange(W)[None, :]
            # per window and sample: the readings, their velocity, the controller's ẑ, its switch
            self.reference = tuple(
                jnp.asarray(a) for a in (log.q[idx], data.velocity[idx], data.state[idx, 4], data.compensate[idx])
            )
            self.u_scale = float(data.torque_std)
        # each joint's residual in units of its reading error's std (weighted least squares)
        self.noise = list(noise) if noise is not None else noise_of(log)
        std = np.array([n.std for n in self.noise])
        span = np.ptp(log.q, axis=0)
        self.q_scale = jnp.asarray(np.where(std > 0, std, np.maximum(span, 1e-12) * 1e-6))
        half = max(4, int(round(SMOOTHING_S / log.dt)))
        self.v0_est, a0_est = local_velocity(log.q, log.dt, starts, half=half, acceleration=True)
        self.v_scale = float(max(np.abs(self.v0_est).max(), 1e-6))
        self.start = dict(start)
        self.fixed = {k: v for k, v in start.items() if k not in self.names}
        self.scale = {k: (abs(start["fc"]) if k == "offset" else 1.0) for k in ALL_PARAMETERS}
        if self.nj == 1:  # the bristle from the force balance at each start: σ0 z = u − J q̈ − fv q̇ − offset
            f = log.u[starts] - start["inertia"] * a0_est[:, 0] - start["fv"] * self.v0_est[:, 0] - start["offset"]
            self.zeta0 = np.clip(f / start["fc"], -0.99, 0.99)
        else:  # sliding in the direction of the motion
            self.zeta0 = 0.9 * np.sign(self.v0_est[:, 0])

    # θ = [global (n_g)] + [per window: v0/v_scale (nj), ζ (1)]
    def theta0(self) -> jnp.ndarray:
        g = [math.log(self.start[k]) if k in POSITIVE else self.start[k] / self.scale[k] for k in self.names]
        w = np.column_stack([self.v0_est / self.v_scale, self.zeta0]).ravel()
        return jnp.asarray(np.concatenate([np.asarray(g, dtype=float), w]))

    def params(self, theta) -> dict:
        p = {k: jnp.asarray(v) for k, v in self.fixed.items()}
        for i, k in enumerate(self.names):
            p[k] = jnp.exp(theta[i]) if k in POSITIVE else theta[i] * self.scale[k]
        return p

    def split(self, theta):
        ng, nj = len(self.names), self.nj
        w = theta[ng:].reshape(self.nwin, nj + 1)
        return self.params(theta), w[:, :nj] * self.v_scale, w[:, nj]

    def model_at(self, theta) -> Model:
        return self.model.with_parameters(**self.params(theta))

    def states0(self, theta):
        """Start states (nwin, n_state) of the windows."""
        p, v0, zeta = self.split(theta)
        z0 = p["fc"] / p["sigma0"] * zeta
        m = self.model.with_parameters(**p)
        return jax.vmap(m.initial_state)(self.q0, v0, z0)

    def simulate_all(self, theta, unroll: bool = True):
        """(positions (nwin, W, nj), states (nwin, W, n_state), the closed loop's torque
        (nwin, W) or None in open loop) of every window; ``unroll`` as in
        :meth:`~identification.Model.sample_step`."""
        m = self.model_at(theta)
        if self.loop is None:

            def one(x0, u):
                return m.simulate_window(x0, u, self.log.dt, self.settings.substeps, unroll)

            q, xs = jax.vmap(one)(self.states0(theta), self.u)
            return q, xs, None
        loop, sub = self.loop, self.settings.substeps
        plant = loop.plant_system(m.system.rig, m.friction)  # type: ignore[attr-defined]

        def closed(y0, ref, u):
            return loop.simulate_window(plant, m.offset, y0, (*ref, u), sub, unroll)

        return jax.vmap(closed)(self.states0(theta), self.reference, self.u)

    def simulate(self, theta):
        q, xs, _ = self.simulate_all(theta)
        return q, xs

    def residuals(self, theta, unroll: bool = True):
        q_sim, _, u_sim = self.simulate_all(theta, unroll)
        r = (q_sim - self.q_meas) / self.q_scale[None, None, :]
        if u_sim is None:
            return r.ravel()
        # window by window: its positions, then its torque (the Jacobian's blocks are per window)
        ru = (u_sim - self.u) / self.u_scale
        return jnp.concatenate([r.reshape(self.nwin, -1), ru], axis=1).ravel()

    def loss(self, theta):
        r = self.residuals(theta)
        return jnp.mean(r**2)

    def jacobian(self, theta):
        """∂r/∂θ (M, P), dense, from ng + nj + 1 forward-mode products instead of P.

        A window's residuals depend on the global parameters and on its own start state alone, so
        one tangent that moves component j of every window's state at once gives, in each window's
        rows, that window's column j; the block-diagonal part is then laid out densely.
        """
        ng, nw, ns = len(self.names), self.nwin, self.nj + 1
        res = functools.partial(self.residuals, unroll=self.model.tangent_unroll)
        if nw == 1:
            return jax.jacfwd(res)(theta)
        eye = jnp.eye(theta.size, dtype=theta.dtype)
        local = jnp.stack([jnp.zeros_like(theta).at[ng + j :: ns].set(1.0) for j in range(ns)])
        tangents = jnp.concatenate([eye[:ng], local])
        cols = jax.vmap(lambda t: jax.jvp(res, (theta,), (t,))[1])(tangents)  # (ng + ns, M)
        blocks = cols[ng:].reshape(ns, nw, -1)  # (ns, nw, rows per window)
        diag = jnp.einsum("jbm,bc->bmcj", blocks, jnp.eye(nw, dtype=theta.dtype))
        return jnp.concatenate([cols[:ng].T, diag.reshape(-1, nw * ns)], axis=1)

    def jitted(self, name: str) -> Callable:
        """``jax.jit`` of the method ``name``, made once per problem: the fit's stages and its
        summary share one compilation of each (a new ``jax.jit`` of a bound method compiles anew)."""
        if name not in self._jitted:
            self._jitted[name] = jax.jit(getattr(self, name))
        return self._jitted[name]

    def only(self, pick: np.ndarray) -> _Problem:
        """The same problem on the windows ``pick`` (indices) alone."""
        sub = _Problem.__new__(_Problem)
        sub.__dict__.update(self.__dict__)
        sub._jitted = {}
        sub.nwin, sub.starts = pick.size, self.starts[pick]
        sub.q0, sub.u, sub.q_meas = self.q0[pick], self.u[pick], self.q_meas[pick]
        sub.v0_est, sub.zeta0 = self.v0_est[pick], self.zeta0[pick]
        if self.loop is not None:
            sub.reference = tuple(a[pick] for a in self.reference)
        return sub

    def window_info(self) -> dict[str, Any]:
        """The windows, for the report: ``count``, ``samples`` each, ``window_s`` [s], and the
        tail of the log after the last whole window, which no window fits: ``dropped_tail_samples``,
        ``dropped_tail_s`` [s]."""
        tail = int(self.log.t.size - 1 - self.nwin * self.W)
        return {
            "count": int(self.nwin),
            "samples": int(self.W),
            "window_s": self.W * self.log.dt,
            "dropped_tail_samples": tail,
            "dropped_tail_s": tail * self.log.dt,
        }

    @property
    def rows_per_window(self) -> int:
        """Residuals per window: W positions of each joint, and W torques in closed loop."""
        return self.W * (self.nj + (1 if self.loop is not None else 0))

    def clusters(self) -> np.ndarray:
        """Cluster index of each residual for the sandwich: its window, or, for one window, its
        block of ``settings.window`` seconds."""
        if self.nwin > 1:
            return np.repeat(np.arange(self.nwin), self.rows_per_window)
        block = max(2, sample_count(self.settings.window, self.log.dt))
        blocks = np.repeat(np.arange(self.W) // block, self.nj)
        if self.loop is not None:
            blocks = np.concatenate([blocks, np.arange(self.W) // block])
        return blocks


def _default_progress(msg: str) -> None:
    print(msg, file=sys.stderr, flush=True)


def fit(
    log: Log,
    model: Model | None = None,
    fit_names=("sigma0", "fc", "fv"),
    values: dict[str, float] | None = None,
    settings: FitSettings = FitSettings(),
    progress: Callable[[str], None] | None = None,
    noise: float | Sequence[float] | None = None,
    loop: ClosedLoop | None = None,
) -> FitResult:
    """Fit ``fit_names`` of ``model`` (default :class:`JointModel`) to the log (see the module docstring).

    **Arguments:** ``log``; ``model``; ``fit_names``, the parameters to free; ``values``, the
    starting values of the fitted parameters and the fixed values of the others (missing entries
    come from :meth:`Model.start_values`: for the joint, IDIM-LS and the presliding; for the
    Furuta plant, the model's own values, the paper's by default); ``settings``; ``progress``,
    called with each line of progress (default: stderr); ``noise``, the std of the reading error
    (one value, or one per joint) instead of the measured one; ``loop``, the controller a Furuta
    log was recorded under (:class:`~identification.ClosedLoop`): the windows then simulate the
    whole sampled loop and match the logged torque too (closed-loop identification), and the
    whole-log simulation of the output-error stage stays near the measurement.

    **Returns:** a :class:`FitResult`.
    """
    t_start = time.perf_counter()
    progress = _default_progress if progress is None else progress
    model = JointModel() if model is None else model
    names_ok = model.parameter_names
    for k in fit_names:
        if k not in names_ok:
            raise ValueError(
                f"unknown parameter {k!r} to fit for the {model.name} model with {model.friction_label} friction; "
                f"choose from {', '.join(names_ok)}"
            )
    if len(set(fit_names)) != len(fit_names) or not fit_names:
        raise ValueError("name each parameter to fit once, and at least one")
    for k in values or {}:
        if k not in names_ok:
            raise ValueError(f"{k!r} is not a parameter of the {model.friction_label} {model.name} model")
    noises = noise_of(log, noise)
    loop_data = None
    if loop is not None:
        if model.n_joints != 2:
            raise ValueError(f"closed-loop identification is for the Furuta model, not the {model.name} model")
        loop_data = loop.prepare(log)
    start_info = model.start_info(log, noises[0])
    start = {**start_info["values"], **(values or {})}
    if "offset" not in fit_names and "offset" not in (values or {}):
        start["offset"] = 0.0  # an input offset not asked for is none, not the start's estimate
    start_info = {**start_info, "values": dict(start)}
    for k in POSITIVE:
        if k in start and not start[k] > 0:
            raise ValueError(f"{k} must be > 0, got {start[k]}")
    warnings: list[str] = []
    for j, n in enumerate(noises):
        if n.std <= 0:
            warnings.append(
                f"the readings of position column {j + 1} never change by a measurable amount; residuals are "
                "weighted by 1e-6 of the span instead (give --noise)"
            )
    if loop_data is not None and loop_data.mismatch > 0.01:
        warnings.append(
            f"the controller replayed on the readings differs from the logged torque by {100 * loop_data.mismatch:.2g} % "
            "RMS: its settings (--config) may not be quite the rig's"
        )
    objective = settings.objective
    if objective != "windows" and not model.open_loop_stable and loop is None:
        why = f"the {model.name} model is unstable in open loop, so a whole-log simulation diverges"
        if objective == "simulation":  # asked for by name: it cannot be done as asked
            warnings.append(f"{why}: fitted on multiple-shooting windows instead")
        else:
            progress(f"{why}: the output-error stage is left out")
        objective = "windows"
    if objective == "both" and loop is not None:
        # a whole-log simulation of the closed loop is possible (``objective="simulation"``) but
        # not measured as a second stage: the default stays on the windows that were
        progress("closed loop: the output-error stage is left out by default (ask for objective 'simulation')")
        objective = "windows"
    names = tuple(fit_names)
    windows_prob = None
    starts: list = []
    # in closed loop the model's own σ0 is the controller's belief, not a measurement: it is compared
    # with others, and at the plant's other parameters, fitted first with σ0 held (at the controller's
    # fc and fv the comparison prefers the softest bristle: BENCHMARKS.md)
    compare_closed = (
        loop is not None
        and objective in ("windows", "both")
        and settings.multistart
        and "sigma0" in names
        and "sigma0" not in (values or {})
    )
    others = tuple(k for k in names if k != "sigma0")
    if compare_closed and others:
        progress(f"closed loop: {', '.join(others)} first, sigma0 held at {start['sigma0']:.4g}")
        pre = _Problem(log, model, others, start, settings, noises, loop=loop, loop_data=loop_data)
        theta_pre, pre_stop, _ = _windows_stage(pre, pre.theta0(), [], settings, progress)
        start = {**start, **{k: float(v) for k, v in pre.params(theta_pre).items()}}
        start_info = {**start_info, "values": dict(start), "prefit": {"fitted": list(others), "stopped": pre_stop}}
    if objective in ("windows", "both"):
        windows_prob = _Problem(log, model, names, start, settings, noises, loop=loop, loop_data=loop_data)
        tail = windows_prob.window_info()
        if tail["dropped_tail_samples"] and objective == "windows":  # "both": the output error fits the tail
            warnings.append(
                f"the last {tail['dropped_tail_s']:.3g} s of the log ({tail['dropped_tail_samples']} samples) are not "
                f"fitted: they do not fill a whole window of {tail['window_s']:.3g} s ({tail['count']} windows); "
                "choose a window that divides the log (--window, FitSettings.window)"
            )
        # a start the user chose, or the model's own (the Furuta rig's, the paper's), is kept
        # (but not in closed loop, above)
        kept = "sigma0" in (values or {}) or (start_info.get("sigma0_from") == "model" and not compare_closed)
        near = start_info.get("sigma0_from") == "presliding"
        decades = () if kept else SIGMA0_DECADES_PRESLIDING if near else SIGMA0_DECADES
        starts = [windows_prob.theta0()]
        if settings.multistart and "sigma0" in names and decades:
            starts = _sigma0_candidates(windows_prob, starts[0], progress, decades)

    def run_stages(th0) -> dict:
        """One run of the stages (windows from θ0, then output error): {final, prob, theta, history,
        stages, stopped, warnings, windows_std}."""
        history: list[float] = []
        stages: dict[str, dict] = {}
        run_warnings: list[str] = []
        windows_std: dict[str, float] = {}
        stopped = ""
        values_now = start
        if windows_prob is not None:
            prob = windows_prob
            theta, stopped, converged = _windows_stage(prob, th0, history, settings, progress)
            if objective == "both":
                windows_std = _summarise(prob, theta, history, stopped, t_start, []).std
            stages["windows"] = {**_stage_quality(prob, theta), "stopped": stopped, "iterations": len(history)}
            if not converged:
                run_warnings.append(
                    f"the multiple-shooting stage stopped on its iteration cap ({stopped}) before converging; "
                    "raise --max-iter (FitSettings.max_iter, gn_iter)"
                )
            values_now = {**start, **{k: float(v) for k, v in prob.params(theta).items()}}
        if objective in ("simulation", "both"):
            prob = _Problem(
                log, model, names, values_now, settings, noises, samples=log.t.size - 1, loop=loop, loop_data=loop_data
            )
            theta = prob.theta0()
            if (
                objective == "simulation"
                and settings.multistart
                and "sigma0" in names
                and "sigma0" not in (values or {})
            ):
                theta = _sigma0_candidates(prob, theta, progress, SIGMA0_DECADES)[0]
            n_before = len(history)
            theta, steps, converged = _levenberg_marquardt(
                prob, theta, history, settings.oe_iter, settings.rtol, progress, "output error"
            )
            oe_stop = "rtol" if converged else "oe_iter"
            stopped = f"{stopped}+output-error({steps}, {oe_stop})" if stopped else f"output-error({steps}, {oe_stop})"
            stages["simulation"] = {
                **_stage_quality(prob, theta),
                "stopped": oe_stop,
                "iterations": len(history) - n_before,
            }
            if not converged:
                run_warnings.append(
                    f"the output-error stage stopped after {steps} Levenberg-Marquardt steps before converging; "
                    "raise --oe-iter (FitSettings.oe_iter)"
                )
        final = float(prob.jitted("loss")(theta))
        history.append(final)
        progress(f"final loss {final:.6e} (squared reading-error stds)")
        return {
            "final": final,
            "prob": prob,
            "theta": theta,
            "history": history,
            "stages": stages,
            "stopped": stopped,
            "warnings": run_warnings,
            "windows_std": windows_std,
        }

    attempts = starts[: 1 + max(settings.restarts, 0)] if starts else [None]
    best: dict | None = None
    runs: list[dict] = []
    for k, th0 in enumerate(attempts):
        if best is not None:
            progress(
                f"restart {k}/{len(attempts) - 1}: the fit ended at a loss of {best['final']:.4g} (residuals "
                f"{math.sqrt(best['final']):.3g} reading errors); again from sigma0 {_sigma0_of(windows_prob, th0):.4g}"
            )
        run = run_stages(th0)
        if len(attempts) > 1 and windows_prob is not None:
            runs.append({"sigma0_start": _sigma0_of(windows_prob, th0), "loss": run["final"], "kept": False})
        if best is None or run["final"] < best["final"]:
            best = {**run, "index": k}
        if best["final"] <= MISFIT_LOSS:
            break
    assert best is not None
    prob, theta, history, stages, stopped = (
        best["prob"],
        best["theta"],
        best["history"],
        best["stages"],
        best["stopped"],
    )
    warnings.extend(best["warnings"])
    windows_std = best["windows_std"]
    final = best["final"]
    if len(runs) > 1:
        runs[best["index"]]["kept"] = True
        start_info["restarts"] = runs
        stopped = f"{stopped}+restarts({len(runs) - 1})"
        progress(f"kept the run from sigma0 {runs[best['index']]['sigma0_start']:.4g} (loss {final:.4g})")
    if final > MISFIT_LOSS:
        warnings.append(
            f"the residuals are {math.sqrt(final):.3g} times the reading error: the model does not explain this "
            "log to its noise (not converged, a local minimum, or dynamics the model lacks), and the standard "
            "errors, which assume it does, understate the uncertainty"
        )
    # the windows' standard errors account for every window's free state; those of the single
    # simulation can come out smaller than its integration and block-correlation errors: the
    # larger of the two is reported
    res = _summarise(prob, theta, history, stopped, t_start, warnings, floor=windows_std)
    extra: dict[str, Any] = {
        "noise": noises,
        "stages": stages,
        "start": start_info,
        "objective": objective,
        "source": log.source,
        "settings": settings,
        "windows": None if windows_prob is None else windows_prob.window_info(),
    }
    if loop is not None and loop_data is not None:
        _, _, u_sim = prob.jitted("simulate_all")(theta)
        u_err = float(np.sqrt(np.mean((np.asarray(u_sim) - np.asarray(prob.u)) ** 2)))
        extra["loop"] = {**loop.describe(), **loop_data.summary(log), "torque_rms_error": u_err}
    return replace(res, **extra)


def _sigma0_of(prob, theta) -> float:
    return math.exp(float(theta[prob.names.index("sigma0")]))


MISFIT_LOSS = 10.0
"""The final loss (mean squared residual in reading-error stds, 1 for a model that explains the log
to its noise) above which a fit warns: residuals over √10 ≈ 3.2 times the reading error."""

REPROFILE_CLOSED_LOOP = 48
"""Damped Gauss–Newton steps on the window start states between L-BFGS and Levenberg–Marquardt in
a closed-loop fit (:attr:`FitSettings.reprofile`), chosen by measurement (BENCHMARKS.md)."""


def _stage_quality(prob: _Problem, theta) -> dict:
    q_sim, _, _ = prob.jitted("simulate_all")(theta)
    rms, r2 = fit_quality(np.asarray(q_sim), np.asarray(prob.q_meas))
    return {"rms": rms, "r2": r2}


def _profile_states(prob: _Problem, theta, steps: int = 4):
    """θ with every window's start state (velocity, bristle) refined by ``steps`` damped
    Gauss–Newton steps, the global parameters held. The windows are independent, so one
    forward-mode product per state component gives every window's Jacobian at once."""
    ng, nw, ns = len(prob.names), prob.nwin, prob.nj + 1
    g = theta[:ng]

    def res_w(w):
        return prob.residuals(jnp.concatenate([g, w.ravel()]), prob.model.tangent_unroll).reshape(nw, -1)

    eye = jnp.eye(ns)

    def one_step(_, carry):
        w, mu = carry
        cols = [jax.jvp(res_w, (w,), (jnp.zeros_like(w).at[:, j].set(1.0),)) for j in range(ns)]
        r = cols[0][0]
        J = jnp.stack([c[1] for c in cols], axis=-1)  # (nw, M, ns)
        A = jnp.einsum("bmi,bmj->bij", J, J)
        gr = jnp.einsum("bmi,bm->bi", J, r)
        damp = mu[:, None, None] * (A * eye[None, :, :] + 1e-30 * eye[None, :, :])
        delta = -jnp.linalg.solve(A + damp, gr[:, :, None])[:, :, 0]
        delta = jnp.where(jnp.isfinite(delta), delta, jnp.zeros_like(delta))
        r_new = res_w(w + delta)
        old, new = jnp.sum(r**2, axis=1), jnp.sum(r_new**2, axis=1)
        better = jnp.isfinite(new) & (new < old)
        return jnp.where(better[:, None], w + delta, w), jnp.where(better, mu / 3, mu * 4)

    # a loop, not a Python unrolling: the step is compiled once, whatever ``steps`` is
    w, _ = jax.lax.fori_loop(0, steps, one_step, (theta[ng:].reshape(nw, ns), jnp.full((nw,), 1e-3)))
    return jnp.concatenate([g, w.ravel()])


def _sigma0_candidates(prob: _Problem, theta, progress, decades=SIGMA0_DECADES) -> list:
    """θ with σ0 on a grid over ``decades`` about its value (four per decade, at least 5), best
    first: each candidate scored by the loss with the window start states profiled out
    (:func:`_profile_states`), the candidates run as one vmapped call on at most 8 of the windows,
    spread over the log. Candidates whose score is not finite are left out (if all are, the
    first of the grid is returned alone)."""
    i = prob.names.index("sigma0")
    lo, hi = min(decades), max(decades)
    cands = theta[i] + math.log(10.0) * jnp.linspace(lo, hi, max(5, int(round(4 * (hi - lo))) + 1))
    ng, ns = len(prob.names), prob.nj + 1
    pick = np.unique(np.linspace(0, prob.nwin - 1, min(prob.nwin, 8)).round().astype(int))
    sub = prob.only(pick)
    w = theta[ng:].reshape(prob.nwin, ns)

    def score(c):
        th = jnp.concatenate([theta[:ng].at[i].set(c), w[pick].ravel()])
        return sub.loss(_profile_states(sub, th))

    losses = np.asarray(jax.jit(jax.vmap(score))(cands))
    losses = np.where(np.isfinite(losses), losses, np.inf)
    j = int(np.argmin(losses))
    progress(
        f"sigma0 start: best of {cands.size} from {math.exp(float(cands[0])):.3g} to {math.exp(float(cands[-1])):.3g}"
        f" -> {math.exp(float(cands[j])):.4g} (profiled loss on {pick.size} windows {losses[j]:.4g})"
    )
    ranked = [k for k in np.argsort(losses, kind="stable") if np.isfinite(losses[k])] or [j]
    return [theta.at[i].set(cands[k]) for k in ranked]


def _windows_stage(prob: _Problem, theta0, history: list[float], settings: FitSettings, progress):
    """L-BFGS then Levenberg–Marquardt on the windows from θ0 (its window states profiled first);
    (θ, how it stopped, converged). The compiled steps are kept on ``prob``, so that a restart
    from another σ0 compiles nothing again."""
    if "_profile" not in prob._jitted:
        prob._jitted["_profile"] = jax.jit(lambda th: _profile_states(prob, th))
        prob._jitted["_lbfgs_step"] = _lbfgs_step(prob)
    theta = prob._jitted["_profile"](theta0)
    return _windows_run(prob, prob._jitted["_lbfgs_step"], theta, history, settings, progress)


_LBFGS = optax.lbfgs()


def _lbfgs_step(prob: _Problem):
    """One jitted L-BFGS iteration on the windows' loss: (θ, state) -> (θ', state', L(θ), ∇L(θ))."""

    @jax.jit
    def step(theta, state):
        # the loss and its gradient at θ are the ones the line search stored when it accepted θ,
        # so the step holds one copy of the loss's gradient (the line search's), not two
        value, grad = optax.tree_utils.tree_get(state, "value"), optax.tree_utils.tree_get(state, "grad")
        with jax.numpy_dtype_promotion("standard"):  # optax mixes int32 counters and floats
            updates, state = _LBFGS.update(grad, state, theta, value=value, grad=grad, value_fn=prob.loss)
            return optax.apply_updates(theta, updates), state, value, grad

    return step


def _windows_run(prob: _Problem, step, theta, history: list[float], settings: FitSettings, progress):
    """L-BFGS (``step``, from :func:`_lbfgs_step`) then Levenberg–Marquardt on the windows from θ;
    (θ, how it stopped, converged)."""
    with jax.numpy_dtype_promotion("standard"):
        state = _LBFGS.init(theta)
    # at the start, from the residuals and the Jacobian that Gauss-Newton and the summary compile
    # anyway: L = mean(r²), ∇L = 2 Jᵀr / M
    r0, j0 = prob.jitted("residuals")(theta), prob.jitted("jacobian")(theta)
    state = optax.tree_utils.tree_set(state, value=jnp.mean(r0**2), grad=2.0 * (j0.T @ r0) / r0.size)
    # optax's initial line-search info is weakly typed and its updates are not: without this the
    # second iteration traced and compiled the whole step again (about 10 s per fit)
    state = _strong(state)
    stopped = "max_iter" if settings.max_iter > 0 else "no L-BFGS"
    calm = 0
    t_loop = time.perf_counter()
    n0 = len(history)
    for it in range(settings.max_iter):
        if it == 1:  # the first step compiled; time the rest
            t_loop = time.perf_counter()
        theta, state, value, grad = step(theta, state)
        value = float(value)
        if not math.isfinite(value):
            raise FloatingPointError("the fit diverged (non-finite loss); try other starting values (--set)")
        history.append(value)
        gmax = float(jnp.max(jnp.abs(grad)))
        if it % 10 == 0:
            per = (time.perf_counter() - t_loop) / it if it else 0.0
            left = f", at most ~{per * (settings.max_iter - it - 1):.0f} s left" if it else ""
            progress(f"iter {it:4d}/{settings.max_iter}  loss {value:.6e}  |grad| {gmax:.2e}{left}")
        if len(history) - n0 > 1 and abs(history[-2] - value) <= settings.rtol * max(abs(value), 1e-300):
            calm += 1
        else:
            calm = 0
        if calm >= 5:
            stopped = "rtol"
            break
        if gmax < settings.gtol:
            stopped = "gtol"
            break
    if len(history) > n0:
        progress(f"L-BFGS stopped ({stopped}) after {len(history) - n0} iterations, loss {history[-1]:.6e}")
    converged = stopped not in ("max_iter", "no L-BFGS")
    steps = settings.reprofile_steps(prob.loop is not None)
    if settings.gn_iter > 0 and steps > 0:
        # L-BFGS moves the few parameters and the many window states together and leaves the
        # states behind; Levenberg-Marquardt then polishes from states that fit the parameters
        key = f"_reprofile_{steps}"
        if key not in prob._jitted:
            prob._jitted[key] = jax.jit(lambda th: _profile_states(prob, th, steps))
        theta = prob._jitted[key](theta)
        progress(f"window states profiled ({steps} steps): loss {float(prob.jitted('loss')(theta)):.6e}")
    if settings.gn_iter > 0:
        theta, gn_steps, gn_converged = _levenberg_marquardt(
            prob, theta, history, settings.gn_iter, settings.rtol, progress, "gauss-newton"
        )
        if gn_steps:
            stopped = f"{stopped}+gauss-newton({gn_steps})"
        converged = converged or gn_converged
    return theta, stopped, converged


def _strong(tree):
    """The same pytree with no weakly typed leaves (so that a jitted step's input types stay fixed)."""
    return jax.tree.map(lambda x: jnp.asarray(x, dtype=jnp.result_type(x)), tree)


def _levenberg_marquardt(prob: _Problem, theta, history, max_steps: int, rtol: float, progress, label: str):
    """Levenberg–Marquardt steps on the residuals (the same Jacobian as the uncertainty).

    Returns (θ, steps taken, converged): converged when the decrease a full Gauss–Newton step
    predicts, gᵀ(JᵀJ)⁻¹g, is below a tenth of one residual's variance s² = SSR/(N − p) (the
    minimum then lies within about a third of a standard error in every direction, slow valleys
    included), when the sum of squares changed by less than ``rtol`` relatively, or when no step
    could lower it.
    """
    if max_steps <= 0:
        return theta, 0, False
    res_fn = prob.jitted("residuals")
    jac_fn = prob.jitted("jacobian")
    r = np.asarray(res_fn(theta))
    ssr = float(r @ r)
    if not math.isfinite(ssr):
        raise FloatingPointError(f"{label}: the simulation from the start diverges (non-finite residuals)")
    mu = 1e-3
    steps = 0
    converged = False
    for _ in range(max_steps):
        J = np.asarray(jac_fn(theta))
        A = J.T @ J
        g = J.T @ r
        # the decrease a full Gauss-Newton step predicts: gᵀ(JᵀJ)⁻¹g; below a tenth of one
        # residual's variance, the minimum is within a third of a standard error in every direction
        try:
            predicted = float(g @ np.linalg.lstsq(A, g, rcond=1e-14)[0])
        except np.linalg.LinAlgError:
            predicted = math.inf
        if predicted < 0.1 * ssr / max(r.size - theta.size, 1):
            converged = True
            break
        improved = False
        for _ in range(12):
            try:
                delta = np.linalg.solve(A + mu * np.diag(np.diag(A) + 1e-30), -g)
            except np.linalg.LinAlgError:
                mu *= 10
                continue
            cand = theta + jnp.asarray(delta)
            rc = np.asarray(res_fn(cand))
            with np.errstate(over="ignore", invalid="ignore"):  # a step that diverges: rejected below
                sc = float(rc @ rc)
            if np.isfinite(sc) and sc < ssr:
                improved = True
                break
            mu *= 4
        if not improved:
            converged = True
            break
        steps += 1
        change = (ssr - sc) / ssr
        theta, r, ssr, mu = cand, rc, sc, max(mu / 3, 1e-12)
        history.append(ssr / r.size)
        progress(f"{label} {steps}: loss {ssr / r.size:.6e}")
        if change < rtol:
            converged = True
            break
    return theta, steps, converged


def _summarise(
    prob: _Problem, theta, history, stopped, t_start, warnings: list[str], floor: dict[str, float] | None = None
) -> FitResult:
    names = prob.names
    ng = len(names)
    r = np.asarray(prob.jitted("residuals")(theta))
    J = np.asarray(prob.jitted("jacobian")(theta))
    N, p = J.shape
    ssr = float(r @ r)
    s2 = ssr / max(N - p, 1)
    JtJ = J.T @ J
    try:
        a_inv = np.linalg.inv(JtJ)
    except np.linalg.LinAlgError:
        a_inv = np.linalg.pinv(JtJ)
    cov = s2 * a_inv
    # cluster-robust (sandwich) covariance, windows (or blocks) as clusters: the residuals of a
    # window are correlated (model error, quantisation), which the plain s²(JᵀJ)⁻¹ ignores
    ids = prob.clusters()
    nb = int(ids.max()) + 1
    scores = np.zeros((nb, p))
    np.add.at(scores, ids, J * r[:, None])
    cov_s = a_inv @ (scores.T @ scores) @ a_inv * (nb / max(nb - 1, 1))
    var = np.maximum(np.clip(np.diag(cov[:ng, :ng]), 0, None), np.clip(np.diag(cov_s[:ng, :ng]), 0, None))
    sd_s = np.sqrt(np.clip(np.diag(cov_s[:ng, :ng]), 0, None))
    cov_g = (
        cov_s[:ng, :ng]
        / np.where(np.outer(sd_s, sd_s) > 0, np.outer(sd_s, sd_s), 1.0)
        * np.outer(np.sqrt(var), np.sqrt(var))
    )
    sd = np.sqrt(np.clip(np.diag(cov_g), 0, None))
    params = prob.params(theta)
    values = {k: float(params[k]) for k in names}
    std = {}
    for i, k in enumerate(names):
        std[k] = float(values[k] * sd[i]) if k in POSITIVE else float(sd[i] * prob.scale[k])
        std[k] = max(std[k], (floor or {}).get(k, 0.0))
    denom = np.outer(sd, sd)
    corr = np.where(denom > 0, cov_g / np.where(denom > 0, denom, 1.0), 0.0)
    ident = {}
    for k in names:
        if not (math.isfinite(std[k]) and std[k] > 0):
            warnings.append(
                f"{k}: the standard error is {std[k]:.3g}; the residuals do not respond to it as a "
                "well-posed fit would (ill-conditioned or degenerate), so its uncertainty is unknown"
            )
            ident[k] = False
            continue
        rel = abs(std[k] / values[k]) if values[k] != 0 else math.inf
        ok = k == "offset" or rel <= prob.settings.max_rel_std
        if not ok:
            how = (
                f"relative standard error {100 * rel:.0f} %"
                if rel < 1e3
                else f"standard error {rel:.2g} times its value"
            )
            warnings.append(f"{k} is practically unidentifiable from this log: {how}")
        ident[k] = ok
    if "sigma0" in names:
        res = prob.noise[0].resolution
        disp = params["fc"] / params["sigma0"]
        if res > 0 and float(disp) < 2 * res:
            if ident.get("sigma0", True):
                warnings.append(
                    f"sigma0 is not identifiable: the presliding displacement fc/sigma0 = {float(disp):.3g} is below "
                    f"twice the resolution {res:.3g} of the readings (they cannot show presliding)"
                )
            ident["sigma0"] = False
    q_sim, xs, _ = prob.jitted("simulate_all")(theta)
    q_sim = np.asarray(q_sim)
    qm = np.asarray(prob.q_meas)
    rms, r2 = fit_quality(q_sim, qm)
    if not r2 > 0:
        warnings.append(f"R² is {r2:.3g}: the fitted model explains the positions worse than their mean")
    fitted = prob.model_at(theta)
    v_sim, _ = fitted.velocity_and_bristle(xs)
    t = np.stack([prob.log.t[s + 1 : s + prob.W + 1] for s in prob.starts])
    return FitResult(
        model=fitted,
        names=names,
        values=values,
        std=std,
        correlation=corr,
        fixed={k: float(v) for k, v in prob.fixed.items()},
        loss=float(history[-1]),
        rms=rms,
        r2=r2,
        history=tuple(history),
        stopped=stopped,
        warnings=tuple(warnings),
        identifiable=ident,
        t=t,
        q_meas=qm,
        q_sim=q_sim,
        v_sim=np.asarray(v_sim),
        friction=np.asarray(fitted.friction_force(xs)),
        seconds=time.perf_counter() - t_start,
    )


def fit_quality(q_sim: np.ndarray, q_meas: np.ndarray) -> tuple[float, float]:
    """(RMS error, R²) of simulated against measured positions (..., n_joints), R² about the mean."""
    err = float(np.sum((q_sim - q_meas) ** 2))
    sst = float(np.sum((q_meas - q_meas.reshape(-1, q_meas.shape[-1]).mean(axis=0)) ** 2))
    return float(np.sqrt(err / q_sim.size)), 1.0 - err / sst if sst > 0 else float("nan")


def evaluate_free_run(
    result: FitResult, log: Log, settings: FitSettings = FitSettings(), loop: ClosedLoop | None = None
) -> dict:
    """RMS error and R² on another log: windows started from measured states (position, local
    quadratic velocity, sliding bristle state), nothing fitted to it; with ``loop``, windows of
    the closed loop (:class:`~identification.ClosedLoop`)."""
    prob = _Problem(log, result.model, (), result.model.parameters(), settings, loop=loop)
    theta = prob.theta0()
    q_sim, _ = jax.jit(prob.simulate)(theta)
    q_sim = np.asarray(q_sim)
    qm = np.asarray(prob.q_meas)
    rms, r2 = fit_quality(q_sim, qm)
    return {
        "loss": float(np.mean(((q_sim - qm) / np.asarray(prob.q_scale)) ** 2)),
        "rms": rms,
        "r2": r2,
        "windows": prob.nwin,
        "dropped_tail_s": prob.window_info()["dropped_tail_s"],
        "source": log.source,
    }


@dataclass
class FreeRun:
    """The benchmark protocol's free run of a whole log (:func:`free_run`).

    **Fields:** ``rmse`` [log units]; ``fit_percent`` = 100 (1 − ‖e‖/‖y − ȳ‖); ``r2``;
    ``state_samples``, the samples the initial state was fitted on; ``t`` (N,), ``q_meas`` and
    ``q_sim`` (N, n_joints); ``source``.
    """

    rmse: float
    fit_percent: float
    r2: float
    state_samples: int
    t: np.ndarray
    q_meas: np.ndarray
    q_sim: np.ndarray
    source: str

    def as_dict(self) -> dict:
        return {
            "rmse": self.rmse,
            "fit_percent": self.fit_percent,
            "r2": self.r2,
            "state_samples": self.state_samples,
            "samples": int(self.t.size),
            "source": self.source,
        }


def free_run(
    result: FitResult | Model,
    log: Log,
    settings: FitSettings = FitSettings(),
    state_samples: int = 20,
    noise: float | Sequence[float] | None = None,
) -> FreeRun:
    """The benchmark protocol on a log the fit never saw: the initial state (velocity, bristle)
    is fitted on the first ``state_samples`` samples with every parameter fixed, then the whole
    log is simulated open loop from it.

    **Arguments:** ``result`` of :func:`fit` (or a model); ``log``; ``settings`` (substeps);
    ``state_samples`` (the benchmark's 20); ``noise`` as in :func:`fit`.

    **Returns:** a :class:`FreeRun`: RMSE, fit % and R² over all samples after the first.
    """
    model = result.model if isinstance(result, FitResult) else result
    if not model.open_loop_stable:
        raise ValueError(f"the {model.name} model is unstable in open loop: a free run of a whole log diverges")
    if not 2 <= state_samples < log.t.size:
        raise ValueError(f"state_samples must lie in [2, {log.t.size - 1}], got {state_samples}")
    noises = noise_of(log, noise)
    head = log._replace(t=log.t[: state_samples + 1], q=log.q[: state_samples + 1], u=log.u[: state_samples + 1])
    values = {k: float(v) for k, v in model.parameters().items()}
    short = _Problem(head, model, (), values, settings, noises, samples=state_samples)
    theta, _, _ = _levenberg_marquardt(short, short.theta0(), [], 30, 1e-12, lambda m: None, "state")
    whole = _Problem(log, model, (), values, settings, noises, samples=log.t.size - 1)
    p, v0, zeta = short.split(theta)
    theta_whole = jnp.concatenate([v0[0] / whole.v_scale, zeta[:1]])
    q_sim, _ = jax.jit(whole.simulate)(theta_whole)
    q_sim = np.asarray(q_sim)[0]
    q_meas = np.asarray(whole.q_meas)[0]
    rmse, r2 = fit_quality(q_sim, q_meas)
    fit_pct = float(100 * (1 - np.linalg.norm(q_sim - q_meas) / np.linalg.norm(q_meas - q_meas.mean(axis=0))))
    return FreeRun(rmse, fit_pct, r2, state_samples, log.t[1:], q_meas, q_sim, log.source)
