"""A domain-of-attraction study end to end: starts -> sweep -> Lyapunov comparison -> files.

``result.npz``: starts (N, 5), names, converged, settling_time (NaN where failed), finite,
final_error (N, 4), in_lyapunov (N,); ``summary.json``: fraction converged, Lyapunov level c*
and its q2 interval, the Md ≻ 0 interval, how many starts inside L_V(c*) converged, starts
per second and the settings; PNGs: the heat maps of every pair of varied components (grids),
or scatter/line plots (random starts, 1-D grids).
"""

from __future__ import annotations

import itertools
import math
from collections.abc import Callable, Mapping
from pathlib import Path

import jax
import numpy as np

from ._doa import START_NAMES, DoaResult, Tolerance, grid_starts, random_starts, sweep
from ._io import write_json
from ._lyapunov import LyapunovEstimate, lyapunov_estimate, starts_in_lyapunov_estimate
from ._params import Experiment, System

__all__ = ["domain_of_attraction", "doa_summary"]


def doa_summary(
    result: DoaResult,
    estimate: LyapunovEstimate,
    in_lyapunov: np.ndarray,
    settings: Mapping,
) -> dict:
    """The numbers of summary.json (see the module docstring)."""
    conv = result.converged
    n_in = int(np.sum(in_lyapunov))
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
        "starts_in_lyapunov_estimate": n_in,
        "converged_in_lyapunov_estimate": int(np.sum(conv & in_lyapunov)),
        "converged_outside_lyapunov_estimate": int(np.sum(conv & ~in_lyapunov)),
        "seconds": result.seconds,
        "starts_per_second": result.starts_per_second,
        "devices": jax.device_count(),
        "processes": jax.process_count(),
        "settings": dict(settings),
    }


def _title(settings: Mapping) -> str:
    sat = "saturated" if settings.get("saturate", True) else "no saturation"
    return f"{settings['mode']} closed loop, {settings['duration_s']:g} s, {sat}, {settings['dtype']}"


def domain_of_attraction(
    system: System,
    experiment: Experiment,
    out: str | Path | None,
    *,
    grid: Mapping[str, tuple[float, float, int]] | None = None,
    box: Mapping[str, tuple[float, float]] | None = None,
    samples: int | None = None,
    fixed: Mapping[str, float] | None = None,
    duration: float = 10.0,
    tolerance: Tolerance = Tolerance(),
    mode: str = "sampled",
    dtype=None,
    chunk_size: int = 4096,
    seed: int = 0,
    progress: Callable[[int, int, float, float], None] | None = None,
) -> tuple[DoaResult, dict]:
    """Run a sweep over a grid (``grid`` = {name: (lo, hi, n)}) or ``samples`` random starts
    in ``box`` = {name: (lo, hi)}, compare it with the Lyapunov estimate and, when ``out`` is
    given, write result.npz, summary.json and the PNGs there (only process 0 writes under
    ``jax.distributed``). Returns (result, summary)."""
    if (grid is None) == (box is None):
        raise ValueError("give either a grid or a box of random starts")
    if grid is not None:
        starts = grid_starts(experiment, grid, fixed)
        varied = list(grid)
    else:
        if samples is None:
            raise ValueError("random starts need a number of samples")
        starts = random_starts(experiment, box, samples, seed, fixed)
        varied = list(box)
    estimate = lyapunov_estimate(system, experiment)
    result = sweep(system, experiment, starts, duration, tolerance, mode, chunk_size, dtype, progress)
    in_lyap = starts_in_lyapunov_estimate(system, experiment, estimate, starts)
    dt_name = jax.numpy.dtype(dtype or jax.numpy.asarray(1.0).dtype).name
    settings = {
        "mode": mode,
        "duration_s": duration,
        "dtype": dt_name,
        "saturate": bool(experiment.saturate),
        "compensation": bool(experiment.compensation),
        "sample_period_s": experiment.sample_period,
        "substeps": experiment.substeps,
        "qd1_rad": float(experiment.qd1),
        "tolerance_angle_rad": tolerance.angle,
        "tolerance_velocity_rad_s": tolerance.velocity,
        "tolerance_window_s": tolerance.window,
        "varied": varied,
        "grid": {k: list(v) for k, v in grid.items()} if grid is not None else None,
        "box": {k: list(v) for k, v in box.items()} if box is not None else None,
        "samples": samples,
        "seed": seed if grid is None else None,
        "fixed": dict(fixed or {}),
        "gains": system.gains.as_dict(),
    }
    summary = doa_summary(result, estimate, in_lyap, settings)
    if out is not None and jax.process_index() == 0:
        _write(Path(out), system, experiment, estimate, result, in_lyap, summary, grid, varied, fixed)
    return result, summary


