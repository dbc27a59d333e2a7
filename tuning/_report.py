"""What a tuning run shows: result.json, history.csv and its figures (no physics here).

The plot functions return matplotlib ``Figure`` objects (``ax=`` to draw into yours); the
command line saves them with :func:`idapbc_jax.io.save_figure`.
"""

from __future__ import annotations

import csv
import math
from collections.abc import Mapping, Sequence
from pathlib import Path
from typing import TYPE_CHECKING

import numpy as np

from idapbc_jax import GAIN_NAMES
from idapbc_jax.plots import new_axes, new_figure

if TYPE_CHECKING:  # matplotlib is imported when a figure is drawn, not with the library
    from matplotlib.axes import Axes
    from matplotlib.figure import Figure


__all__ = [
    "write_history_csv",
    "plot_cost_history",
    "plot_responses",
    "plot_cost_distribution",
    "summary_lines",
    "plot_pareto_front",
]


def write_history_csv(path: Path, history: Sequence[Mapping]) -> None:
    """One row per iteration: cost, gains, constraint margins, seconds."""
    keys = list(history[0].keys())
    with open(path, "w", newline="") as fh:
        w = csv.DictWriter(fh, fieldnames=keys)
        w.writeheader()
        for row in history:
            w.writerow({k: row[k] for k in keys})


def plot_cost_history(history: Sequence[Mapping], fig: Figure | None = None) -> Figure:
    """The training cost and every gain relative to its initial value, per iteration (the cost on
    a log axis, or a symmetric-log one where a value is <= 0, as with a reach term)."""
    fig = new_figure(figsize=(11, 3.8), layout="tight") if fig is None else fig
    ax = fig.subplots(1, 2)
    it = [h["iteration"] for h in history]
    ax[0].plot(it, [h["cost"] for h in history], "o-")
    ax[0].set_xlabel("iteration")
    ax[0].set_ylabel("training cost")
    costs = np.array([h["cost"] for h in history], dtype=float)
    finite = costs[np.isfinite(costs)]
    if finite.size and finite.min() > 0:
        ax[0].set_yscale("log")
    elif finite.size:  # a reach term can take the objective below zero: log would show only the positive ones
        ax[0].set_yscale("symlog", linthresh=max(1e-3, float(np.min(np.abs(finite[finite != 0]), initial=1.0))))
    for k in GAIN_NAMES:
        v = np.array([h[k] for h in history])
        ax[1].plot(it, v / v[0], label=k)
    ax[1].set_xlabel("iteration")
    ax[1].set_ylabel("gain / initial gain")
    ax[1].legend()
    for a in ax:
        a.grid(alpha=0.3)
    return fig


def plot_responses(t: np.ndarray, runs: dict[str, np.ndarray], qd1: float, fig: Figure | None = None) -> Figure:
    """q1, q2 [deg] against t [s] of several gain sets from the same starts.

    runs: label -> states (B, N, 6).
    """
    fig = new_figure(figsize=(9, 6), layout="tight") if fig is None else fig
    ax = fig.subplots(2, 1, sharex=True)
    colors = {"Table I gains": "tab:blue", "initial gains": "tab:blue", "tuned gains": "tab:orange"}
    for label, x in runs.items():
        for b in range(x.shape[0]):
            kw = {"label": label} if b == 0 else {}
            ax[0].plot(t, np.degrees(x[b, :, 0]), color=colors.get(label), lw=0.8, alpha=0.8, **kw)
            ax[1].plot(t, np.degrees(x[b, :, 1]), color=colors.get(label), lw=0.8, alpha=0.8)
    ax[0].axhline(math.degrees(qd1), color="k", ls="--", lw=0.8)
    ax[1].axhline(180, color="k", ls="--", lw=0.8)
    ax[0].set_ylabel("q1 [deg]")
    ax[1].set_ylabel("q2 [deg]")
    ax[1].set_xlabel("t [s]")
    ax[0].legend()
    for a in ax:
        a.grid(alpha=0.3)
    return fig


def plot_cost_distribution(
    initial: list[float], tuned: list[float], ax: Axes | None = None, initial_label: str = "initial gains"
) -> Figure:
    """Histograms of the per-start held-out costs of the initial and the tuned gains
    (``initial_label``: "Table I gains" where the initial gains are the paper's)."""
    fig, ax = new_axes(ax, (7, 4))
    hi = max(max(initial), max(tuned))
    bins = np.linspace(0, hi * 1.01, 25).tolist()
    ax.hist(initial, bins=bins, alpha=0.6, label=f"{initial_label} (mean {np.mean(initial):.3g})")
    ax.hist(tuned, bins=bins, alpha=0.6, label=f"tuned gains (mean {np.mean(tuned):.3g})")
    ax.set_xlabel("cost per held-out start")
    ax.set_ylabel("starts")
    ax.legend()
    ax.grid(alpha=0.3)
    return fig


