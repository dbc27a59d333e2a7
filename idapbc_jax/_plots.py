"""Figures of simulated runs: tables in, matplotlib ``Figure`` objects out.

Built on ``matplotlib.figure.Figure`` (not pyplot), so importing or calling these never switches
a notebook's backend; a notebook shows the returned figure, a script saves it with
:func:`idapbc_jax.io.save_figure`. Each function draws into the given ``ax``/``fig`` when one is
passed.
"""

from __future__ import annotations

import math
import re
import textwrap
from typing import TYPE_CHECKING, Any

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
    "plot_overview",
    "plot_torque",
    "moving_average",
    "CASE_STYLES",
    "REPRODUCTION_FIGURES",
    "summary_page",
    "PAGE_DPI",
    "fmt",
    "wrap_text",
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
    table: dict[str, np.ndarray],
    title: str = "",
    qd1: float | None = None,
    fig: Figure | None = None,
    torque_limit: float | None = None,
) -> Figure:
    """Four panels against t [s]: q1, q2 [deg], the torque u [N m] and Hd_total [J] (log scale).

    ``table``: the columns of :data:`idapbc_jax.TABLE_COLUMNS`; ``qd1`` [rad] drawn as the
    reference; ``fig``: an empty figure to draw into; ``torque_limit`` [N m]: the saturation
    limit, dashed on the torque panel (which draws as :func:`plot_torque`).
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
    plot_torque(t, table["u"], torque_limit, ax=ax[2])
    ax[3].semilogy(t, np.maximum(table["Hd"], 1e-16))
    ax[3].set_ylabel("Hd_total [J]")
    ax[3].set_xlabel("t [s]")
    for a in ax[:2]:
        a.legend(loc="best", fontsize=8)  # the torque panel has its own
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


def moving_average(x: np.ndarray, window: int) -> np.ndarray:
    """The centred moving average of ``x`` over ``window`` samples (fewer at the ends, where the
    window is cut to the samples there are)."""
    x = np.asarray(x, dtype=float)
    if window <= 1 or x.size == 0:
        return x.copy()
    kernel = np.ones(int(window))
    return np.convolve(x, kernel, mode="same") / np.convolve(np.ones_like(x), kernel, mode="same")


CASE_STYLES: dict[str, dict[str, Any]] = {
    "uncompensated": {"color": "tab:red", "lw": 1.0},
    "compensated": {"color": "tab:blue", "lw": 1.1},
}
"""The colours of the two cases of the paper's experiment in every figure of it."""


def plot_torque(
    t: np.ndarray,
    u: np.ndarray,
    torque_limit: float | None = None,
    average: float = 0.05,
    label: str = "u",
    color: str = "tab:blue",
    ax: Axes | None = None,
) -> Figure:
    """A torque u [N m] against t [s] that can be read where it chatters: every sample faintly,
    its centred moving average over ``average`` [s] on top (:func:`moving_average`; 0: none) and
    the saturation limit ±``torque_limit`` [N m] dashed (None: not drawn).

    **Returns:** the figure of ``ax`` (a new 8 x 3 in one otherwise).
    """
    fig, ax = new_axes(ax, (8, 3))
    t, u = np.asarray(t), np.asarray(u)
    n = int(round(average / (t[1] - t[0]))) if t.size > 1 and average > 0 else 0
    if n > 1:
        ax.plot(t, u, color=color, lw=0.5, alpha=0.25, label=f"{label}, every sample")
        ax.plot(t, moving_average(u, n), color=color, lw=1.4, label=f"moving average over {fmt(average * 1e3)} ms")
    else:
        ax.plot(t, u, color=color, lw=0.9, label=label)
    if torque_limit is not None:
        for sign in (1, -1):
            ax.axhline(sign * torque_limit, color="k", lw=0.8, ls="--", label=None if sign < 0 else "saturation limit")
        ax.set_ylim(-1.15 * torque_limit, 1.5 * torque_limit)  # the legend above the limit
    ax.set_ylabel("u [N m]")
    ax.legend(loc="upper right", fontsize=8, ncols=3)
    return fig


