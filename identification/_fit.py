"""The fit of the friction (and inertia, offset) through the simulator: its stages, run.

The log is cut into windows of ``window`` seconds (:class:`~identification.WindowedLog`). Each
window is simulated from its own start state: the measured position, a velocity and a bristle
state z0. Neither of the last two is measured, so both are free parameters of the window (started
from a local quadratic fit of the positions and from the force balance or the sliding value;
z0 = (fc/σ0)·ζ with ζ free). The global parameters are log-parametrised (σ0, fc, fv, J stay
positive); the offset is free. The problem's data and its pure, jitted functions are in
:mod:`identification._problem`; they compile once per shape for every stage, restart and fit.

The loss is the mean squared simulated-minus-measured position, each joint's residual in units of
the standard deviation of its reading error (:func:`measurement_noise`: the grid step/√12 of a
quantised log, the white-noise level of a noisy one, or ``noise=``; a weighted least squares, so
a loss near 1 is a fit down to the noise).

The stages (:func:`~identification.plan`, decided before any work): in closed loop a prefit of
the other parameters with σ0 held; the comparison of σ0 candidates about its start (each scored
with the window states profiled, on the cores the process may use); the windows (their states profiled,
L-BFGS (:class:`~identification.JacobianLBFGS` or :class:`~identification.LBFGS`, by the
problem's shape), :class:`~identification.LevenbergMarquardt`); and, for models
stable in open loop, the **output error** on the benchmark protocol's own criterion: the whole log
simulated from the initial state fitted on its first samples, in the global parameters alone
(the Jacobian through the state fit), from the windows' values and from σ0 a decade either side,
which weighs the slow drift that short windows cannot see. (A whole-log fit with the initial state
free is another minimum, whose bristle state leaves its saturation and whose free run is worse:
BENCHMARKS.md, "The EMPS benchmark".) A fit that ends above
:data:`MISFIT_LOSS` runs its stages again from up to ``restarts`` of the next σ0 candidates and
keeps the lowest final loss (two σ0 starts that end in the same minimum say nothing of the next:
BENCHMARKS.md, "Identification on logs it never saw"); before an output-error stage, not from
above :data:`RESTART_CEILING_LOSS`, where the model lacks dynamics the log holds. Each solver returns a :class:`~identification.Solution` whose
``result`` (:class:`~identification.RESULTS`) says how it stopped; a stage that a cap stopped
says so in the warnings, with the setting to raise.

The Furuta plant is unstable upright in open loop, so its whole-log simulation diverges; its fits
stay on windows, unless the log was recorded under the controller and ``loop`` closes the
simulated loop (:mod:`identification._loop`).

Uncertainty (:mod:`identification._uncertainty`): the larger of s²(JᵀJ)⁻¹ and the
cluster-robust sandwich over windows, per parameter, and which one it was; the flags of
practically unidentifiable parameters.
"""

from __future__ import annotations

import math
import re
import sys
import time
from collections.abc import Callable, Sequence
from dataclasses import dataclass, replace
from functools import partial
from typing import Any

import jax.numpy as jnp
import numpy as np

from idapbc_jax import ParameterError

from ._logs import Log, join_logs
from ._loop import ClosedLoop, LoopData
from ._models import JOINT_KINDS, POSITIVE, JointModel, Model, check_start_value
from ._noise import MeasurementNoise
from ._problem import (
    WindowedLog,
    Windows,
    free_run_jacobian,
    free_run_problem,
    free_run_residuals,
    free_run_theta,
    jacobian,
    loss,
    noise_of,
    profile_states,
    residuals,
    residuals_finer,
    simulated,
)
from ._programs import release, side_by_side, threads
from ._result import OBJECTIVES, REPROFILE_CLOSED_LOOP, RESULT_KIND, FitResult, FitSettings, Objective
from ._solvers import LBFGS, RESULTS, JacobianLBFGS, LevenbergMarquardt, Solution, iterate, race
from ._stages import CompareSigma0, MultipleShooting, OutputError, Plan, Prefit, plan
from ._uncertainty import Uncertainty, covariance, identifiability

__all__ = [
    "FitSettings",
    "FitResult",
    "RESULT_KIND",
    "REPROFILE_CLOSED_LOOP",
    "FreeRun",
    "OBJECTIVES",
    "MISFIT_LOSS",
    "fit",
    "evaluate_free_run",
    "free_run",
    "fit_quality",
    "noise_of",
    "SENSES",
    "angle_senses",
    "sense_warnings",
]

MISFIT_LOSS = 10.0
"""The final loss (mean squared residual in reading-error stds, 1 for a model that explains the log
to its noise) above which a fit warns: residuals over √10 ≈ 3.2 times the reading error."""

RESTART_CEILING_LOSS = 1e6
"""With an output-error stage after the windows, the loss (squared reading errors) above which the
windows do not run again from the next σ0 candidates: residuals a thousand times the reading error
are dynamics the model lacks, which no σ0 start cures, and the output error compares σ0 starts
itself. Measured (BENCHMARKS.md, "The EMPS benchmark"): the restarts that reached the noise on
twin logs started from losses of 55 to 13 250; EMPS's windows end at 1.5e9, and its two restarts
(23 s) led the output error to the same minimum as none."""

STALL_FALL = 0.01
"""A capped stage whose loss fell by less than this fraction over its last :data:`STALL_STEPS`
steps says that more steps are unlikely to change it much. Measured (BENCHMARKS.md, "A
voltage-driven rig"): the desktop rig's seven-parameter fit fell 0.3-0.5 % over its last 10
Levenberg-Marquardt steps at caps of 30 and 100, and 100 steps landed no closer than 15 or 30."""

