"""Figures of simulated runs: tables in, matplotlib ``Figure`` objects out.

Built on ``matplotlib.figure.Figure`` (not pyplot), so importing or calling these never switches
a notebook's backend; a notebook shows the returned figure, a script saves it with
:func:`idapbc_jax.io.save_figure`. Each function draws into the given ``ax``/``fig`` when one is
passed.
"""

from __future__ import annotations

import math
from typing import TYPE_CHECKING

import numpy as np

if TYPE_CHECKING:  # matplotlib is imported when a figure is drawn, not with the library
    from matplotlib.axes import Axes
    from matplotlib.figure import Figure


__all__ = [
    "new_figure",
    "new_axes",
    "plot_trajectory",
    "plot_joint",
    "plot_reproduction",
    "REPRODUCTION_FIGURES",
    "summary_page",
]


def new_figure(**kwargs) -> Figure:
    """A ``matplotlib.figure.Figure(**kwargs)``, matplotlib imported on first use (not with the library)."""
    from matplotlib.figure import Figure

    return Figure(**kwargs)


def new_axes(ax: Axes | None, figsize: tuple[float, float]) -> tuple[Figure, Axes]:
    """``(ax.figure, ax)`` when an axes is given, else a new one-axes figure of ``figsize`` [in]."""
    if ax is not None:
        return ax.figure, ax  # type: ignore[return-value]
    fig = new_figure(figsize=figsize, layout="tight")
    return fig, fig.add_subplot()


def plot_trajectory(
    table: dict[str, np.ndarray], title: str = "", qd1: float | None = None, fig: Figure | None = None
) -> Figure:
    """Four panels against t [s]: q1, q2 [deg], the torque u [N m] and Hd_total [J] (log scale).

    ``table``: the columns of :data:`idapbc_jax.TABLE_COLUMNS`; ``qd1`` [rad] drawn as the
    reference; ``fig``: an empty figure to draw into.
    """
    fig = new_figure(figsize=(8, 9), layout="tight") if fig is None else fig
    ax = fig.subplots(4, 1, sharex=True)
    t = table["t"]
    ax[0].plot(t, np.degrees(table["q1"]), label="q1")
    if qd1 is not None:
        ax[0].axhline(math.degrees(qd1), color="k", lw=0.8, ls="--", label="qd1")
    ax[0].set_ylabel("q1 [deg]")
    ax[1].plot(t, np.degrees(table["q2"]), label="q2")
    ax[1].axhline(180.0, color="k", lw=0.8, ls="--", label="upright (180 deg)")
    ax[1].set_ylabel("q2 [deg]")
    ax[2].plot(t, table["u"], lw=0.7)
    ax[2].set_ylabel("u [N m]")
    ax[3].semilogy(t, np.maximum(table["Hd"], 1e-16))
    ax[3].set_ylabel("Hd_total [J]")
    ax[3].set_xlabel("t [s]")
    for a in ax[:2]:
        a.legend(loc="best", fontsize=8)
    for a in ax:
        a.grid(True, alpha=0.3)
    if title:
        fig.suptitle(title)
    return fig


def plot_joint(
    t: np.ndarray,
    angle_rad: np.ndarray,
    ylabel: str,
    title: str,
    ref_deg: float | None = None,
    ax: Axes | None = None,
) -> Figure:
    """One joint angle [deg] against time [s], in the layout of the paper's Figs. 3-6."""
    fig, ax = new_axes(ax, (7, 3.6))
    ax.plot(t, np.degrees(angle_rad), lw=1.0, label=ylabel.split(" ")[0])
    if ref_deg is not None:
        ax.axhline(ref_deg, color="k", lw=0.8, ls="--", label=f"reference {ref_deg:g} deg")
    ax.legend(loc="best", fontsize=8)
    ax.set_xlabel("Time [s]")
    ax.set_ylabel(ylabel)
    ax.set_title(title)
    ax.grid(True, alpha=0.3)
    ax.set_xlim(t[0], t[-1])
    return fig