def _write(out, system, experiment, estimate, result, in_lyap, summary, grid, varied, fixed):
    from ._doa_plots import plot_doa_line, plot_doa_scatter, plot_doa_slice

    out.mkdir(parents=True, exist_ok=True)
    np.savez_compressed(
        out / "result.npz",
        starts=result.starts,
        names=np.array(START_NAMES),
        converged=result.converged,
        settling_time=result.settling_time,
        finite=result.finite,
        final_error=result.final_error,
        in_lyapunov=in_lyap,
    )
    write_json(out / "summary.json", summary)
    title = _title(summary["settings"])
    cols = {name: START_NAMES.index(name) for name in START_NAMES}
    if len(varied) == 1:
        name = varied[0]
        plot_doa_line(
            out / f"doa_{name}.png",
            name,
            result.starts[:, cols[name]],
            result.converged,
            result.settling_time,
            in_lyap,
            estimate.md_interval,
            title,
        )
        return
    for a, b in itertools.combinations(varied, 2):
        if grid is None:
            plot_doa_scatter(
                out / f"doa_{a}_{b}.png",
                (a, b),
                result.starts[:, cols[a]],
                result.starts[:, cols[b]],
                result.converged,
                result.settling_time,
                estimate.md_interval,
                title,
            )
            continue
        # the (a, b) slice through the grid: the other varied components at their middle grid value
        # (combinations keep the grid's order, so a's axis comes before b's)
        axes = {k: np.linspace(lo, hi, int(n)) for k, (lo, hi, n) in grid.items()}
        middle = {k: len(v) // 2 for k, v in axes.items() if k not in (a, b)}
        index = tuple(middle.get(k, slice(None)) for k in grid)
        shape = tuple(len(v) for v in axes.values())
        conv = result.converged.reshape(shape)[index]
        sett = result.settling_time.reshape(shape)[index]
        xa, xb = axes[a], axes[b]
        fine = {a: (grid[a][0], grid[a][1], 241), b: (grid[b][0], grid[b][1], 241)}
        slice_fixed = dict(fixed or {})
        slice_fixed.update({k: float(axes[k][i]) for k, i in middle.items()})
        fine_starts = grid_starts(experiment, fine, slice_fixed)
        mask = starts_in_lyapunov_estimate(system, experiment, estimate, fine_starts).reshape(241, 241)
        xf, yf = np.linspace(*fine[a][:2], 241), np.linspace(*fine[b][:2], 241)
        plot_doa_slice(
            out / f"doa_{a}_{b}.png",
            (a, b),
            xa,
            xb,
            conv,
            sett,
            (xf, yf, mask),
            estimate.md_interval,
            title,
        )


def parse_range(text: str, n_fields: int, what: str) -> tuple[str, tuple]:
    """'q2=150:210:61' -> ('q2', (lo, hi, n)) in SI units (angles given in degrees)."""
    if "=" not in text:
        raise ValueError(f"{what} entries are NAME=LO:HI{':N' if n_fields == 3 else ''}, got {text!r}")
    name, spec = text.split("=", 1)
    name = name.strip()
    if name not in START_NAMES:
        raise ValueError(f"unknown start component {name!r} in {text!r}; choose from {', '.join(START_NAMES)}")
    parts = spec.split(":")
    if len(parts) != n_fields:
        raise ValueError(f"{what} entry {text!r} needs {n_fields} values separated by ':'")
    try:
        lo, hi = float(parts[0]), float(parts[1])
    except ValueError:
        raise ValueError(f"{what} entry {text!r}: LO and HI must be numbers") from None
    if not (math.isfinite(lo) and math.isfinite(hi)) or lo > hi:
        raise ValueError(f"{what} entry {text!r}: LO and HI must be finite with LO <= HI")
    if name in ("q1", "q2"):
        lo, hi = math.radians(lo), math.radians(hi)
    if n_fields == 2:
        return name, (lo, hi)
    try:
        n = int(parts[2])
    except ValueError:
        raise ValueError(f"{what} entry {text!r}: N must be a whole number") from None
    if n < 1:
        raise ValueError(f"{what} entry {text!r}: N must be at least 1")
    return name, (lo, hi, n)