STALL_STEPS = 10
"""The steps over which a capped stage's last fall of the loss is reported."""


def _cap_warning(stage: str, stopped: str, history: Sequence[float], flag: str) -> str:
    """The warning of a stage that stopped on its iteration cap: what stopped, how much its loss
    fell over its last :data:`STALL_STEPS` steps (``history``, one loss per step), and what to do:
    raise the cap named by ``flag``, or, where the fall is below :data:`STALL_FALL`, that raising
    it is unlikely to help."""
    text = f"the {stage} stopped on its iteration cap ({stopped}) before converging"
    k = min(STALL_STEPS, len(history) - 1)
    before, after = (history[-1 - k], history[-1]) if k >= 1 else (math.nan, math.nan)
    if not (math.isfinite(before) and math.isfinite(after) and before > 0):
        return f"{text}; raise {flag}"
    fall = (before - after) / before
    text += f" (its loss fell {100 * fall:.2g} % over its last {k} steps)"
    if fall < STALL_FALL:
        return (
            f"{text}: at that pace raising {flag} is unlikely to change it much; where the residuals stay "
            "above the reading error, other start values (--config, --set) or --restarts show whether a "
            "lower minimum exists"
        )
    return f"{text}; raise {flag}"


def _default_progress(msg: str) -> None:
    print(msg, file=sys.stderr, flush=True)


def _lm(rtol: float) -> LevenbergMarquardt:
    return LevenbergMarquardt(residuals, jacobian, rtol=rtol)


def _lbfgs(settings: FitSettings, args: Windows) -> LBFGS | JacobianLBFGS:
    """The L-BFGS stage's solver: :class:`~identification.JacobianLBFGS` where the problem has no
    more global parameters than free start-state components per window, so that its gradient
    (n_g + n_s forward-mode products, the Jacobian the Levenberg–Marquardt stage compiles anyway)
    costs about a reverse pass; otherwise :class:`~identification.LBFGS`, whose own step program
    (the reverse-mode line search) pays its compilation back on the many-parameter fits (measured:
    BENCHMARKS.md, "Identification timings")."""
    if len(args.names) <= args.state_size:
        return JacobianLBFGS(residuals, jacobian, rtol=settings.rtol, gtol=settings.gtol)
    return LBFGS(loss, residuals, jacobian, rtol=settings.rtol, gtol=settings.gtol)


def _checked(sol: Solution, label: str) -> Solution:
    if sol.result is RESULTS.nonfinite:
        raise FloatingPointError(f"{label}: the fit diverged (non-finite loss); try other starting values (--set)")
    return sol


@dataclass(frozen=True)
class _Context:
    """What every stage of one fit shares."""

    log: Log
    model: Model
    names: tuple[str, ...]
    settings: FitSettings
    noises: list[MeasurementNoise]
    loop: ClosedLoop | None
    loop_data: LoopData | None
    progress: Callable[[str], None]

    def windows(self, start: dict[str, float], samples: int | None = None, held=()) -> WindowedLog:
        return WindowedLog(
            self.log,
            self.model,
            self.names,
            start,
            self.settings,
            self.noises,
            samples=samples,
            loop=self.loop,
            loop_data=self.loop_data,
            held=held,
        )


def _values(prob: WindowedLog, theta, start: dict[str, float]) -> dict[str, float]:
    return {**start, **{k: float(v) for k, v in prob.params(theta).items()}}


def _multiple_shooting(prob: WindowedLog, theta0, stage: MultipleShooting, ctx: _Context, history: list[float]):
    """The windows stage from θ0: (θ, its record for the report, converged)."""
    s, progress = ctx.settings, ctx.progress
    theta = profile_states(theta0, prob.args, steps=stage.profile)
    solvers: list[dict[str, Any]] = []
    converged = False
    stopped = "no L-BFGS"
    if stage.max_iter > 0:
        lbfgs = _lbfgs(s, prob.args)
        sol = _checked(iterate(lbfgs, theta, prob.args, stage.max_iter, progress, "L-BFGS iter", every=10), "L-BFGS")
        history.extend(sol.history)
        progress(f"L-BFGS stopped ({sol.result.value}) after {sol.steps} iterations, loss {sol.loss:.6e}")
        theta, converged = sol.value, sol.result.converged
        stopped = "max_iter" if sol.result is RESULTS.max_steps else sol.result.value
        gradient = "jacobian" if isinstance(lbfgs, JacobianLBFGS) else "reverse mode"
        solvers.append({"solver": "L-BFGS", "gradient": gradient, "result": sol.result.value, "steps": sol.steps})
    if stage.gn_iter > 0:
        if stage.reprofile > 0:
            # L-BFGS moves the few parameters and the many window states together and leaves the
            # states behind; Levenberg-Marquardt then polishes from states that fit the parameters
            theta = profile_states(theta, prob.args, steps=stage.reprofile)
            progress(f"window states profiled ({stage.reprofile} steps): loss {float(loss(theta, prob.args)):.6e}")
        lm = _checked(iterate(_lm(s.rtol), theta, prob.args, stage.gn_iter, progress, "gauss-newton"), "gauss-newton")
        history.extend(lm.history)
        theta = lm.value
        if lm.steps:
            stopped = f"{stopped}+gauss-newton({lm.steps})"
        converged = converged or lm.result.converged
        solvers.append({"solver": "Levenberg-Marquardt", "result": lm.result.value, "steps": lm.steps})
    return theta, {"stopped": stopped, "solvers": solvers}, converged


