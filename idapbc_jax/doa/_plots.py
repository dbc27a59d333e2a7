"""Figures of a domain-of-attraction sweep. No physics here: arrays in (the classification, a
Lyapunov mask computed by the report), matplotlib ``Figure`` objects out. Built on ``Figure``,
not pyplot, so that importing the library never switches a notebook's backend; pass ``fig=`` (an
empty figure) or ``ax=`` to draw into your own."""

from __future__ import annotations

import math
from typing import TYPE_CHECKING

import numpy as np

from idapbc_jax.plots import new_axes, new_figure

if TYPE_CHECKING:  # matplotlib is imported when a figure is drawn, not with the library
    from matplotlib.axes import Axes
    from matplotlib.figure import Figure


__all__ = ["AXIS_LABELS", "axis_values", "plot_doa_slice", "plot_doa_scatter", "plot_doa_line"]

MAX_SCATTER = 20_000
"""The most starts a scatter plot draws (a random subset beyond)."""

AXIS_LABELS = {"q1": "q1 [deg]", "q2": "q2 [deg]", "dq1": "dq1 [rad/s]", "dq2": "dq2 [rad/s]", "z": "z [rad]"}


def axis_values(name: str, values: np.ndarray) -> np.ndarray:
    """Values of a start component in plotting units (angles in degrees)."""
    return np.degrees(values) if name in ("q1", "q2") else np.asarray(values)


def _two_panels(fig: Figure | None) -> tuple[Figure, np.ndarray]:
    fig = new_figure(figsize=(12, 4.8), layout="tight") if fig is None else fig
    return fig, fig.subplots(1, 2, sharey=True)


def _interval_lines(ax, names, interval, orientation_of, **kw):
    if interval is None or "q2" not in names:
        return
    for v in interval:
        if orientation_of["q2"] == "x":
            ax.axvline(math.degrees(v), **kw)
        else:
            ax.axhline(math.degrees(v), **kw)
        kw.pop("label", None)


def _overlay(ax, names, lyap_grid, md_interval):
    """L_V(c*) (``lyap_grid`` = (xf, yf, mask) in SI units, or None) and the Md ≻ 0 lines on ``ax``."""
    orient = {names[0]: "x", names[1]: "y"}
    if lyap_grid is not None and np.any(lyap_grid[2]):
        xg, yg, lyap_mask = axis_values(names[0], lyap_grid[0]), axis_values(names[1], lyap_grid[1]), lyap_grid[2]
        ax.contour(xg, yg, lyap_mask.astype(float).T, levels=[0.5], colors="white", linewidths=1.8)
        ax.contour(xg, yg, lyap_mask.astype(float).T, levels=[0.5], colors="black", linewidths=0.9, linestyles="--")
        ax.plot([], [], "k--", lw=0.9, label="Lyapunov estimate L_V(c*)")
    _interval_lines(ax, names, md_interval, orient, color="tab:red", lw=1.0, ls=":", label="Md > 0 interval")
    if ax.get_legend_handles_labels()[0]:
        ax.legend(loc="upper right", fontsize=8, framealpha=0.85)


def plot_doa_slice(
    names: tuple[str, str],
    x: np.ndarray,
    y: np.ndarray,
    converged: np.ndarray,
    settling_time: np.ndarray,
    lyap_grid: tuple[np.ndarray, np.ndarray, np.ndarray] | None = None,
    md_interval: tuple[float, float] | None = None,
    title: str = "",
    fig: Figure | None = None,
    uncertain: np.ndarray | None = None,
) -> Figure:
    """Two heat maps of a 2-D grid slice: converged/failed and settling time [s].

    x (nx,), y (ny,) in SI units; converged, settling_time (nx, ny). ``lyap_grid`` =
    (xf, yf, mask) on a finer grid, mask (len(xf), len(yf)) True inside L_V(c*), drawn as
    its boundary; ``md_interval`` [rad] drawn as lines on the q2 axis; ``uncertain`` (nx, ny),
    the starts whose verdict a tiny perturbation flips, drawn as a grey band.
    """
    xp, yp = axis_values(names[0], x), axis_values(names[1], y)
    fig, axes = _two_panels(fig)
    frac = float(np.mean(converged))
    from matplotlib.colors import ListedColormap

    cmap = ListedColormap(["#d9534f", "#5cb85c"])
    im = axes[0].pcolormesh(xp, yp, converged.T.astype(float), cmap=cmap, vmin=0, vmax=1, shading="nearest")
    cb = fig.colorbar(im, ax=axes[0], ticks=[0.25, 0.75])
    cb.ax.set_yticklabels(["failed", "converged"])
    title0 = f"converged: {100 * frac:.1f} % of the slice"
    if uncertain is not None and np.any(uncertain):
        band = np.ma.masked_where(~uncertain.T, np.ones(uncertain.T.shape))
        axes[0].pcolormesh(xp, yp, band, cmap=ListedColormap(["#8c8c8c"]), shading="nearest", alpha=0.9)
        axes[0].plot([], [], "s", color="#8c8c8c", label="uncertain")
        title0 += f", {100 * float(np.mean(uncertain)):.1f} % uncertain"
    axes[0].set_title(title0)
    st = np.where(converged, settling_time, np.nan)
    im2 = axes[1].pcolormesh(xp, yp, st.T, cmap="viridis", shading="nearest")
    fig.colorbar(im2, ax=axes[1], label="settling time [s]")
    axes[1].set_title("settling time (blank: failed)")
    for ax in axes:
        _overlay(ax, names, lyap_grid, md_interval)
        ax.set_xlabel(AXIS_LABELS[names[0]])
        ax.set_xlim(xp.min(), xp.max())
        ax.set_ylim(yp.min(), yp.max())
    axes[0].set_ylabel(AXIS_LABELS[names[1]])
    if title:
        fig.suptitle(title)
    return fig