def plot_overview(
    result: dict,
    qd1: float,
    torque_limit: float | None = None,
    average: float = 0.05,
    fig: Figure | None = None,
) -> Figure:
    """Both cases of the paper's experiment on four panels against t [s]: q1 and q2 [deg] with
    both cases overlaid, then the torque u [N m] of each case on its own axes.

    The sampled torque chatters from sample to sample (the backward-difference velocities of
    quantised readings), so each torque panel draws it faintly and its centred moving average over
    ``average`` [s] on top, with the saturation limit ±``torque_limit`` [N m] dashed.

    **Arguments:** ``result`` of :func:`idapbc_jax.reproduce_experiment`; ``qd1`` [rad] the arm's
    reference; ``torque_limit`` [N m] (None: not drawn); ``average`` [s] the averaging window;
    ``fig`` an empty figure to draw into (default 10 x 9.5 in).

    **Returns:** the figure.
    """
    fig = new_figure(figsize=(10, 9.5), layout="constrained") if fig is None else fig
    ax = fig.subplots(4, 1, sharex=True, height_ratios=[1.2, 1.2, 1, 1])
    refs = {"q1": math.degrees(qd1), "q2": 180.0}
    cases = ("uncompensated", "compensated")
    for case in cases:
        tab = result[case]
        for i, col in enumerate(("q1", "q2")):
            ax[i].plot(tab["t"], np.degrees(tab[col]), label=case, **CASE_STYLES[case])
    for i, col in enumerate(("q1", "q2")):
        ax[i].axhline(refs[col], color="k", lw=0.8, ls="--", label=f"reference {refs[col]:g} deg")
        ax[i].set_ylabel(f"{col} [deg]")
        ax[i].legend(loc="upper right", fontsize=8, ncols=3)
    for a, case in zip(ax[2:], cases):
        tab = result[case]
        plot_torque(tab["t"], tab["u"], torque_limit, average, case, str(CASE_STYLES[case]["color"]), ax=a)
        a.set_ylabel(f"u [N m]\n{case}")
    ax[-1].set_xlabel("Time [s]")
    ax[0].set_title("without and with friction compensation")
    for a in ax:
        a.grid(True, alpha=0.3)
    return fig


def plot_reproduction(result: dict, qd1: float, torque_limit: float | None = None) -> dict[str, Figure]:
    """The paper's Figs. 3-6 and an overview (:func:`plot_overview`), {name: Figure}.

    **Arguments:** ``result`` of :func:`idapbc_jax.reproduce_experiment`; ``qd1`` [rad];
    ``torque_limit`` [N m] drawn on the overview's torque panels (None: not drawn).

    **Returns:** {"fig3_q1_uncompensated": ..., "fig6_q2_compensated": ..., "overview": ...}.
    """
    refs = {"q1": math.degrees(qd1), "q2": 180.0}
    figs = {
        name: plot_joint(result[case]["t"], result[case][col], f"{col} [deg]", title, refs[col])
        for name, case, col, title in REPRODUCTION_FIGURES
    }
    figs["overview"] = plot_overview(result, qd1, torque_limit)
    return figs


PAGE_DPI = 110
"""[dots/in] The resolution :func:`summary_page` lays its figures out for (that of
:func:`idapbc_jax.io.save_figure`), so a figure at its own size is shown pixel for pixel."""


def fmt(x: float | None, sig: int = 4) -> str:
    """``x`` as text, to its precision: float noise removed, at least ``sig`` significant digits.

    The shortest decimal form equal to ``x`` within 1e-12 (relative) when it has at most
    ``sig + 2`` significant digits, or no more than its integer part (1.4625000000000001 ->
    "1.4625", a multiple of Ts = 2.5 ms; -90.0 -> "-90"; 655360 -> "655360"),
    else ``x`` rounded to ``sig`` significant digits, or to its integer part where that has more
    (0.0036000001 -> "0.0036", 2/3 -> "0.6667", 123456.7 -> "123457").
    Integers stay integers ("25"); None is "n/a"; nan, inf as Python writes them.

    **Arguments:** ``x`` a number (or None); ``sig`` the significant digits of a number that has
    no short exact form.

    **Returns:** the text (``%g`` notation: an exponent only below 1e-4 and from 1e15 up).
    """
    if x is None:
        return "n/a"
    if isinstance(x, int | np.integer) and not isinstance(x, bool):
        return str(int(x))
    v = float(x)
    if not math.isfinite(v) or v == 0.0:
        return "0" if v == 0.0 else repr(v)
    whole = max(1, math.floor(math.log10(abs(v))) + 1)  # digits before the point: -90 is not "-9e+01"
    for digits in range(min(whole, 15), max(sig + 2, min(whole, 15)) + 1):
        text = f"{v:.{digits}g}"
        if abs(float(text) - v) <= 1e-12 * abs(v):
            return text
    return f"{v:.{max(sig, min(whole, 15))}g}"


def wrap_text(line: str, width: int, indent: str = "    ") -> list[str]:
    """``line`` wrapped to ``width`` characters, broken only between words.

    A line that fits is returned as it is (tables keep their spacing). Otherwise it is broken after
    a ", " or "; " where it can (so "q2 p-p 0.621 deg (last 2 s)" stays on one line), between
    words only where a phrase is longer than a line, never inside a word (a word longer than
    ``width`` overflows). Continuation lines take the line's own indentation plus ``indent``.

    **Returns:** the lines, each at most ``width`` characters unless one word is longer.
    """
    if len(line) <= width:
        return [line]
    lead = line[: len(line) - len(line.lstrip())]
    cont = lead + indent
    out: list[str] = []
    cur = lead
    for phrase in re.split(r"(?<=[,;])\s+", line.strip()):
        sep = " " if cur.strip() else ""
        if len(cur) + len(sep) + len(phrase) <= width:
            cur += sep + phrase
            continue
        if cur.strip():
            out.append(cur)
            cur = cont
        if len(cur) + len(phrase) <= width:
            cur += phrase
            continue
        parts = textwrap.wrap(
            phrase,
            width,
            initial_indent=cur,
            subsequent_indent=cont,
            break_long_words=False,
            break_on_hyphens=False,
        )
        out += parts[:-1]
        cur = parts[-1]
    out.append(cur)
    return out


