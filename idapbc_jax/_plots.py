"""Figures (matplotlib, Agg). No physics here: tables in, PNG files out."""

from __future__ import annotations

import math
from pathlib import Path

import matplotlib

matplotlib.use("Agg")
import matplotlib.pyplot as plt  # noqa: E402
import numpy as np  # noqa: E402

__all__ = ["plot_trajectory", "plot_joint", "plot_reproduction"]


def plot_trajectory(table: dict[str, np.ndarray], path: str | Path, title: str = "", qd1: float | None = None) -> None:
    """Four panels: q1, q2 [deg], torque u [N m], Hd_total [J] against t [s]."""
    t = table["t"]
    fig, ax = plt.subplots(4, 1, figsize=(8, 9), sharex=True)
    ax[0].plot(t, np.degrees(table["q1"]))
    if qd1 is not None:
        ax[0].axhline(math.degrees(qd1), color="k", lw=0.8, ls="--", label="qd1")
        ax[0].legend(loc="best")
    ax[0].set_ylabel("q1 [deg]")
    ax[1].plot(t, np.degrees(table["q2"]))
    ax[1].axhline(180.0, color="k", lw=0.8, ls="--")
    ax[1].set_ylabel("q2 [deg]")
    ax[2].plot(t, table["u"], lw=0.7)
    ax[2].set_ylabel("u [N m]")
    ax[3].semilogy(t, np.maximum(table["Hd"], 1e-16))
    ax[3].set_ylabel("Hd_total [J]")
    ax[3].set_xlabel("t [s]")
    for a in ax:
        a.grid(True, alpha=0.3)
    fig.suptitle(title)
    fig.tight_layout()
    Path(path).parent.mkdir(parents=True, exist_ok=True)
    fig.savefig(path, dpi=110)
    plt.close(fig)


def plot_joint(
    t: np.ndarray, angle_rad: np.ndarray, ylabel: str, title: str, path: str | Path, ref_deg: float | None = None
) -> None:
    """One joint angle in degrees against time, in the layout of the paper's Figs. 3-6."""
    fig, ax = plt.subplots(figsize=(7, 3.6))
    ax.plot(t, np.degrees(angle_rad), lw=1.0)
    if ref_deg is not None:
        ax.axhline(ref_deg, color="k", lw=0.8, ls="--")
    ax.set_xlabel("Time [s]")
    ax.set_ylabel(ylabel)
    ax.set_title(title)
    ax.grid(True, alpha=0.3)
    ax.set_xlim(t[0], t[-1])
    fig.tight_layout()
    fig.savefig(path, dpi=110)
    plt.close(fig)


def plot_reproduction(result: dict, out_dir: str | Path, qd1: float) -> list[Path]:
    """The paper's Figs. 3-6 and a side-by-side overview; returns the paths written."""
    out = Path(out_dir)
    out.mkdir(parents=True, exist_ok=True)
    figs = [
        (
            "fig3_q1_uncompensated.png",
            "uncompensated",
            "q1",
            "q1 [deg]",
            "Fig. 3: q1(t) without friction compensation",
            math.degrees(qd1),
        ),
        (
            "fig4_q2_uncompensated.png",
            "uncompensated",
            "q2",
            "q2 [deg]",
            "Fig. 4: q2(t) without friction compensation",
            180.0,
        ),
        (
            "fig5_q1_compensated.png",
            "compensated",
            "q1",
            "q1 [deg]",
            "Fig. 5: q1(t) using friction compensation",
            math.degrees(qd1),
        ),
        (
            "fig6_q2_compensated.png",
            "compensated",
            "q2",
            "q2 [deg]",
            "Fig. 6: q2(t) using friction compensation",
            180.0,
        ),
    ]
    paths = []
    for name, case, col, ylabel, title, ref in figs:
        p = out / name
        plot_joint(result[case]["t"], result[case][col], ylabel, title, p, ref)
        paths.append(p)
    fig, ax = plt.subplots(2, 2, figsize=(11, 6), sharex=True)
    for j, case in enumerate(("uncompensated", "compensated")):
        tab = result[case]
        ax[0, j].plot(tab["t"], np.degrees(tab["q1"]), lw=1.0)
        ax[0, j].axhline(math.degrees(qd1), color="k", lw=0.8, ls="--")
        ax[1, j].plot(tab["t"], np.degrees(tab["q2"]), lw=1.0)
        ax[1, j].axhline(180.0, color="k", lw=0.8, ls="--")
        ax[0, j].set_title(case)
        ax[1, j].set_xlabel("Time [s]")
    ax[0, 0].set_ylabel("q1 [deg]")
    ax[1, 0].set_ylabel("q2 [deg]")
    for a in ax.flat:
        a.grid(True, alpha=0.3)
    fig.tight_layout()
    p = out / "overview.png"
    fig.savefig(p, dpi=110)
    plt.close(fig)
    paths.append(p)
    return paths