def summary_lines(result: dict) -> list[str]:
    """What a tune result.json (``TuneResult.to_json()``, evaluated) says, one line each: the
    held-out cost, both gain sets, the held-out converged fraction, the held-out plants (robust),
    the held-out reach box's converged fraction beside the one tuning was tuned for (the smooth
    sampled reach of the training reach starts, first and best iterate), the certified L_V(c*)."""
    ho = result["cost"]["held_out"]
    lines = [
        f"held-out cost: initial {ho['initial']:.4g} -> tuned {ho['tuned']:.4g} "
        f"({100 * ho['relative_reduction']:.1f} % lower)",
        "initial gains: " + ", ".join(f"{k} = {v:.4g}" for k, v in result["gains"]["initial"].items()),
        "tuned gains:   " + ", ".join(f"{k} = {v:.4g}" for k, v in result["gains"]["tuned"].items()),
        f"converged held-out starts: {100 * ho['initial_converged_fraction']:.0f} % -> "
        f"{100 * ho['tuned_converged_fraction']:.0f} %",
    ]
    hp = result["cost"].get("held_out_plants")
    if hp is not None:
        lines.append(
            f"held-out cost over {hp['draws']} plants not trained on: mean initial {hp['initial']['mean']:.4g} -> "
            f"tuned {hp['tuned']['mean']:.4g}; worst / nominal initial {hp['initial']['worst_over_nominal']:.3f}, "
            f"tuned {hp['tuned']['worst_over_nominal']:.3f}"
        )
    sr = result.get("sampled_reach")
    if sr is not None:
        lines.append(
            f"converged on {sr['starts']} held-out starts of the reach box (DoA sweep, {sr['duration_s']:g} s): "
            f"{100 * sr['initial']['converged_fraction']:.1f} % -> {100 * sr['tuned']['converged_fraction']:.1f} %"
            + ("" if sr["relative_change"] is None else f" ({100 * sr['relative_change']:+.1f} %)")
        )
    history = result.get("history") or []
    if history and "sampled_reach" in history[0]:
        best = history[min(int(result.get("best_iteration", 0)), len(history) - 1)]
        lines.append(
            f"tuned for: the smooth sampled reach of the training reach starts {100 * history[0]['sampled_reach']:.1f} % "
            f"-> {100 * best['sampled_reach']:.1f} %"
        )
    ci, ct = result["certified"]["initial"], result["certified"]["tuned"]
    lines.append(
        f"certified L_V(c*): c* {ci['level']:.4g} -> {ct['level']:.4g} J, (q2, dq2) area {ci['area']:.4g} -> "
        f"{ct['area']:.4g} rad^2/s ({100 * (ct['area'] / ci['area'] - 1):+.1f} %)"
    )
    return lines


_UNITS = {
    "accuracy": "held-out tracking cost",
    "reach": "certified reach: L_V(c*) area [rad²/s]",
    "effort": "effort ∫u² dt [N² m² s]",
}


def plot_pareto_front(front, ax: Axes | None = None) -> Figure:
    """The front of a :class:`tuning.ParetoFront`: its first two objectives against each other (the third,
    if any, as colour), each point labelled by its index, and the initial (the paper's) gains marked."""
    fig, ax = new_axes(ax, (6.5, 5))
    names = front.objectives
    v = np.asarray(front.values)
    if len(names) == 3:
        sc = ax.scatter(v[:, 0], v[:, 1], s=40, zorder=3, label="tuned points", c=v[:, 2], cmap="viridis")
    else:
        sc = ax.scatter(v[:, 0], v[:, 1], s=40, zorder=3, label="tuned points")
    if len(names) == 3:
        fig.colorbar(sc, ax=ax, label=_UNITS[names[2]])
    order = np.argsort(v[:, 0])
    ax.plot(v[order, 0], v[order, 1], color="0.6", lw=0.8, zorder=2)
    for i, (a, b) in enumerate(v[:, :2]):
        ax.annotate(str(i), (a, b), textcoords="offset points", xytext=(4, 4), fontsize=8)
    ax.scatter(
        [front.initial[names[0]]],
        [front.initial[names[1]]],
        marker="*",
        s=180,
        color="tab:red",
        zorder=4,
        label="initial gains (Table I)" + (", dominated" if front.dominated else ""),
    )
    ax.set_xlabel(_UNITS[names[0]])
    ax.set_ylabel(_UNITS[names[1]])
    ax.grid(alpha=0.3)
    ax.legend(fontsize=8)
    return fig