def plot_doa_scatter(
    names: tuple[str, str],
    x: np.ndarray,
    y: np.ndarray,
    converged: np.ndarray,
    settling_time: np.ndarray,
    md_interval: tuple[float, float] | None = None,
    title: str = "",
    fig: Figure | None = None,
    lyap_grid: tuple[np.ndarray, np.ndarray, np.ndarray] | None = None,
    uncertain: np.ndarray | None = None,
    violations: np.ndarray | None = None,
) -> Figure:
    """Random starts projected on two components: converged/failed and settling time [s].

    ``violations`` (N,) marks the starts inside L_V(c*) that failed (the certificate is for the
    continuous-time loop without saturation; the sampled, saturated loop can fail inside it).

    ``lyap_grid`` = (xf, yf, mask) draws the boundary of L_V(c*) in the (x, y) plane through the
    other components' values (see :func:`plot_doa_slice`); ``uncertain`` (N,) marks the starts
    whose verdict a tiny perturbation flips. Beyond ``MAX_SCATTER`` starts a random subset of that
    many is drawn (said in the title); the fractions are those of all starts."""
    xp, yp = axis_values(names[0], x), axis_values(names[1], y)
    n_all = converged.size
    frac_all = float(np.mean(converged))
    if n_all > MAX_SCATTER:
        pick = np.random.default_rng(0).choice(n_all, MAX_SCATTER, replace=False)
        xp, yp, converged, settling_time = xp[pick], yp[pick], converged[pick], settling_time[pick]
        uncertain = None if uncertain is None else uncertain[pick]
        violations = None if violations is None else violations[pick]
    fig, axes = _two_panels(fig)
    axes[0].scatter(xp[~converged], yp[~converged], s=6, c="#d9534f", label="failed")
    axes[0].scatter(xp[converged], yp[converged], s=6, c="#5cb85c", label="converged")
    if uncertain is not None and np.any(uncertain):
        axes[0].scatter(xp[uncertain], yp[uncertain], s=14, marker="x", c="#555555", label="uncertain")
    if violations is not None and np.any(violations):
        axes[0].scatter(
            xp[violations], yp[violations], s=30, marker="x", c="k", label="inside L_V(c*), failed (sampled loop)"
        )
        axes[0].legend(loc="upper right", fontsize=7)
    shown = f" ({converged.size} drawn)" if n_all > converged.size else ""
    axes[0].set_title(f"converged: {100 * frac_all:.1f} % of {n_all} starts{shown}")
    sc = axes[1].scatter(xp[converged], yp[converged], s=6, c=settling_time[converged], cmap="viridis")
    fig.colorbar(sc, ax=axes[1], label="settling time [s]")
    axes[1].set_title("settling time of the converged starts")
    for ax in axes:
        _overlay(ax, names, lyap_grid, md_interval)
        ax.set_xlabel(AXIS_LABELS[names[0]])
    axes[0].set_ylabel(AXIS_LABELS[names[1]])
    if title:
        fig.suptitle(title)
    return fig


def plot_doa_line(
    name: str,
    x: np.ndarray,
    converged: np.ndarray,
    settling_time: np.ndarray,
    lyap_inside: np.ndarray | None = None,
    md_interval: tuple[float, float] | None = None,
    title: str = "",
    ax: Axes | None = None,
    uncertain: np.ndarray | None = None,
) -> Figure:
    """A 1-D sweep: settling time against the varied component, failed (and uncertain) starts marked."""
    xp = axis_values(name, x)
    fig, ax = new_axes(ax, (8, 4))
    ax.plot(xp[converged], settling_time[converged], ".", color="#5cb85c", label="converged")
    ax.plot(xp[~converged], np.zeros(int(np.sum(~converged))), "x", color="#d9534f", label="failed")
    if uncertain is not None and np.any(uncertain):
        for i, v in enumerate(xp[uncertain]):
            ax.axvline(v, color="#8c8c8c", lw=0.8, alpha=0.6, label="uncertain" if i == 0 else None, zorder=0)
    if lyap_inside is not None and np.any(lyap_inside):
        ax.axvspan(xp[lyap_inside].min(), xp[lyap_inside].max(), color="0.85", label="in L_V(c*)", zorder=0)
    if name == "q2" and md_interval is not None:
        for i, v in enumerate(md_interval):
            ax.axvline(math.degrees(v), color="tab:red", ls=":", label="Md > 0 interval" if i == 0 else None)
    ax.set_xlabel(AXIS_LABELS[name])
    ax.set_ylabel("settling time [s]")
    ax.set_title(title or f"converged: {100 * float(np.mean(converged)):.1f} %")
    ax.legend(fontsize=8)
    ax.grid(True, alpha=0.3)
    return fig
