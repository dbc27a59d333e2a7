"""A domain-of-attraction study end to end: starts -> sweep -> Lyapunov comparison -> figures, files.

:func:`domain_of_attraction` computes everything (the sweep, L_V(c*), which starts lie in it,
the summary and the arrays each figure needs) and returns a :class:`DoaStudy`;
:meth:`DoaStudy.figures` draws them and :func:`write_study` writes them:

- ``result.npz``: starts (N, 5), names, converged, settling_time (NaN where failed), finite,
  final_error (N, 4), in_lyapunov (N,);
- ``summary.json``: fraction converged, Lyapunov level c* and its q2 interval, the Md ≻ 0
  interval, how many starts inside L_V(c*) converged, starts per second and the settings;
- PNGs: the heat maps of every pair of varied components (grids), or scatter/line plots
  (random starts, 1-D grids).
"""

from __future__ import annotations

import itertools
import json
import math
from collections.abc import Callable
from dataclasses import dataclass, field
from pathlib import Path
from typing import TYPE_CHECKING, NamedTuple

import jax
import jax.numpy as jnp
import numpy as np

from idapbc_jax import Experiment, LyapunovEstimate, System, lyapunov_estimate, starts_in_lyapunov_estimate
from idapbc_jax.io import json_ready, save_figure, write_json
from idapbc_jax.plots import summary_page

from ._plots import plot_doa_line, plot_doa_scatter, plot_doa_slice
from ._starts import START_NAMES, GridStarts, RandomStarts
from ._sweep import DoaResult, Tolerance, sweep

if TYPE_CHECKING:  # matplotlib is imported when a figure is drawn, not with the library
    from matplotlib.figure import Figure


__all__ = ["DoaSlice", "DoaStudy", "domain_of_attraction", "doa_summary", "write_study"]

LYAPUNOV_GRID = 241
"""Points per axis of the grid on which L_V(c*) is drawn in a slice."""


def doa_summary(result: DoaResult, estimate: LyapunovEstimate, in_lyapunov: np.ndarray, settings: dict) -> dict:
    """The numbers of summary.json (see the module docstring)."""
    conv = result.converged
    return {
        "starts": int(conv.size),
        "converged": int(np.sum(conv)),
        "fraction_converged": result.fraction_converged,
        "failed_non_finite": int(np.sum(~result.finite)),
        "settling_time_median_s": float(np.nanmedian(result.settling_time)) if np.any(conv) else None,
        "settling_time_max_s": float(np.nanmax(result.settling_time)) if np.any(conv) else None,
        "lyapunov_level": estimate.level,
        "lyapunov_limited_by": estimate.limited_by,
        "lyapunov_q2_interval_rad": list(estimate.q2_interval),
        "lyapunov_q2_interval_deg": [math.degrees(v) for v in estimate.q2_interval],
        "admissible_q2_interval_rad": list(estimate.md_interval),
        "admissible_q2_interval_deg": [math.degrees(v) for v in estimate.md_interval],
        "starts_in_lyapunov_estimate": int(np.sum(in_lyapunov)),
        "converged_in_lyapunov_estimate": int(np.sum(conv & in_lyapunov)),
        "converged_outside_lyapunov_estimate": int(np.sum(conv & ~in_lyapunov)),
        "seconds": result.seconds,
        "starts_per_second": result.starts_per_second,
        "devices": jax.device_count(),
        "processes": jax.process_count(),
        "settings": settings,
    }


class DoaSlice(NamedTuple):
    """The (a, b) slice through a grid sweep, the other varied components at their middle value.

    names (a, b); x (nx,), y (ny,) axis values [SI]; converged, settling_time (nx, ny);
    lyapunov (xf, yf, mask (len(xf), len(yf))): L_V(c*) on a finer grid of the same slice.
    """

    names: tuple[str, str]
    x: np.ndarray
    y: np.ndarray
    converged: np.ndarray
    settling_time: np.ndarray
    lyapunov: tuple[np.ndarray, np.ndarray, np.ndarray]