def _output_error(
    ctx: _Context, start: dict[str, float], stage: OutputError, history: list[float], others: Sequence[dict] = ()
):
    """The protocol's criterion fitted from ``start``, from σ0 moved by ``stage.sigma0_decades``
    and from the values ``others`` (the windows' other runs): (the whole log's problem, its θ, the
    record for the report, converged) of the lowest loss."""
    s, progress = ctx.settings, ctx.progress
    if ctx.log.t.size <= stage.state_samples + 1:
        raise ParameterError(
            f"{ctx.log.source}: the log ({ctx.log.t.size} samples) is too short for an output-error stage that fits "
            f"its initial state on {stage.state_samples} samples"
        )
    starts = [dict(start)] + [dict(o) for o in others]
    for d in stage.sigma0_decades:
        starts.append({**start, "sigma0": start["sigma0"] * 10.0**d})
    problems = []
    for values in starts:
        problem, whole = free_run_problem(
            ctx.log,
            ctx.model,
            ctx.names,
            values,
            s,
            ctx.noises,
            stage.state_samples,
            loop=ctx.loop,
            loop_data=ctx.loop_data,
        )
        problems.append((whole.theta0()[: len(ctx.names)], problem, whole))
    lm = LevenbergMarquardt(free_run_residuals, free_run_jacobian, rtol=s.rtol)
    labels = (
        ["output error"]
        if len(starts) == 1
        else [f"output error, start {k + 1}/{len(starts)}" for k in range(len(starts))]
    )
    # several starts race (successive halving): the worse half stops every RACE_RUNG steps
    sols = race(lm, [(g0, problem) for g0, problem, _ in problems], stage.max_steps, progress=progress, labels=labels)
    runs: list[dict[str, Any]] = []
    for values, (_, problem, whole), sol in zip(starts, problems, sols, strict=True):
        run = {
            "sigma0_start": values["sigma0"],
            "loss": sol.loss,
            "steps": sol.steps,
            "result": sol.result.value,
            "history": sol.history,
            "whole": whole,
            "theta": free_run_theta(sol.value, problem),
            "converged": sol.result.converged,
            "solution": sol,
        }
        runs.append(run)
    # the lowest loss of the starts that ran to their end (a NaN only when every one diverged)
    best = min(
        (r for r in runs if r["solution"].result is not RESULTS.raced),
        key=lambda r: (not math.isfinite(r["loss"]), r["loss"]),
    )
    _checked(best["solution"], "output error")  # every start diverged
    history.extend(best["history"])
    if len(runs) > 1:
        progress(f"output error: kept the run from sigma0 {best['sigma0_start']:.4g} (loss {best['loss']:.6e})")
    record = {
        "stopped": "rtol" if best["converged"] else "oe_iter",
        "result": best["result"],
        "solvers": [{"solver": "Levenberg-Marquardt", "result": best["result"], "steps": best["steps"]}],
        "steps": best["steps"],
        "state_samples": stage.state_samples,
        "starts": [{k: r[k] for k in ("sigma0_start", "loss", "steps", "result")} for r in runs],
        "criterion": f"the whole log simulated from the state fitted on its first {stage.state_samples} samples",
    }
    return best["whole"], best["theta"], record, best["converged"]


def _standard_errors(prob: WindowedLog, theta) -> tuple[dict[str, float], Uncertainty]:
    """Each fitted parameter's standard error [its unit] and the :class:`Uncertainty` behind it."""
    r = np.asarray(residuals(theta, prob.args))
    J = np.asarray(jacobian(theta, prob.args))
    fine = np.asarray(residuals_finer(theta, prob.args))  # the integrator's shift
    unc = covariance(J, r, prob.clusters(), len(prob.names), r_fine=fine)
    params = prob.params(theta)
    scale = prob.scale
    std = {
        k: float(params[k]) * float(unc.std[i]) if k in POSITIVE else float(unc.std[i]) * scale[k]
        for i, k in enumerate(prob.names)
    }
    return std, unc


