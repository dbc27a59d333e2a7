"""Files of a tuning run: result.json, history.csv and the PNGs (no physics here)."""

from __future__ import annotations

import csv
import math
from pathlib import Path

import matplotlib

matplotlib.use("Agg")
import matplotlib.pyplot as plt  # noqa: E402
import numpy as np  # noqa: E402

from idapbc_jax._io import write_json  # noqa: E402

__all__ = ["write_history_csv", "plot_cost_history", "plot_responses", "plot_cost_distribution", "write_result"]


def write_history_csv(path: Path, history: list[dict]) -> None:
    keys = list(history[0].keys())
    with open(path, "w", newline="") as fh:
        w = csv.DictWriter(fh, fieldnames=keys)
        w.writeheader()
        for row in history:
            w.writerow({k: row[k] for k in keys})


def plot_cost_history(path: Path, history: list[dict]) -> None:
    it = [h["iteration"] for h in history]
    fig, ax = plt.subplots(1, 2, figsize=(11, 3.8))
    ax[0].plot(it, [h["cost"] for h in history], "o-")
    ax[0].set_xlabel("iteration")
    ax[0].set_ylabel("training cost")
    ax[0].set_yscale("log")
    for k in ("k1", "k2", "k3", "kp", "kv"):
        v = np.array([h[k] for h in history])
        ax[1].plot(it, v / v[0], label=k)
    ax[1].set_xlabel("iteration")
    ax[1].set_ylabel("gain / initial gain")
    ax[1].legend()
    for a in ax:
        a.grid(alpha=0.3)
    fig.tight_layout()
    fig.savefig(path, dpi=110)
    plt.close(fig)


def plot_responses(path: Path, t: np.ndarray, runs: dict[str, np.ndarray], qd1: float) -> None:
    """runs: label -> states (B, N, 6) from the same starts."""
    fig, ax = plt.subplots(2, 1, figsize=(9, 6), sharex=True)
    colors = {"Table I gains": "tab:blue", "tuned gains": "tab:orange"}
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
    fig.tight_layout()
    fig.savefig(path, dpi=110)
    plt.close(fig)


def plot_cost_distribution(path: Path, initial: list[float], tuned: list[float]) -> None:
    fig, ax = plt.subplots(figsize=(7, 4))
    hi = max(max(initial), max(tuned))
    bins = np.linspace(0, hi * 1.01, 25)
    ax.hist(initial, bins=bins, alpha=0.6, label=f"Table I gains (mean {np.mean(initial):.3g})")
    ax.hist(tuned, bins=bins, alpha=0.6, label=f"tuned gains (mean {np.mean(tuned):.3g})")
    ax.set_xlabel("cost per held-out start")
    ax.set_ylabel("starts")
    ax.legend()
    ax.grid(alpha=0.3)
    fig.tight_layout()
    fig.savefig(path, dpi=110)
    plt.close(fig)


def write_result(path: Path, result: dict) -> None:
    write_json(path, result)
