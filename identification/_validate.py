"""Validation of a fit on another log: what ``idapbc identify --validate`` records, from Python.

:func:`validate` predicts the validation log k steps ahead with the fitted values and with the
values the fit started from, says when the fit predicts no better, and, for an open-loop-stable
model on one log, adds the benchmark protocol's free run. The command line calls it, so
``result.json``'s ``validation`` is what a Python user gets.
"""

from __future__ import annotations

from collections.abc import Sequence
from dataclasses import dataclass, replace

from ._fit import FreeRun, Prediction, free_run, predict, prediction_horizon
from ._logs import Log
from ._loop import ClosedLoop
from ._models import Model
from ._result import FitResult, FitSettings


@dataclass(frozen=True)
class Validation:
    """The outcome of :func:`validate`.

    **Fields:** ``result``, the fit's result with ``validation`` filled in (and a warning where the
    fit predicts no better than its start); ``prediction`` and ``start_prediction``, the
    :class:`~identification.Prediction` of the log by the fitted and by the start values (for
    :func:`~identification.plot_prediction`); ``free_run``, the protocol's
    :class:`~identification.FreeRun` of the log, or None (a model unstable in open loop, or
    several logs).
    """

    result: FitResult
    prediction: Prediction
    start_prediction: Prediction
    free_run: FreeRun | None


def validate(
    result: FitResult,
    start: Model,
    log: Log,
    settings: FitSettings = FitSettings(),
    loop: ClosedLoop | None = None,
    horizon: float | None = None,
    noise: float | Sequence[float] | None = None,
) -> Validation:
    """Judge a fit on a log it was not fitted to.

    **Arguments:**
    - ``result``: of :func:`~identification.fit`;
    - ``start``: the model with the values the fit started from (the configuration's, or the
      datasheet's), which the fit must predict better than;
    - ``log``: the validation log (several joined by :func:`~identification.join_logs`, no window
      spanning two);
    - ``settings``: the fit's (sub-steps);
    - ``loop``: the closed loop, for a log recorded under the controller;
    - ``horizon`` [s]: of the k-step prediction (default :func:`~identification.prediction_horizon`,
      two pendulum periods for the Furuta model, the fit's window for a joint), at most the
      shortest log;
    - ``noise``: the reading error, as in :func:`~identification.fit` (for the free run's state).

    **Returns:** a :class:`Validation`; its ``result.validation`` holds
    :meth:`~identification.Prediction.metrics` of the fitted values, ``start_values`` (loss, RMS
    and R² of the start's prediction), ``improves_on_start``, and ``free_run``
    (:meth:`~identification.FreeRun.as_dict`) where there is one.
    """
    duration = min(float(log.t[b - 1] - log.t[a]) for a, b in log.segments)  # the shortest log's
    h = min(horizon or prediction_horizon(start, settings), duration)
    fitted = predict(result, log, settings, loop=loop, horizon=h)
    before = predict(start, log, settings, loop=loop, horizon=h, label="start values")
    validation, b = fitted.metrics(), before.metrics()
    validation["start_values"] = {k: b[k] for k in ("loss", "rms", "r2")}
    validation["improves_on_start"] = bool(validation["rms"] < b["rms"])
    warnings = result.warnings
    if not validation["improves_on_start"]:
        warnings = (
            *warnings,
            f"on {log.source} the fitted values predict {validation['steps']} samples ahead no better than the "
            f"values the fit started from (RMS {validation['rms']:.3g} against {b['rms']:.3g}): the fit explains "
            "its own log only; check the logs' units and angle senses (--columns), or fit fewer parameters (--fit)",
        )
    run = None
    if result.model.open_loop_stable and len(log.segments) == 1:
        run = free_run(result, log, settings, noise=noise)
        validation["free_run"] = run.as_dict()
    return Validation(replace(result, validation=validation, warnings=warnings), fitted, before, run)
