"""What an identification run shows: result.json and its figures (no physics here).

:func:`plot_fit` returns the figures as matplotlib ``Figure`` objects; :func:`write_report` writes
result.json (:meth:`FitResult.to_json`, the one schema) and the PNGs.
"""

from __future__ import annotations

from collections.abc import Sequence
from dataclasses import replace
from pathlib import Path
from typing import TYPE_CHECKING

import numpy as np

from idapbc_jax.io import save_figure
from idapbc_jax.plots import fmt, new_figure, summary_page

from ._compare import ModelComparison, plot_comparison
from ._fit import FitResult, FreeRun, Prediction

if TYPE_CHECKING:  # matplotlib is imported when a figure is drawn, not with the library
    from matplotlib.figure import Figure


__all__ = ["plot_fit", "plot_free_run", "plot_prediction", "write_report", "FIGURES"]

FIGURES = ("positions", "residuals", "friction_hysteresis", "loss_history")
"""The figures of a fit, by file stem (and ``free_run`` when a validation log was freely simulated,
``prediction`` when it was predicted k steps ahead)."""


def _stages_text(res: FitResult) -> str:
    """The optimisers of the stages that ran, in words, for the loss figure's legend."""
    parts = []
    windows = res.stages.get("windows")
    if windows is not None:
        solvers = windows.get("solvers")
        if solvers is not None:  # the solvers that made steps, by name
            parts += [s["solver"] for s in solvers if s.get("steps", 0) > 0]
        else:  # a result of an earlier version: its "stopped" string
            stopped = str(windows.get("stopped", ""))
            if "no L-BFGS" not in stopped:
                parts.append("L-BFGS")
            if "gauss-newton" in stopped:
                parts.append("Levenberg-Marquardt")
    simulation = res.stages.get("simulation")
    if simulation is not None:
        merged = simulation.get("continuation") or []
        what = "output error (Levenberg-Marquardt"
        what += f", windows merged {len(merged)} times to the whole log)" if merged else ")"
        parts.append(what)
    if not parts:
        return "loss"
    return parts[0] if len(parts) == 1 else ", ".join(parts[:-1]) + ", then " + parts[-1]


def _joint_label(j: int, nj: int, unit: str = "rad or m") -> str:
    return f"q{j + 1} [rad]" if nj > 1 else f"q [{unit}]"


def _against_measured(ax):
    """(figure, [positions axes, errors axes]): two stacked panels, or ``ax`` and its twin."""
    if ax is None:
        fig = new_figure(figsize=(10, 5), layout="tight")
        return fig, list(fig.subplots(2, 1, sharex=True))
    return ax.figure, [ax, ax.twinx()]


def _finish(fig, axes, own: bool, nj: int, title: str, error_label: str, unit: str) -> Figure:
    """Labels, legend, title and grid of :func:`_against_measured`'s panels; returns ``fig``."""
    axes[0].set_ylabel(_joint_label(0, nj, unit))
    axes[0].legend(loc="upper right", fontsize=8)
    axes[0].set_title(title, fontsize=9)
    axes[1].set_ylabel(error_label)
    for a in axes:
        a.grid(alpha=0.3)
    if own:
        axes[1].set_xlabel("t [s]")
    return fig


def plot_free_run(run: FreeRun, ax=None, unit: str = "rad or m") -> Figure:
    """The benchmark protocol's free run against the measurement (and its error); returns the figure.

    **Arguments:** ``run`` of :func:`~identification.free_run`; ``ax``, an axes to draw the
    positions on (the errors on a twin axis); ``unit``, a single joint's position unit (a model's
    ``units["position"]``: rad, m; a Furuta log's angles are rad).
    """
    nj = run.q_meas.shape[-1]
    fig, axes = _against_measured(ax)
    for j in range(nj):
        axes[0].plot(run.t, run.q_meas[:, j], lw=0.8, label="measured" if j == 0 else None)
        axes[0].plot(run.t, run.q_sim[:, j], lw=0.8, ls="--", label="free run" if j == 0 else None)
        axes[1].plot(run.t, run.q_sim[:, j] - run.q_meas[:, j], lw=0.6, color="C3")
    title = (
        f"free run of {run.source}, state fitted on the first {run.state_samples} samples: "
        f"RMSE {run.rmse:.4g}, fit {run.fit_percent:.2f} %, R² {run.r2:.5f}"
    )
    return _finish(fig, axes, ax is None, nj, title, "free run - measured", unit)