def fit(
    log: Log | Sequence[Log],
    model: Model | None = None,
    fit_names=("sigma0", "fc", "fv"),
    values: dict[str, float] | None = None,
    settings: FitSettings = FitSettings(),
    progress: Callable[[str], None] | None = None,
    noise: float | Sequence[float] | None = None,
    loop: ClosedLoop | None = None,
) -> FitResult:
    """Fit ``fit_names`` of ``model`` (default :class:`JointModel`) to the log (see the module docstring).

    **Arguments:** ``log``, one log or several experiments on the same rig (a sequence, or a
    :func:`~identification.join_logs` of them: their windows never span two experiments; the fit
    then stays on the windows, since the output-error stage simulates one whole log, and the joint
    model's start estimate is made on the longest experiment); ``model`` (a :class:`JointModel` of kind
    'rotary or prismatic' takes the kind the log's format names, :attr:`Log.joint`); ``fit_names``, the parameters to free; ``values``, the
    starting values of the fitted parameters and the fixed values of the others (missing entries
    come from :meth:`Model.start_values`: for the joint, IDIM-LS and the presliding; for the
    Furuta plant, the model's own values, the paper's by default); ``settings``; ``progress``,
    called with each line of progress (default: stderr); ``noise``, the std of the reading error
    (one value, or one per joint) instead of the measured one; ``loop``, the controller a Furuta
    log was recorded under (:class:`~identification.ClosedLoop`): the windows then simulate the
    whole sampled loop and match the logged torque too (closed-loop identification).

    **Returns:** a :class:`FitResult`.
    """
    t_start = time.perf_counter()
    release()  # the programs of earlier fits of other shapes, when many are held
    progress = _default_progress if progress is None else progress
    model = JointModel() if model is None else model
    names_ok = model.parameter_names
    for k in fit_names:
        if k not in names_ok:
            raise ParameterError(
                f"unknown parameter {k!r} to fit for the {model.name} model with {model.friction_label} friction; "
                f"choose from {', '.join(names_ok)}"
            )
    if len(set(fit_names)) != len(fit_names) or not fit_names:
        raise ParameterError("name each parameter to fit once, and at least one")
    for k in values or {}:
        if k not in names_ok:
            raise ParameterError(f"{k!r} is not a parameter of the {model.friction_label} {model.name} model")
    log = log if isinstance(log, Log) else join_logs(log)
    if isinstance(model, JointModel) and model.kind == JOINT_KINDS[-1] and log.joint is not None:
        model = replace(model, kind=log.joint)  # the units the log's format names (EMPS: m, N)
    several = len(log.segments) > 1
    if several:
        if loop is not None:
            raise ParameterError(
                "closed-loop identification takes one log: the controller is replayed over the whole record"
            )
        if settings.objective is Objective.SIMULATION:
            raise ParameterError(
                f"the output-error objective simulates one whole log; {len(log.segments)} logs are fitted on their "
                "windows (objective 'windows' or 'both')"
            )
        if settings.objective is Objective.BOTH:
            progress(
                f"{len(log.segments)} logs: the fit stays on their windows (the output-error stage simulates one whole log)"
            )
            settings = replace(settings, objective=Objective.WINDOWS)
    noises = noise_of(log, noise)
    loop_data = None
    if loop is not None:
        if model.n_joints != 2:
            raise ParameterError(f"closed-loop identification is for the Furuta model, not the {model.name} model")
        loop_data = loop.prepare(log)
    start_info = model.start_info(_longest(log) if several else log, noises[0])
    start = {**start_info["values"], **(values or {})}
    if "offset" not in fit_names and "offset" not in (values or {}):
        start["offset"] = 0.0  # an input offset not asked for is none, not the start's estimate
    start_info = {**start_info, "values": dict(start)}
    for k, v in start.items():
        check_start_value(k, v)
    warnings: list[str] = []
    if model.n_joints == 2 and loop is None:  # the log's angle senses against the model's, before any fit
        senses = angle_senses(model.with_parameters(**start), log, settings, noises, tuple(fit_names))
        start_info = {**start_info, "angle_senses": senses}
        warnings.extend(sense_warnings(senses))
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
    names = tuple(fit_names)
    the_plan = plan(
        model,
        loop is not None,
        settings,
        names,
        frozenset(values or {}),
        str(start_info.get("sigma0_from", "model")),
    )
    for note in the_plan.notes:
        progress(note)
    warnings.extend(the_plan.warnings)
    ctx = _Context(log, model, names, settings, noises, loop, loop_data, progress)
    result = _run(ctx, the_plan, start, start_info, warnings, t_start)
    return result


@dataclass(frozen=True)
class _Run:
    """One run of a fit's stages: its final loss, problem and θ, the loss history, each stage's
    record, how it stopped, its warnings, and the σ0 it started from (NaN where none)."""

    final: float
    prob: WindowedLog
    theta: Any
    history: tuple[float, ...]
    stages: dict[str, dict]
    stopped: str
    warnings: tuple[str, ...] = ()
    sigma0_start: float = math.nan


def _windows_run(ctx: _Context, prob: WindowedLog, th0, stage: MultipleShooting) -> _Run:
    """The windows stage from θ0."""
    history: list[float] = []
    theta, record, converged = _multiple_shooting(prob, th0, stage, ctx, history)
    warnings: tuple[str, ...] = ()
    if not converged:
        warnings = (
            _cap_warning(
                "multiple-shooting stage", record["stopped"], history, "--max-iter (FitSettings.max_iter, gn_iter)"
            ),
        )
    final = float(loss(theta, prob.args))
    ctx.progress(f"windows: loss {final:.6e} (squared reading-error stds)")
    stages = {"windows": {**_stage_quality(prob, theta), **record, "iterations": len(history)}}
    sigma0 = _sigma0_of(prob, th0) if "sigma0" in prob.names else math.nan
    return _Run(final, prob, theta, (*history, final), stages, record["stopped"], warnings, sigma0)


_ITERATION_LINE = re.compile(r"(L-BFGS iter|gauss-newton) \d+/\d+: ")


def _restarts(
    ctx: _Context, prob: WindowedLog, attempts: Sequence, stage: MultipleShooting, ceiling: float = math.inf
) -> list[_Run]:
    """The windows from each start of ``attempts`` in turn, until one ends at or below
    :data:`MISFIT_LOSS`, or the lowest loss is above ``ceiling`` (:data:`RESTART_CEILING_LOSS`
    where an output-error stage follows): every run made.

    The restarts run side by side, up to :func:`threads` at once (the first's progress live, the
    others' stage lines after it); a restart made after one that reached the misfit level is
    dropped, so the runs are those that one thread makes."""
    runs = [_windows_run(ctx, prob, attempts[0], stage)] if attempts else []
    k = 1
    while k < len(attempts):
        lowest = min(r.final for r in runs)
        if lowest <= MISFIT_LOSS:
            break
        if lowest > ceiling:
            ctx.progress(
                f"no restart: the windows ended at residuals {math.sqrt(lowest):.3g} reading errors, dynamics "
                "the model lacks rather than a sigma0 start; the output error compares sigma0 starts itself"
            )
            break
        batch = list(range(k, min(len(attempts), k + threads())))
        for j in batch:
            ctx.progress(
                f"restart {j}/{len(attempts) - 1}: the windows ended at a loss of {lowest:.4g} (residuals "
                f"{math.sqrt(lowest):.3g} reading errors); again from sigma0 {_sigma0_of(prob, attempts[j]):.4g}"
                + (f" (side by side with restart {batch[0]})" if j != batch[0] else "")
            )
        lines: list[list[str]] = [[] for _ in batch]
        tasks = [
            partial(_windows_run, ctx if n == 0 else replace(ctx, progress=lines[n].append), prob, attempts[j], stage)
            for n, j in enumerate(batch)
        ]
        made = side_by_side(tasks)
        for n, run in enumerate(made):
            if n:
                for line in lines[n]:
                    if not _ITERATION_LINE.match(line):
                        ctx.progress(f"restart {batch[n]}: {line}")
            runs.append(run)
            if run.final <= MISFIT_LOSS:
                if n + 1 < len(made):
                    later = ", ".join(str(j) for j in batch[n + 1 :])
                    ctx.progress(f"restart {later} dropped: restart {batch[n]} reached the noise")
                break
        k = batch[-1] + 1
    return runs