REPRODUCTION_FIGURES = (
    ("fig3_q1_uncompensated", "uncompensated", "q1", "Fig. 3: q1(t) without friction compensation"),
    ("fig4_q2_uncompensated", "uncompensated", "q2", "Fig. 4: q2(t) without friction compensation"),
    ("fig5_q1_compensated", "compensated", "q1", "Fig. 5: q1(t) using friction compensation"),
    ("fig6_q2_compensated", "compensated", "q2", "Fig. 6: q2(t) using friction compensation"),
)
"""(name, case, joint, title) of the paper's Figs. 3-6."""


def plot_reproduction(result: dict, qd1: float) -> dict[str, Figure]:
    """The paper's Figs. 3-6 and an overview, {name: Figure}: q1, q2 [deg] and u [N m] against
    t [s] with both cases overlaid.

    ``result``: the output of :func:`idapbc_jax.reproduce_experiment`; ``qd1`` [rad].
    """
    refs = {"q1": math.degrees(qd1), "q2": 180.0}
    figs = {
        name: plot_joint(result[case]["t"], result[case][col], f"{col} [deg]", title, refs[col])
        for name, case, col, title in REPRODUCTION_FIGURES
    }
    fig = new_figure(figsize=(10, 8), layout="tight")
    ax = fig.subplots(3, 1, sharex=True)
    styles = {"uncompensated": {"color": "tab:red", "lw": 0.9}, "compensated": {"color": "tab:blue", "lw": 1.1}}
    for case in ("uncompensated", "compensated"):
        tab = result[case]
        for i, col in enumerate(("q1", "q2")):
            ax[i].plot(tab["t"], np.degrees(tab[col]), label=case, **styles[case])
        ax[2].plot(tab["t"], tab["u"], label=case, alpha=0.8, **styles[case])
    for i, col in enumerate(("q1", "q2")):
        ax[i].axhline(refs[col], color="k", lw=0.8, ls="--", label=f"reference {refs[col]:g} deg")
        ax[i].set_ylabel(f"{col} [deg]")
    ax[2].set_ylabel("u [N m]")
    ax[2].set_xlabel("Time [s]")
    ax[0].set_title("without and with friction compensation")
    for a in ax:
        a.grid(True, alpha=0.3)
        a.legend(loc="upper right", fontsize=8)
    figs["overview"] = fig
    return figs


def summary_page(title: str, lines: list[str], figures: list[Figure], columns: int = 2) -> Figure:
    """One page: ``title``, the key numbers (``lines`` of text, wrapped to the page's width) and
    ``figures`` drawn as images."""
    import textwrap

    width = int(85 * columns)  # monospace at 9 pt across 6.5 in per column, with a margin
    lines = [part for line in lines for part in (textwrap.wrap(line, width, subsequent_indent="    ") or [""])]
    rows = 1 + -(-len(figures) // columns)
    page = new_figure(figsize=(6.5 * columns, 1.2 + 4.2 * (rows - 1) + 0.22 * len(lines)), layout="constrained")
    grid = page.add_gridspec(rows, columns, height_ratios=[0.3 + 0.17 * len(lines)] + [4] * (rows - 1))
    text = page.add_subplot(grid[0, :])
    text.axis("off")
    text.set_title(title, loc="left", fontsize=13, fontweight="bold")
    text.text(0, 1, "\n".join(lines), va="top", ha="left", family="monospace", fontsize=9, transform=text.transAxes)
    for k, fig in enumerate(figures):
        from matplotlib.backends.backend_agg import FigureCanvasAgg

        canvas = FigureCanvasAgg(fig)  # this figure's own canvas: no global backend is touched
        canvas.draw()
        image = np.asarray(canvas.buffer_rgba())
        ax = page.add_subplot(grid[1 + k // columns, k % columns])
        ax.imshow(image)
        ax.axis("off")
    return page