def plot_prediction(*predictions: Prediction, ax=None, unit: str = "rad or m") -> Figure:
    """The k-step-ahead predictions of a log (:func:`~identification.predict`), each window from
    its measured start, against the measurement, and their errors; returns the figure.

    **Arguments:** one or more predictions of the same log (the fit's, the start values'); ``ax``,
    an axes to draw the positions on (the errors on a twin axis); ``unit``, as in :func:`plot_free_run`.
    """
    first = predictions[0]
    nj = first.q_meas.shape[-1]
    fig, axes = _against_measured(ax)
    nan = np.full((first.t.shape[0], 1), np.nan)  # a break between windows
    t = np.concatenate([first.t, nan], axis=1).ravel()

    def joined(q, j):
        return np.concatenate([q[..., j], nan], axis=1).ravel()

    for j in range(nj):
        axes[0].plot(t, joined(first.q_meas, j), lw=0.8, color="k", label="measured" if j == 0 else None)
    for i, p in enumerate(predictions):
        m = p.metrics()
        for j in range(nj):
            label = f"{p.label}: RMS {m['rms']:.3g}, R² {m['r2']:.4f}" if j == 0 else None
            axes[0].plot(t, joined(p.q_sim, j), lw=0.8, ls="--", color=f"C{i}", label=label)
            axes[1].plot(t, joined(p.q_sim - p.q_meas, j), lw=0.6, color=f"C{i}")
    _window_marks(axes[1], first.t[:, 0] - first.dt)
    title = (
        f"{first.steps}-step-ahead prediction of {Path(first.source).name} ({first.steps * first.dt:.3g} s windows, "
        "each from its measured start)"
    )
    return _finish(fig, axes, ax is None, nj, title, "predicted - measured", unit)


def _window_marks(ax, starts) -> None:
    for i, t0 in enumerate(starts):
        ax.axvline(t0, color="0.75", lw=0.6, zorder=0, label="window start" if i == 0 else None)


def plot_fit(res: FitResult) -> dict[str, Figure]:
    """{stem: Figure} of :data:`FIGURES`: measured against simulated positions, the residuals,
    the friction along the fit against the velocity, and the loss per iteration."""
    assert res.t is not None and res.q_meas is not None and res.q_sim is not None, "a FitResult of fit()"
    assert res.v_sim is not None and res.friction is not None, "a FitResult of fit()"
    t = res.t.ravel()
    nj = res.q_meas.shape[-1]
    units = res.model.units
    whole = "simulation" in res.stages  # the trajectories are the last stage's: the whole log's simulation
    qm = res.q_meas.reshape(-1, nj)
    qs = res.q_sim.reshape(-1, nj)
    figs = {}
    fig = new_figure(figsize=(10, 3 + 2 * nj), layout="tight")
    ax = fig.subplots(nj, 1, sharex=True, squeeze=False)
    for j in range(nj):
        ax[j, 0].plot(t, qm[:, j], lw=0.8, label="measured")
        label = "simulated (output error, the whole log)" if whole else "simulated (multiple shooting)"
        ax[j, 0].plot(t, qs[:, j], lw=0.8, ls="--", label=label)
        ax[j, 0].set_ylabel(_joint_label(j, nj, units["position"]))
        ax[j, 0].grid(alpha=0.3)
    ax[0, 0].legend()
    ax[-1, 0].set_xlabel("t [s]")
    figs["positions"] = fig
    fig = new_figure(figsize=(10, 2 + 2 * nj), layout="tight")
    ax = fig.subplots(nj, 1, sharex=True, squeeze=False)
    for j in range(nj):
        _window_marks(ax[j, 0], res.t[:, 0] - np.diff(res.t[0, :2]))
        ax[j, 0].plot(t, qs[:, j] - qm[:, j], lw=0.6, label="simulated - measured")
        ax[j, 0].set_ylabel(f"residual {_joint_label(j, nj, units['position'])}")
        ax[j, 0].grid(alpha=0.3)
    ax[0, 0].legend(loc="upper right", fontsize=8)
    ax[-1, 0].set_xlabel("t [s]")
    figs["residuals"] = fig
    fig = new_figure(figsize=(6, 4.5), layout="tight")
    ax1 = fig.add_subplot()
    along = "along the fitted whole-log simulation" if whole else "along the fitted windows"
    ax1.plot(res.v_sim.ravel(), res.friction.ravel(), ".", ms=1, alpha=0.5, label=along)
    ax1.set_xlabel(f"velocity [{units['velocity']}]")
    lugre = res.model.stribeck  # σ1's term in the friction
    ax1.set_ylabel(
        ("friction f = sigma0 z + sigma1 dz/dt + fv v" if lugre else "friction f = sigma0 z + fv v")
        + f" [{units['force']}]"
    )
    ax1.legend(loc="upper left", fontsize=8)
    ax1.set_title(f"{res.model.friction_label} friction along the fit (hysteresis at reversals)")
    ax1.grid(alpha=0.3)
    figs["friction_hysteresis"] = fig
    fig = new_figure(figsize=(6, 3.5), layout="tight")
    ax1 = fig.add_subplot()
    ax1.semilogy(res.history, label=_stages_text(res))
    ax1.set_xlabel("iteration")
    ax1.set_ylabel("loss [squared reading-error stds]")
    ax1.legend(fontsize=8)
    ax1.grid(alpha=0.3)
    figs["loss_history"] = fig
    return figs