def _rows(sizes: list[tuple[float, float]], width: float, columns: int, gap: float) -> list[list[int]]:
    """Figures (w, h) [in] into rows of at most ``columns``, a figure joining a row only if the
    row, scaled to ``width``, shows every figure of it at 0.7 of its size or more."""
    rows: list[list[int]] = []
    for i in range(len(sizes)):
        if rows and len(rows[-1]) < columns:
            row = rows[-1] + [i]
            height = (width - gap * (len(row) - 1)) / sum(sizes[j][0] / sizes[j][1] for j in row)
            if min(height / sizes[j][1] for j in row) >= 0.7:
                rows[-1] = row
                continue
        rows.append([i])
    return rows


def summary_page(title: str, lines: list[str], figures: list[Figure], columns: int = 2) -> Figure:
    """One page sized to its content: ``title``, the key numbers and ``figures`` as images.

    The page is as wide as its widest figure (6.5 to 12 in; without figures, as its longest line,
    4 to 12 in) and exactly as tall as the title,
    the text and the rows of figures need: ``lines`` in 10 pt monospace, wrapped at the page's
    width between words (:func:`wrap_text`; format numbers with :func:`fmt`); the figures in rows
    of at most ``columns``, side by side where each keeps 0.7 of its size or more, each row as
    wide as the page unless that would enlarge its figure by more than 15 %. A page without
    figures is a short page of text.

    **Arguments:** ``title`` (14 pt bold); ``lines`` of text; ``figures`` (matplotlib Figures,
    drawn at :data:`PAGE_DPI` times their scale, each onto its own Agg canvas: no global backend
    is touched); ``columns`` the most figures side by side.

    **Returns:** the page, a ``Figure`` with no layout engine (save it at :data:`PAGE_DPI`).
    """
    import io

    import matplotlib.image

    margin, gap, font, title_font = 0.3, 0.15, 10.0, 14.0  # [in], [in], [pt], [pt]
    sizes = [(float(f.get_size_inches()[0]), float(f.get_size_inches()[1])) for f in figures]
    advance = 0.61 * font / 72  # [in] a character of DejaVu Sans Mono (0.602 em)
    if figures:
        width = min(12.0, max([6.5] + [w for w, _ in sizes]))  # content width [in]
    else:
        width = min(12.0, max([4.0] + [advance * (len(line) + 1) for line in lines]))
    chars = int(width / advance)
    text = [part for line in lines for part in wrap_text(line, chars)]
    line_h, title_h = 1.3 * font / 72, 1.5 * title_font / 72
    layout: list[tuple[float, list[tuple[Figure, float]]]] = []  # (row height, [(figure, width)]) [in]
    for row in _rows(sizes, width, max(1, columns), gap):
        aspect = sum(sizes[j][0] / sizes[j][1] for j in row)
        height = (width - gap * (len(row) - 1)) / aspect
        height = min(height, 1.15 * max(sizes[j][1] for j in row))
        layout.append((height, [(figures[j], height * sizes[j][0] / sizes[j][1]) for j in row]))
    text_h = title_h + line_h * len(text)
    page_w = width + 2 * margin
    page_h = 2 * margin + text_h + sum(h + gap for h, _ in layout)
    page = new_figure(figsize=(page_w, page_h))
    y = page_h - margin  # top of the next item [in]
    page.text(margin / page_w, y / page_h, title, va="top", ha="left", fontsize=title_font, fontweight="bold")
    y -= title_h
    for line in text:
        page.text(margin / page_w, y / page_h, line, va="top", ha="left", family="monospace", fontsize=font)
        y -= line_h
    for height, placed in layout:
        y -= gap + height
        x = margin + (width - sum(w for _, w in placed) - gap * (len(placed) - 1)) / 2
        for fig, w in placed:
            buf = io.BytesIO()
            fig.savefig(buf, format="png", dpi=PAGE_DPI * w / fig.get_size_inches()[0])
            buf.seek(0)
            ax = page.add_axes((x / page_w, y / page_h, w / page_w, height / page_h))
            ax.imshow(matplotlib.image.imread(buf, format="png"), aspect="auto", interpolation="antialiased")
            ax.axis("off")
            x += w + gap
    return page