def _lyapunov_plane(
    system, experiment, estimate, a: str, b: str, xlim: tuple[float, float], ylim: tuple[float, float], through
):
    """(xf, yf, mask): which points of the (a, b) plane through ``through`` lie in L_V(c*)."""
    n = LYAPUNOV_GRID
    fine = GridStarts({a: (xlim[0], xlim[1], n), b: (ylim[0], ylim[1], n)}, fixed=through)
    mask = starts_in_lyapunov_estimate(system, experiment, estimate, fine.points(experiment)).reshape(n, n)
    return np.linspace(xlim[0], xlim[1], n), np.linspace(ylim[0], ylim[1], n), np.asarray(mask)


def _grid_slice(
    starts: GridStarts, system: System, experiment: Experiment, estimate, result: DoaResult, a: str, b: str
) -> DoaSlice:
    axes = starts.axes(experiment)
    middle = {k: len(v) // 2 for k, v in axes.items() if k not in (a, b)}
    index = tuple(middle.get(k, slice(None)) for k in axes)  # combinations keep the order: a before b
    x, y = axes[a], axes[b]
    through = {k: float(v) for k, v in zip(START_NAMES, result.starts[0]) if k not in starts.varied}
    through.update({k: float(axes[k][i]) for k, i in middle.items()})
    return DoaSlice(
        names=(a, b),
        x=x,
        y=y,
        converged=result.converged.reshape(starts.shape)[index],
        settling_time=result.settling_time.reshape(starts.shape)[index],
        lyapunov=_lyapunov_plane(system, experiment, estimate, a, b, (x[0], x[-1]), (y[0], y[-1]), through),
    )


def _scatter_plane(starts: RandomStarts, system, experiment, estimate, result: DoaResult, a: str, b: str):
    """L_V(c*) in the (a, b) plane of a random sweep, the other components at the box's middle."""
    col = {k: START_NAMES.index(k) for k in START_NAMES}
    pts = result.starts
    through = {k: float(np.median(pts[:, col[k]])) for k in START_NAMES if k not in (a, b)}
    xlim = (float(pts[:, col[a]].min()), float(pts[:, col[a]].max()))
    ylim = (float(pts[:, col[b]].min()), float(pts[:, col[b]].max()))
    return _lyapunov_plane(system, experiment, estimate, a, b, xlim, ylim, through)


@dataclass
class DoaStudy:
    """Everything a domain-of-attraction study computed (see :func:`domain_of_attraction`)."""

    result: DoaResult
    starts: GridStarts | RandomStarts
    estimate: LyapunovEstimate
    in_lyapunov: np.ndarray
    summary: dict
    slices: list[DoaSlice] = field(default_factory=list)
    planes: dict[tuple[str, str], tuple[np.ndarray, np.ndarray, np.ndarray]] = field(default_factory=dict)

    @property
    def title(self) -> str:
        s = self.summary["settings"]
        sat = "saturated" if s["saturate"] else "no saturation"
        return f"{s['mode']} closed loop, {s['duration_s']:g} s, {sat}, {s['dtype']}"

    def figures(self) -> dict[str, Figure]:
        """{file stem: Figure}: heat maps per pair (grids), scatter plots (random) or a line (1-D)."""
        res, varied, md = self.result, self.starts.varied, self.estimate.md_interval
        col = {name: START_NAMES.index(name) for name in START_NAMES}
        if len(varied) == 1:
            name = varied[0]
            x = res.starts[:, col[name]]
            return {
                f"doa_{name}": plot_doa_line(
                    name, x, res.converged, res.settling_time, self.in_lyapunov, md, self.title
                )
            }
        if isinstance(self.starts, GridStarts):
            return {
                f"doa_{s.names[0]}_{s.names[1]}": plot_doa_slice(
                    s.names, s.x, s.y, s.converged, s.settling_time, s.lyapunov, md, self.title
                )
                for s in self.slices
            }
        return {
            f"doa_{a}_{b}": plot_doa_scatter(
                (a, b),
                res.starts[:, col[a]],
                res.starts[:, col[b]],
                res.converged,
                res.settling_time,
                md,
                self.title,
                lyap_grid=self.planes.get((a, b)),
            )
            for a, b in itertools.combinations(varied, 2)
        }


def domain_of_attraction(
    system: System,
    experiment: Experiment,
    starts: GridStarts | RandomStarts,
    *,
    duration: float = 10.0,
    tolerance: Tolerance = Tolerance(),
    mode: str = "sampled",
    dtype=None,
    chunk_size: int = 4096,
    progress: Callable[[int, int, float, float], None] | None = None,
) -> DoaStudy:
    """Sweep ``starts`` (see :func:`sweep`), compare with the Lyapunov estimate L_V(c*) and
    prepare the figures' arrays. Returns a :class:`DoaStudy`; nothing is written."""
    points = starts.points(experiment)
    estimate = lyapunov_estimate(system, experiment)
    result = sweep(system, experiment, points, duration, tolerance, mode, chunk_size, dtype, progress)
    in_lyap = starts_in_lyapunov_estimate(system, experiment, estimate, points)
    settings = {
        "mode": mode,
        "duration_s": duration,
        "dtype": jnp.dtype(dtype or jnp.asarray(1.0).dtype).name,
        "saturate": bool(experiment.saturate),
        "compensation": bool(experiment.compensation),
        "sample_period_s": experiment.sample_period,
        "substeps": experiment.substeps,
        "qd1_rad": float(experiment.qd1),
        "tolerance_angle_rad": tolerance.angle,
        "tolerance_velocity_rad_s": tolerance.velocity,
        "tolerance_window_s": tolerance.window,
        "varied": list(starts.varied),
        "starts": starts.describe(),
        "gains": system.gains.as_dict(),
    }
    study = DoaStudy(result, starts, estimate, in_lyap, doa_summary(result, estimate, in_lyap, settings))
    if isinstance(starts, GridStarts) and len(starts.varied) > 1:
        study.slices = [
            _grid_slice(starts, system, experiment, estimate, result, a, b)
            for a, b in itertools.combinations(starts.varied, 2)
        ]
    if isinstance(starts, RandomStarts):
        study.planes = {
            (a, b): _scatter_plane(starts, system, experiment, estimate, result, a, b)
            for a, b in itertools.combinations(starts.varied, 2)
        }
    return study


UNITS = {
    "starts": "q1, q2 [rad], dq1, dq2 [rad/s], z [rad]",
    "settling_time": "s",
    "final_error": "q1 - qd1, wrap(q2 - pi) [rad], dq1, dq2 [rad/s]",
}
"""The units of the arrays in result.npz."""


def write_study(study: DoaStudy, out: str | Path, metadata: dict | None = None) -> list[Path]:
    """Write result.npz, summary.json and the PNGs into ``out``; returns the paths written.

    ``metadata`` (the configuration and provenance of the run, say) goes into summary.json and, as
    JSON text with the units, into result.npz's ``metadata``.
    """
    out = Path(out)
    out.mkdir(parents=True, exist_ok=True)
    res = study.result
    summary = {**study.summary, "units": UNITS, **(metadata or {})}
    np.savez_compressed(
        out / "result.npz",
        starts=res.starts,
        names=np.array(START_NAMES),
        converged=res.converged,
        settling_time=res.settling_time,
        finite=res.finite,
        final_error=res.final_error,
        in_lyapunov=study.in_lyapunov,
        metadata=np.array(json.dumps(json_ready({"units": UNITS, **(metadata or {})}))),
    )
    write_json(out / "summary.json", summary)
    paths = [out / "result.npz", out / "summary.json"]
    figures = study.figures()
    paths += [save_figure(fig, out / f"{name}.png") for name, fig in figures.items()]
    s = study.summary
    lo, hi = s["lyapunov_q2_interval_deg"]
    lines = [
        f"converged {s['converged']}/{s['starts']} ({100 * s['fraction_converged']:.1f} %), "
        f"{s['failed_non_finite']} non-finite; {s['starts_per_second']:.1f} starts/s on {s['devices']} device(s)",
        f"Lyapunov estimate: c* = {s['lyapunov_level']:.6g} J ({s['lyapunov_limited_by']}), q2 in ({lo:.2f}, {hi:.2f}) deg",
        f"inside it: {s['converged_in_lyapunov_estimate']}/{s['starts_in_lyapunov_estimate']} converged; "
        f"{s['converged_outside_lyapunov_estimate']} converged outside",
        f"settling time: median {s['settling_time_median_s']} s, max {s['settling_time_max_s']} s",
    ]
    page = summary_page(f"idapbc doa: {study.title}", lines, list(figures.values()), columns=1)
    paths.append(save_figure(page, out / "summary.png"))
    return paths