def _after_windows(
    ctx: _Context, best: _Run | None, others: Sequence[_Run], start: dict[str, float], stage: OutputError
) -> _Run:
    """The output-error stage after the windows' ``best`` run (from its values, the ``others``'
    and σ0 moved; from its values alone when the windows reached the noise), or from ``start``
    without windows: the run that ends there."""
    history = [] if best is None else list(best.history[:-1])
    values = start if best is None else _values(best.prob, best.theta, start)
    n_before = len(history)
    if best is not None and best.final <= MISFIT_LOSS:
        # the windows explain the log to its noise: their minimum is the start, alone (σ0 moved a
        # decade can find a minimum of the free run that the windows rule out)
        stage, others = replace(stage, sigma0_decades=()), ()
    prob, theta, record, converged = _output_error(
        ctx, values, stage, history, [_values(r.prob, r.theta, start) for r in others]
    )
    stages = {} if best is None else dict(best.stages)
    stages["simulation"] = {**_stage_quality(prob, theta), **record, "iterations": len(history) - n_before}
    warnings = () if best is None else best.warnings
    if not converged:
        warnings = (
            *warnings,
            _cap_warning(
                "output-error stage",
                f"{record['steps']} Levenberg-Marquardt steps",
                history[n_before:],
                "--oe-iter (FitSettings.oe_iter)",
            ),
        )
    final = float(loss(theta, prob.args))
    oe = f"output-error({record['steps']}, {record['stopped']})"
    stopped = f"{best.stopped}+{oe}" if best is not None else oe
    sigma0 = math.nan if best is None else best.sigma0_start
    return _Run(final, prob, theta, (*history, final), stages, stopped, warnings, sigma0)


def _run(ctx: _Context, the_plan: Plan, start, start_info, warnings: list[str], t_start: float) -> FitResult:
    """Run the stages of ``the_plan`` (with its restarts) and summarise the best run."""
    progress, settings = ctx.progress, ctx.settings
    objective = the_plan.objective
    ms = the_plan.first(MultipleShooting)
    cont = the_plan.first(OutputError)
    compare = the_plan.first(CompareSigma0)
    pre = the_plan.first(Prefit)
    if isinstance(pre, Prefit) and isinstance(ms, MultipleShooting):
        progress(f"closed loop: {', '.join(pre.names)} first, sigma0 held at {start['sigma0']:.4g}")
        # every parameter named, those not in the prefit held: the programs are the windows' own
        pre_prob = ctx.windows(start, held=tuple(k for k in ctx.names if k not in pre.names))
        theta_pre, record, _ = _multiple_shooting(pre_prob, pre_prob.theta0(), ms, ctx, [])
        start = _values(pre_prob, theta_pre, start)
        start_info = {
            **start_info,
            "values": dict(start),
            "prefit": {"fitted": list(pre.names), "stopped": record["stopped"]},
        }
    windows_prob = None
    starts: list = []
    if isinstance(ms, MultipleShooting):
        windows_prob = ctx.windows(start)
        tail = windows_prob.window_info()
        if tail["dropped_tail_samples"] and objective is Objective.WINDOWS:  # with output error the tail is fitted
            warnings.append(
                f"the last {tail['dropped_tail_s']:.3g} s of the log ({tail['dropped_tail_samples']} samples) are not "
                f"fitted: they do not fill a whole window of {tail['window_s']:.3g} s ({tail['count']} windows); "
                + _window_advice(windows_prob)
            )
        starts = [windows_prob.theta0()]
        if isinstance(compare, CompareSigma0):
            starts = _sigma0_candidates(windows_prob, starts[0], progress, compare.decades)

    # the windows' restarts: a σ0 start that ends above the misfit level is run again from the next
    # candidates (the output error after them starts from each, and compares σ0 itself)
    windows: list[_Run] = []
    if windows_prob is not None and isinstance(ms, MultipleShooting):
        # with the output error after them (which compares σ0 starts itself), not far above the noise
        oe_starts = isinstance(cont, OutputError) and bool(cont.sigma0_decades)
        ceiling = RESTART_CEILING_LOSS if oe_starts else math.inf
        attempts = starts[: 1 + max(settings.restarts, 0)]
        windows = _restarts(ctx, windows_prob, attempts, ms, ceiling)
        lowest = min(r.final for r in windows)
        if len(windows) < len(attempts) and lowest > ceiling:
            start_info = {**start_info, "no_restart": {"windows_loss": lowest, "ceiling": ceiling}}
    best = min(windows, key=lambda r: r.final) if windows else None
    runs = (
        [{"sigma0_start": r.sigma0_start, "loss": r.final, "kept": r is best} for r in windows]
        if len(windows) > 1
        else []
    )
    windows_std: dict[str, float] = {}
    if isinstance(cont, OutputError):
        if best is not None:
            windows_std, _ = _standard_errors(best.prob, best.theta)
        best = _after_windows(ctx, best, [r for r in windows if r is not best], start, cont)
    assert best is not None
    progress(f"final loss {best.final:.6e} (squared reading-error stds)")
    prob, theta, history, stages, stopped = best.prob, best.theta, list(best.history), best.stages, best.stopped
    warnings.extend(best.warnings)
    final = best.final
    if runs:
        kept = next(r for r in runs if r["kept"])
        start_info["restarts"] = runs
        stopped = f"{stopped}+restarts({len(runs) - 1})"
        progress(f"kept the run from sigma0 {kept['sigma0_start']:.4g} (windows loss {kept['loss']:.4g})")
    if final > MISFIT_LOSS:
        warnings.append(
            f"the residuals are {math.sqrt(final):.3g} times the reading error: the model does not explain this "
            "log to its noise (not converged, a local minimum, or dynamics the model lacks); each standard error "
            "is the larger of the residual-variance-scaled and the windows' sandwich estimate (uncertainty.method "
            "in result.json), which may still understate the uncertainty of a biased fit"
        )
    # the windows' standard errors account for every window's free state; those of the single
    # simulation can come out smaller than its integration and block-correlation errors: the
    # larger of the two is reported
    res = _summarise(ctx, prob, theta, history, stopped, t_start, warnings, floor=windows_std)
    extra: dict[str, Any] = {
        "noise": ctx.noises,
        "stages": stages,
        "start": start_info,
        "objective": objective,
        "source": ctx.log.source,
        "settings": settings,
        "windows": None if windows_prob is None else windows_prob.window_info(),
    }
    if ctx.loop is not None and ctx.loop_data is not None:
        _, _, u_sim = simulated(theta, prob.args)
        u_err = float(np.sqrt(np.mean((np.asarray(u_sim) - np.asarray(prob.u)) ** 2)))
        extra["loop"] = {**ctx.loop.describe(), **ctx.loop_data.summary(ctx.log), "torque_rms_error": u_err}
    res = replace(res, **extra)
    one_log = len(ctx.log.segments) == 1
    if ctx.model.open_loop_stable and ctx.loop is None and one_log and ctx.log.t.size > settings.state_samples + 1:
        run_train = free_run(res, ctx.log, settings, settings.state_samples, noise=[n.std for n in ctx.noises])
        progress(f"free run of the fitted log (the benchmark protocol): RMSE {run_train.rmse:.4g}")
        res = replace(res, training_free_run=run_train.as_dict())
    return res


