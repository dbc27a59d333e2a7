"""Friction models compared on the same logs: information criteria of the fit and of the free
run of a validation log.

For residuals e (N,) of a model with k free parameters, under Gaussian errors of unknown
variance (Akaike 1974; Schwarz 1978)::

    AIC = N ln(SSR/N) + 2k,        BIC = N ln(SSR/N) + k ln N,        SSR = Σ e²

Lower is better; a difference of more than about 10 is strong evidence (Burnham and Anderson,
*Model selection and multimodel inference*, 2002, §2.6). On the fit, k counts the global
parameters and every free start state (per window for multiple shooting); on the free run, the
global parameters and the start state fitted on the first samples. The free run of a log the
fit never saw is the comparison that counts: on the training log, a model with more
parameters fits at least as well by construction.
"""

from __future__ import annotations

import math
from dataclasses import dataclass
from typing import TYPE_CHECKING

import numpy as np

from ._fit import FitResult, FreeRun

if TYPE_CHECKING:
    from matplotlib.figure import Figure

__all__ = ["information_criteria", "ModelComparison", "compare_models", "plot_comparison"]


def information_criteria(residuals: np.ndarray, k: int) -> dict[str, float]:
    """{"n", "k", "ssr", "aic", "bic"} of residuals (any shape) of a model with k free parameters."""
    e = np.asarray(residuals, dtype=float).ravel()
    n = e.size
    ssr = float(e @ e)
    if n == 0 or not ssr > 0 or not math.isfinite(ssr):
        return {"n": n, "k": k, "ssr": ssr, "aic": math.nan, "bic": math.nan}
    base = n * math.log(ssr / n)
    return {"n": n, "k": k, "ssr": ssr, "aic": base + 2 * k, "bic": base + k * math.log(n)}


def _label(res: FitResult) -> str:
    m = res.model
    return m.friction_model + ("-asymmetric" if m.asymmetric_coulomb else "")


@dataclass
class ModelComparison:
    """Several fits of one log compared (:func:`compare_models`).

    **Fields:** ``labels`` (one per model: 'dahl', 'lugre', with '-asymmetric');
    ``training`` and ``validation``: per label, :func:`information_criteria` (and the free run's
    RMSE, fit % and R² for validation; None without a validation run); ``best``: the label with
    the lowest BIC of the free run, or of the fit when there is no free run; ``basis`` says which.
    """

    labels: list[str]
    training: dict[str, dict]
    validation: dict[str, dict] | None
    best: str
    basis: str
    runs: dict[str, FreeRun] | None = None

    def as_dict(self) -> dict:
        return {
            "labels": self.labels,
            "training": self.training,
            "validation": self.validation,
            "best": self.best,
            "basis": self.basis,
            "criteria": "AIC = N ln(SSR/N) + 2k, BIC = N ln(SSR/N) + k ln N; lower is better",
        }

    def table(self) -> list[str]:
        """Lines of a plain-text table."""
        lines = [
            f"{'model':>18} {'k':>5} {'fit BIC':>14}"
            + ("  free-run RMSE   fit %   free-run BIC" if self.validation else "")
        ]
        for lab in self.labels:
            tr = self.training[lab]
            row = f"{lab:>18} {tr['k']:>5d} {tr['bic']:>14.6g}"
            if self.validation:
                v = self.validation[lab]
                row += f"  {v['rmse']:>13.4g} {v['fit_percent']:>7.2f} {v['bic']:>14.6g}"
            lines.append(row)
        lines.append(f"best by {self.basis}: {self.best}")
        return lines


def compare_models(results: list[FitResult], runs: list[FreeRun] | None = None) -> ModelComparison:
    """Information criteria of fits of the same log, and of their free runs of a validation log.

    **Arguments:** ``results`` of :func:`fit`, one per model; ``runs``, their :func:`free_run` of
    one validation log, in the same order (or None).

    **Returns:** a :class:`ModelComparison`.
    """
    labels = [_label(r) for r in results]
    if len(set(labels)) != len(labels):
        raise ValueError(f"compare each model once, got {labels}")
    training: dict[str, dict] = {}
    for lab, r in zip(labels, results):
        assert r.q_sim is not None and r.q_meas is not None, "a FitResult of fit()"
        n_states = r.q_sim.shape[0] * (r.q_sim.shape[-1] + 1)
        training[lab] = {**information_criteria(r.q_sim - r.q_meas, len(r.names) + n_states), "rms": r.rms}
    validation: dict[str, dict] | None = None
    if runs is not None:
        if len(runs) != len(results):
            raise ValueError(f"{len(runs)} free runs for {len(results)} fits")
        checked: dict[str, dict] = {}
        for lab, r, run in zip(labels, results, runs):
            k = len(r.names) + run.q_meas.shape[-1] + 1
            checked[lab] = {
                **information_criteria(run.q_sim - run.q_meas, k),
                "rmse": run.rmse,
                "fit_percent": run.fit_percent,
                "r2": run.r2,
                "source": run.source,
            }
        validation = checked
    scores = validation if validation is not None else training
    finite: dict[str, float] = {lab: float(s["bic"]) for lab, s in scores.items() if math.isfinite(float(s["bic"]))}
    best = min(finite, key=finite.__getitem__) if finite else labels[0]
    basis = "the BIC of the validation free run" if validation is not None else "the BIC of the fit"
    return ModelComparison(labels, training, validation, best, basis, dict(zip(labels, runs)) if runs else None)


def plot_comparison(cmp: ModelComparison, ax=None) -> Figure:
    """The free-run error of each model over the validation log (or, without one, the fit's BIC
    per model); returns the figure."""
    from idapbc_jax.plots import new_figure

    if ax is None:
        fig = new_figure(figsize=(10, 4), layout="tight")
        ax = fig.add_subplot()
    else:
        fig = ax.figure
    if cmp.runs:
        for lab, run in cmp.runs.items():
            v = (cmp.validation or {})[lab]
            ax.plot(
                run.t, (run.q_sim - run.q_meas)[:, 0], lw=0.7, label=f"{lab}: RMSE {v['rmse']:.4g}, BIC {v['bic']:.6g}"
            )
        ax.set_xlabel("t [s]")
        ax.set_ylabel("free run - measured [rad or m]")
        ax.set_title(f"free runs of {next(iter(cmp.runs.values())).source}; best by BIC: {cmp.best}", fontsize=9)
        ax.legend(fontsize=8)
    else:
        bic = [cmp.training[lab]["bic"] for lab in cmp.labels]
        ax.bar(cmp.labels, bic, color="C0")
        ax.set_ylabel("BIC of the fit [-]")
        ax.set_title(f"no validation log: the fit's BIC per model; best: {cmp.best}", fontsize=9)
    ax.grid(alpha=0.3)
    return fig