def write_report(
    res: FitResult,
    out: str | Path,
    run: FreeRun | None = None,
    comparison: ModelComparison | None = None,
    predictions: Sequence[Prediction] | None = None,
) -> list[Path]:
    """Write result.json (:meth:`FitResult.save`: the result with its validation, configuration
    and provenance) and the PNGs of :func:`plot_fit` (and of :func:`plot_free_run` for ``run``,
    of :func:`plot_comparison` for ``comparison``, whose numbers go into result.json too) into
    ``out``.

    **Arguments:** ``res`` of :func:`fit` (with its trajectories); ``out``, a folder; ``run``, the
    free run of the validation log; ``comparison``, of :func:`compare_models`; ``predictions``,
    the validation log's k-step-ahead predictions (:func:`plot_prediction`).

    **Returns:** the paths written.
    """
    out = Path(out)
    if comparison is not None and res.comparison is None:
        res = replace(res, comparison=comparison.as_dict())
    res.save(out / "result.json")
    figures = plot_fit(res)
    if run is not None:
        figures["free_run"] = plot_free_run(run, unit=res.model.units["position"])
    if comparison is not None:
        figures["comparison"] = plot_comparison(comparison)
    if predictions:
        figures["prediction"] = plot_prediction(*predictions, unit=res.model.units["position"])
    paths = [out / "result.json"] + [save_figure(f, out / f"{k}.png") for k, f in figures.items()]
    lines = [f"{k:>8} = {fmt(res.values[k], 6)} ± {fmt(res.std[k], 3)}" for k in res.names]
    lines.append(f"RMS error {res.rms:.4g}, R² {res.r2:.6f}, {len(res.history) - 1} iterations ({res.stopped})")
    lines += [f"{k} stage: RMS error {q['rms']:.4g}, R² {q['r2']:.6f}" for k, q in res.stages.items()]
    if res.training_free_run is not None:
        tr = res.training_free_run
        lines.append(f"free run of the fitted log: RMSE {tr['rmse']:.4g}, fit {tr['fit_percent']:.2f} %")
    lines += [f"reading error {j + 1}: {n.kind}, std {n.std:.3g}" for j, n in enumerate(res.noise)]
    if res.loop.get("loop") == "closed":
        lines.append(
            "closed loop: the controller of the configuration simulated sample by sample; compensation on "
            f"{100 * res.loop['compensation_on_fraction']:.0f} % of the samples, torque RMS error "
            f"{res.loop['torque_rms_error']:.4g} N m"
        )
    else:
        lines.append("open loop: the log's torque drives the model")
    validation = res.validation
    if validation is not None:
        steps = f"{validation['steps']}-step prediction " if "steps" in validation else ""
        line = f"validation on {validation['source']}: {steps}RMS {validation['rms']:.4g}, R² {validation['r2']:.6f}"
        if "start_values" in validation:
            line += f" (start values: RMS {validation['start_values']['rms']:.4g})"
        lines.append(line)
    if run is not None:
        lines.append(f"free run: RMSE {run.rmse:.4g}, fit {run.fit_percent:.2f} %, R² {run.r2:.6f}")
    if comparison is not None:
        lines += comparison.table()
    lines += [f"warning: {w}" for w in res.warnings]
    page = summary_page(
        f"idapbc identify: {res.model.name} model ({res.model.friction_model} friction), {res.source}",
        lines,
        list(figures.values()),
    )
    paths.append(save_figure(page, out / "summary.png"))
    return paths