SENSES = {"as logged": (1.0, 1.0), "q1 flipped": (-1.0, 1.0), "q2 flipped": (1.0, -1.0), "both flipped": (-1.0, -1.0)}
"""The sign of each angle column in each variant :func:`angle_senses` predicts."""

SENSE_MARGIN = 2.0
"""A flip is reported when it predicts the log this many times better (in squared error) than the
log as logged."""


def angle_senses(
    model: Model, log: Log, settings: FitSettings = FitSettings(), noise=None, names: Sequence[str] = ()
) -> dict[str, float]:
    """How well ``model`` (the values a fit starts from) predicts a two-joint log, windows of
    ``settings.window`` each from its measured start, as logged and with each angle's sign flipped.

    **Arguments:** ``model`` a two-joint model (:class:`~identification.FurutaModel`); ``log``;
    ``settings``; ``noise`` the reading errors (:func:`~identification.noise_of`'s, measured if None);
    ``names`` the parameters a fit will free (the windows' structure: a fit's check then runs the
    simulation program its own windows compile, not one of its own).
    **Returns:** {variant of :data:`SENSES`: the mean squared error in reading-error stds}. The
    Furuta pendulum is symmetric under (q1, q2, u) → (−q1, −q2, −u), so "both flipped" is also
    the input's sign flipped. A rig whose encoder counts the other way round is predicted far
    better with that angle flipped (:func:`sense_warnings`).
    """
    if log.joints != 2:
        raise ParameterError(f"angle senses are checked on logs of two angles, not {log.joints}")
    given = list(noise) if isinstance(noise, list | tuple) else []
    noises = given if given and all(isinstance(n, MeasurementNoise) for n in given) else noise_of(log, noise)
    out = {}
    for name, signs in SENSES.items():
        flipped = log._replace(q=log.q * np.asarray(signs)[None, :])
        prob = WindowedLog(flipped, model, tuple(names), model.parameters(), settings, noises)
        q_sim, _ = prob.simulate(prob.theta0())
        r = (np.asarray(q_sim) - np.asarray(prob.q_meas)) / np.asarray(prob.q_scale)[None, None, :]
        loss = float(np.mean(r**2))
        out[name] = loss if math.isfinite(loss) else math.inf
    return out


def sense_warnings(senses: dict[str, float]) -> list[str]:
    """A warning when a flipped variant of :func:`angle_senses` predicts the log
    :data:`SENSE_MARGIN` times better than the log as logged, naming what to flip."""
    best = min(senses, key=lambda k: senses[k])
    logged = senses["as logged"]
    if best == "as logged" or not senses[best] * SENSE_MARGIN < logged:
        return []
    what = {
        "q1 flipped": "the arm angle q1 runs opposite to the model's (the torque turns it the other way)",
        "q2 flipped": "the pendulum angle q2 runs opposite to the model's",
        "both flipped": "both angles run opposite to the model's, or the input u has the opposite sign",
    }[best]
    fix = {
        "q1 flipped": "flip it with --columns q1=NAME*-1",
        "q2 flipped": "flip it with --columns q2=NAME*-1",
        "both flipped": "flip u with --columns u=NAME*-1 (or both angles)",
    }[best]
    ratio = logged / senses[best] if senses[best] > 0 else math.inf
    return [
        f"{what}: the start values predict the log {ratio:.3g} times better (squared error) with {best.split()[0]} "
        f"flipped; {fix} (start.angle_senses in result.json)"
    ]


