"""Files of an identification run: result.json and the PNGs (no physics here)."""

from __future__ import annotations

from pathlib import Path

import matplotlib

matplotlib.use("Agg")
import matplotlib.pyplot as plt  # noqa: E402
import numpy as np  # noqa: E402

__all__ = ["result_dict", "write_plots"]


def result_dict(res, validation: dict | None, settings, source: str) -> dict:
    out = {
        "model": res.model,
        "log": source,
        "params": {
            k: {"value": res.values[k], "std": res.std[k], "identifiable": res.identifiable[k]} for k in res.names
        },
        "fixed": res.fixed,
        "correlation": {"names": list(res.names), "matrix": np.asarray(res.correlation).tolist()},
        "loss": res.loss,
        "rms": res.rms,
        "r2": res.r2,
        "iterations": len(res.history) - 1,
        "stopped": res.stopped,
        "warnings": res.warnings,
        "window_s": settings.window,
        "seconds": res.seconds,
    }
    if validation is not None:
        out["validation"] = validation
    return out


def write_plots(res, out: Path) -> list[Path]:
    t = res.t.ravel()
    nj = res.q_meas.shape[-1]
    qm = res.q_meas.reshape(-1, nj)
    qs = res.q_sim.reshape(-1, nj)
    paths = []
    fig, ax = plt.subplots(nj, 1, figsize=(10, 3 + 2 * nj), sharex=True, squeeze=False)
    for j in range(nj):
        ax[j, 0].plot(t, qm[:, j], lw=0.8, label="measured")
        ax[j, 0].plot(t, qs[:, j], lw=0.8, ls="--", label="simulated (multiple shooting)")
        ax[j, 0].set_ylabel(f"q{j + 1}" if nj > 1 else "q")
        ax[j, 0].grid(alpha=0.3)
    ax[0, 0].legend()
    ax[-1, 0].set_xlabel("t [s]")
    fig.tight_layout()
    p = out / "positions.png"
    fig.savefig(p, dpi=110)
    plt.close(fig)
    paths.append(p)
    fig, ax = plt.subplots(nj, 1, figsize=(10, 2 + 2 * nj), sharex=True, squeeze=False)
    for j in range(nj):
        ax[j, 0].plot(t, qs[:, j] - qm[:, j], lw=0.6)
        ax[j, 0].set_ylabel("residual")
        ax[j, 0].grid(alpha=0.3)
    ax[-1, 0].set_xlabel("t [s]")
    fig.tight_layout()
    p = out / "residuals.png"
    fig.savefig(p, dpi=110)
    plt.close(fig)
    paths.append(p)
    fig, ax = plt.subplots(figsize=(6, 4.5))
    ax.plot(res.v_sim.ravel(), res.friction.ravel(), ".", ms=1, alpha=0.5)
    ax.set_xlabel("velocity")
    ax.set_ylabel("friction force f = sigma0 z + fv v")
    ax.set_title("Dahl friction along the fit (hysteresis at reversals)")
    ax.grid(alpha=0.3)
    fig.tight_layout()
    p = out / "friction_hysteresis.png"
    fig.savefig(p, dpi=110)
    plt.close(fig)
    paths.append(p)
    fig, ax = plt.subplots(figsize=(6, 3.5))
    ax.semilogy(res.history)
    ax.set_xlabel("iteration")
    ax.set_ylabel("loss")
    ax.grid(alpha=0.3)
    fig.tight_layout()
    p = out / "loss_history.png"
    fig.savefig(p, dpi=110)
    plt.close(fig)
    paths.append(p)
    return paths