def _longest(log: Log) -> Log:
    """The longest experiment of a joined log, as a log of its own."""
    a, b = max(log.segments, key=lambda ab: ab[1] - ab[0])
    source = log.sources[log.segments.index((a, b))]
    return Log(t=log.t[a:b], q=log.q[a:b], u=log.u[a:b], dt=log.dt, source=source, joint=log.joint)


def _window_advice(prob: WindowedLog) -> str:
    """What to set so that the windows leave less of the log out (the end of the tail warning)."""
    fits = prob.window_that_fits()
    if fits is None:
        return "choose a window that divides the log (--window, FitSettings.window)"
    samples, left = fits
    return (
        f"a window of {samples * prob.log.dt:.6g} s ({samples} samples) leaves {left} sample{'s' * (left != 1)} out "
        "(--window, FitSettings.window)"
    )


def _sigma0_of(prob, theta) -> float:
    return math.exp(float(theta[prob.names.index("sigma0")]))


def _stage_quality(prob: WindowedLog, theta) -> dict:
    q_sim, _, _ = simulated(theta, prob.args)
    rms, r2 = fit_quality(np.asarray(q_sim), np.asarray(prob.q_meas))
    return {"rms": rms, "r2": r2}


def _sigma0_candidates(prob: WindowedLog, theta, progress, decades) -> list:
    """θ with σ0 on a grid over ``decades`` about its value (four per decade, at least 5), best
    first: each candidate scored by the loss with the window start states profiled out (4 steps of
    :class:`~identification.WindowStates`) on every window, with the problem's own compiled
    programs (a vmapped program of its own cost more to compile than the candidates take to run:
    BENCHMARKS.md, "Identification timings"), the candidates split over :func:`threads`.
    Candidates whose score is not finite are left out (if all are, the first of the grid is
    returned alone)."""
    i = prob.names.index("sigma0")
    lo, hi = min(decades), max(decades)
    cands = [
        theta.at[i].set(c)
        for c in theta[i] + math.log(10.0) * jnp.linspace(lo, hi, max(5, int(round(4 * (hi - lo))) + 1))
    ]

    def scores(chunk) -> list[float]:
        return [float(loss(profile_states(th, prob.args), prob.args)) for th in chunk]

    first = scores(cands[:1])  # compiles what the others share, on this thread alone
    rest = cands[1:]
    n = max(1, min(threads(), len(rest)))
    chunks = [rest[k * len(rest) // n : (k + 1) * len(rest) // n] for k in range(n)]
    losses = np.asarray(first + [v for part in side_by_side([partial(scores, c) for c in chunks], n) for v in part])
    losses = np.where(np.isfinite(losses), losses, np.inf)
    j = int(np.argmin(losses))
    progress(
        f"sigma0 start: best of {len(cands)} from {_sigma0_of(prob, cands[0]):.3g} to {_sigma0_of(prob, cands[-1]):.3g}"
        f" -> {_sigma0_of(prob, cands[j]):.4g} (profiled loss on {prob.nwin} windows {losses[j]:.4g})"
    )
    ranked = [k for k in np.argsort(losses, kind="stable") if np.isfinite(losses[k])] or [j]
    return [cands[k] for k in ranked]


def _summarise(
    ctx: _Context,
    prob: WindowedLog,
    theta,
    history,
    stopped,
    t_start,
    warnings: list[str],
    floor: dict[str, float] | None = None,
) -> FitResult:
    names = prob.names
    std, unc = _standard_errors(prob, theta)
    params = prob.params(theta)
    values = {k: float(params[k]) for k in names}
    std = {k: max(v, (floor or {}).get(k, 0.0)) for k, v in std.items()}
    ident, flags = identifiability(
        names,
        values,
        std,
        ctx.settings.max_rel_std,
        resolution=prob.noise[0].resolution,
        presliding=float(params["fc"] / params["sigma0"]),
    )
    warnings.extend(flags)
    if "b2" in names and values["b2"] < 0:
        warnings.append(
            f"b2 came out below 0 ({values['b2']:.3g} ± {std['b2']:.3g} N m s/rad): the log shows no measurable "
            "damping of the pendulum; take b2 = 0"
        )
    q_sim, xs, _ = simulated(theta, prob.args)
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
        correlation=unc.correlation,
        fixed={k: float(fitted.parameters()[k]) for k in prob.fixed},  # as the model holds them (its dtype)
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
        uncertainty=unc.as_dict(names),
    )


def fit_quality(q_sim: np.ndarray, q_meas: np.ndarray) -> tuple[float, float]:
    """(RMS error, R²) of simulated against measured positions (..., n_joints), R² about the mean."""
    err = float(np.sum((q_sim - q_meas) ** 2))
    sst = float(np.sum((q_meas - q_meas.reshape(-1, q_meas.shape[-1]).mean(axis=0)) ** 2))
    return float(np.sqrt(err / q_sim.size)), 1.0 - err / sst if sst > 0 else float("nan")


@dataclass
class Prediction:
    """The k-step-ahead prediction of a log by one model (:func:`predict`): windows of ``steps``
    samples, each simulated from its measured start with nothing fitted to the log.

    **Fields:** ``t`` (nwin, k) [s], the predicted samples' times; ``q_meas`` and ``q_sim``
    (nwin, k, n_joints) [log units]; ``q_scale`` (n_joints,), each joint's reading-error std;
    ``steps`` = k; ``dropped_tail_s``, the log's tail that fills no window; ``source``;
    ``label``, what predicted it ("fit", "start values", ...).
    """

    t: np.ndarray
    q_meas: np.ndarray
    q_sim: np.ndarray
    q_scale: np.ndarray
    steps: int
    dt: float
    dropped_tail_s: float
    source: str
    label: str = "fit"

    def metrics(self) -> dict:
        """``{"loss", "rms", "r2", "windows", "horizon_s", "steps", "dropped_tail_s", "source"}``:
        the mean squared error in units of the reading error, the RMS error [log units] and R²
        of the positions over every window."""
        rms, r2 = fit_quality(self.q_sim, self.q_meas)
        return {
            "loss": float(np.mean(((self.q_sim - self.q_meas) / self.q_scale) ** 2)),
            "rms": rms,
            "r2": r2,
            "windows": int(self.q_sim.shape[0]),
            "horizon_s": self.steps * self.dt,
            "steps": self.steps,
            "dropped_tail_s": self.dropped_tail_s,
            "source": self.source,
        }


def predict(
    result: FitResult | Model,
    log: Log | Sequence[Log],
    settings: FitSettings = FitSettings(),
    loop: ClosedLoop | None = None,
    horizon: float | None = None,
    label: str = "fit",
) -> Prediction:
    """The k-step-ahead prediction of another log: windows of ``horizon`` seconds (default
    ``settings.window``), each simulated from its measured start (the reading, a velocity from a
    local quadratic through the readings ±``SMOOTHING_S`` around it, the bristle state of the
    force balance or of sliding), nothing fitted to the log; with ``loop``, windows of the closed
    loop (:class:`~identification.ClosedLoop`). ``result`` is a fit's result or a model (the
    values a fit started from, to compare). Several logs (a sequence, or joined) are predicted
    together, no window spanning two of them."""
    model = result.model if isinstance(result, FitResult) else result
    log = log if isinstance(log, Log) else join_logs(log)
    if horizon is not None:
        settings = replace(settings, window=float(horizon))
    prob = WindowedLog(log, model, (), model.parameters(), settings, loop=loop)
    q_sim, _ = prob.simulate(prob.theta0())
    dt = float(log.dt)
    t = np.asarray(log.t)[np.asarray(prob.starts)[:, None] + 1 + np.arange(prob.W)[None, :]]
    return Prediction(
        t=t,
        q_meas=np.asarray(prob.q_meas),
        q_sim=np.asarray(q_sim),
        q_scale=np.asarray(prob.q_scale),
        steps=int(prob.W),
        dt=dt,
        dropped_tail_s=float(prob.window_info()["dropped_tail_s"]),
        source=log.source,
        label=label,
    )


def evaluate_free_run(
    result: FitResult | Model,
    log: Log,
    settings: FitSettings = FitSettings(),
    loop: ClosedLoop | None = None,
    horizon: float | None = None,
) -> dict:
    """:meth:`Prediction.metrics` of :func:`predict`: the k-step-ahead prediction of another log,
    in numbers."""
    return predict(result, log, settings, loop, horizon).metrics()


def prediction_horizon(model: Model, settings: FitSettings = FitSettings()) -> float:
    """The default horizon [s] of :func:`evaluate_free_run` on a validation log: two periods of
    the pendulum's small swings (2π √(a2/a4) each) for the Furuta model, where a free run of a
    swinging pendulum diverges for any model; the fit's window for the joint model."""
    rig = getattr(model, "rig", None)
    if rig is None:
        return float(settings.window)
    return 2.0 * 2.0 * math.pi * math.sqrt(float(rig.a2) / float(rig.a4))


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
    """The benchmark protocol on a log: the initial state (velocity, bristle) is fitted on the
    first ``state_samples`` samples with every parameter fixed, then the whole log is simulated
    open loop from it.

    **Arguments:** ``result`` of :func:`fit` (or a model); ``log``; ``settings`` (substeps);
    ``state_samples`` (the benchmark's 20); ``noise`` as in :func:`fit`.

    **Returns:** a :class:`FreeRun`: RMSE, fit % and R² over all samples after the first.
    """
    model = result.model if isinstance(result, FitResult) else result
    if not model.open_loop_stable:
        raise ParameterError(f"the {model.name} model is unstable in open loop: a free run of a whole log diverges")
    if len(log.segments) > 1:
        raise ParameterError(f"a free run simulates one log from its first samples, not {len(log.segments)} joined")
    if not 2 <= state_samples < log.t.size:
        raise ParameterError(f"state_samples must lie in [2, {log.t.size - 1}], got {state_samples}")
    noises = noise_of(log, noise)
    head = log._replace(t=log.t[: state_samples + 1], q=log.q[: state_samples + 1], u=log.u[: state_samples + 1])
    values = {k: float(v) for k, v in model.parameters().items()}
    short = WindowedLog(head, model, (), values, settings, noises, samples=state_samples)
    theta = iterate(_lm(1e-12), short.theta0(), short.args, 30).value
    whole = WindowedLog(log, model, (), values, settings, noises, samples=log.t.size - 1)
    _, v0, zeta = short.split(theta)
    theta_whole = jnp.concatenate([v0[0] / whole.v_scale, zeta[:1]])
    q_sim, _ = whole.simulate(theta_whole)
    q_sim = np.asarray(q_sim)[0]
    q_meas = np.asarray(whole.q_meas)[0]
    rmse, r2 = fit_quality(q_sim, q_meas)
    fit_pct = float(100 * (1 - np.linalg.norm(q_sim - q_meas) / np.linalg.norm(q_meas - q_meas.mean(axis=0))))
    return FreeRun(rmse, fit_pct, r2, state_samples, log.t[1:], q_meas, q_sim, log.source)
