"""A domain-of-attraction study end to end: starts -> sweep -> Lyapunov comparison -> figures, files.

:func:`domain_of_attraction` computes everything (the sweep at the measured :class:`SweepFidelity`,
the uncertain starts (:mod:`._certify`, on by default for grids), the boundary refinement of a
grid (:mod:`._refine`), L_V(c*), which starts lie in it, the summary and the arrays each figure
needs) and returns a :class:`DoaStudy`; :meth:`DoaStudy.figures` draws them, and
:func:`write_study` writes them and :meth:`DoaStudy.report`'s :class:`DoaReport` (which reads the
files back, :meth:`DoaReport.load`):

- ``result.npz``: starts (N, 5), names, converged, settling_time (NaN where failed), finite,
  final_error (N, 4), decided_at (N,), uncertain (N,), evaluated (N,), in_lyapunov (N,);
- ``summary.json``: fraction converged with its 95 % Wilson interval, the uncertain fraction
  and what flipped it, Lyapunov level c* and its q2 interval, the Md ≻ 0 interval, how many starts
  inside L_V(c*) converged, starts per second, the work early exit and refinement saved, and the
  settings;
- PNGs: the heat maps of every pair of varied components (grids), or scatter/line plots
  (random starts, 1-D grids).
"""

from __future__ import annotations

import itertools
import json
import math
from collections.abc import Callable, Mapping
from dataclasses import dataclass, field, replace
from pathlib import Path
from typing import TYPE_CHECKING, Any, NamedTuple

import jax
import jax.numpy as jnp
import numpy as np

from idapbc_jax import (
    Experiment,
    Loop,
    LyapunovEstimate,
    ParameterError,
    System,
    lyapunov_estimate,
    starts_in_lyapunov_estimate,
)
from idapbc_jax.io import (
    ResultError,
    json_ready,
    kind_text,
    read_json,
    result_kind,
    same_values,
    save_figure,
    write_json,
)
from idapbc_jax.plots import fmt, summary_page
from idapbc_jax.twin import check_mode

from ._certify import Certify, boundary_mask, perturbations, uncertain_starts, wilson_interval
from ._plots import plot_doa_line, plot_doa_scatter, plot_doa_slice
from ._refine import refine_grid
from ._starts import START_NAMES, GridStarts, RandomStarts
from ._sweep import DoaResult, SweepFidelity, Tolerance, sweep

if TYPE_CHECKING:  # matplotlib is imported when a figure is drawn, not with the library
    from matplotlib.figure import Figure


__all__ = [
    "DoaSlice",
    "DoaStudy",
    "DoaReport",
    "RESULT_KIND",
    "domain_of_attraction",
    "doa_summary",
    "fraction_text",
    "write_study",
]

CERTIFICATE_SCOPE = (
    "L_V(c*) certifies the continuous-time loop without saturation and with exact friction; the swept loop "
    "(sampled, saturated, quantised) can fail inside it: such starts are counted as certificate_violations"
)
"""What the Lyapunov estimate certifies, written into every summary beside its violations."""

LYAPUNOV_GRID = 241
"""Points per axis of the grid on which L_V(c*) is drawn in a slice."""


def doa_summary(result: DoaResult, estimate: LyapunovEstimate, in_lyapunov: np.ndarray, settings: dict) -> dict:
    """The numbers of summary.json (see the module docstring)."""
    conv = result.converged
    k, n = int(np.sum(conv)), int(conv.size)
    uncertain = result.uncertain
    return {
        "starts": n,
        "converged": k,
        "fraction_converged": result.fraction_converged,
        "fraction_converged_ci95": list(wilson_interval(k, n)),
        "uncertain": None if uncertain is None else int(np.sum(uncertain)),
        "fraction_uncertain": None if uncertain is None else float(np.mean(uncertain)),
        "evaluated": int(n if result.evaluated is None else np.sum(result.evaluated)),
        "simulated_fraction": result.simulated,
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
        "certificate_violations": int(np.sum(in_lyapunov & ~conv)),
        "certificate_scope": CERTIFICATE_SCOPE,
        "seconds": result.seconds,
        "starts_per_second": result.starts_per_second,
        "devices": jax.device_count(),
        "processes": jax.process_count(),
        "settings": settings,
    }


class DoaSlice(NamedTuple):
    """The (a, b) slice through a grid sweep, the other varied components at their middle value.

    names (a, b); x (nx,), y (ny,) axis values [SI]; converged, settling_time, uncertain (nx, ny)
    (uncertain None where not certified); lyapunov (xf, yf, mask (len(xf), len(yf))): L_V(c*) on a
    finer grid of the same slice.
    """

    names: tuple[str, str]
    x: np.ndarray
    y: np.ndarray
    converged: np.ndarray
    settling_time: np.ndarray
    lyapunov: tuple[np.ndarray, np.ndarray, np.ndarray]
    uncertain: np.ndarray | None = None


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
        uncertain=None if result.uncertain is None else result.uncertain.reshape(starts.shape)[index],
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


@dataclass(frozen=True)
class DoaStudy:
    """Everything a domain-of-attraction study computed (see :func:`domain_of_attraction`); frozen,
    built once."""

    result: DoaResult
    starts: GridStarts | RandomStarts
    estimate: LyapunovEstimate
    in_lyapunov: np.ndarray
    summary: dict
    slices: list[DoaSlice] = field(default_factory=list)
    planes: dict[tuple[str, str], tuple[np.ndarray, np.ndarray, np.ndarray]] = field(default_factory=dict)

    def report(self, config: dict | None = None, provenance: dict | None = None) -> DoaReport:
        """What :func:`write_study` writes: a :class:`DoaReport` of this study, with the run's
        ``config`` and ``provenance``."""
        return DoaReport(self.summary, self.result, self.in_lyapunov, config, provenance)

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
                    name, x, res.converged, res.settling_time, self.in_lyapunov, md, self.title, uncertain=res.uncertain
                )
            }
        if isinstance(self.starts, GridStarts):
            return {
                f"doa_{s.names[0]}_{s.names[1]}": plot_doa_slice(
                    s.names, s.x, s.y, s.converged, s.settling_time, s.lyapunov, md, self.title, uncertain=s.uncertain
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
                uncertain=res.uncertain,
                violations=self.in_lyapunov & ~res.converged,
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
    mode: Loop | str = Loop.SAMPLED,
    dtype=None,
    chunk_size: int = 16384,
    fidelity: SweepFidelity | None = SweepFidelity(),
    certify: Certify | bool | None = None,
    refine: int = 0,
    early_exit: bool = True,
    progress: Callable[[int, int, float, float], None] | None = None,
    log: Callable[[str], None] | None = None,
) -> DoaStudy:
    """Sweep ``starts`` (see :func:`sweep`), mark the uncertain ones, compare with the Lyapunov
    estimate L_V(c*) and prepare the figures' arrays. Returns a :class:`DoaStudy`; nothing is written.

    **Arguments:**
    - ``fidelity``: the plant integration of a sampled-mode sweep (default: the measured
      :class:`SweepFidelity`); ``None``, and continuous mode (where the cheap steps hold the torque
      over each step: first order), keep the experiment's own integrator and sub-steps;
    - ``certify``: a :class:`Certify`, ``True`` (the default perturbations) or ``False``; ``None``
      (the default) certifies grids, where only the boundary starts are re-run, and not random
      starts, where every start would be;
    - ``refine``: boundary refinement levels of a grid (:func:`refine_grid`); the study is then on
      ``starts.refined(refine)``;
    - ``log(line)``: a line per refinement level and certification.
    """
    mode = check_mode(mode)
    if refine and not isinstance(starts, GridStarts):
        raise ParameterError("boundary refinement needs a grid of starts")
    grid = starts if isinstance(starts, GridStarts) else None
    if certify is None:
        certify = isinstance(starts, GridStarts)
    cert = Certify() if certify is True else (certify or None)
    # the fidelity was measured on the sampled twin; continuous time keeps the experiment's integrator
    run_exp = experiment if fidelity is None or mode is not Loop.SAMPLED else fidelity.apply(experiment)
    estimate = lyapunov_estimate(system, experiment)
    refinement = None
    if refine and grid is not None:
        result, refinement = refine_grid(
            system, run_exp, grid, refine, duration, tolerance, mode, dtype, chunk_size, cert, progress=log
        )
        starts = grid.refined(refine)
        points = result.starts
        flips = refinement["flips"]
    else:
        points = starts.points(run_exp)
        result = sweep(system, run_exp, points, duration, tolerance, mode, chunk_size, dtype, progress, early_exit)
        flips = None
        if cert is not None:
            candidates: np.ndarray = (
                boundary_mask(result.converged.reshape(starts.shape)).reshape(-1)
                if isinstance(starts, GridStarts)
                else np.ones(result.converged.shape, bool)
            )
            if log is not None:
                log(
                    f"  certify: re-running {int(candidates.sum())} starts under {len(_labels(run_exp, cert, mode))} perturbations"
                )
            unc, flips, secs = uncertain_starts(
                system, run_exp, result, candidates, duration, tolerance, cert, mode, dtype, chunk_size
            )
            result = result._replace(uncertain=unc, seconds=result.seconds + secs)
    in_lyap = starts_in_lyapunov_estimate(system, experiment, estimate, points)
    settings = {
        "mode": mode.value,
        "duration_s": duration,
        "dtype": jnp.dtype(dtype or jnp.asarray(1.0).dtype).name,
        "saturate": bool(experiment.saturate),
        "compensation": bool(experiment.compensation),
        "sample_period_s": experiment.sample_period,
        "integrator": run_exp.integrator.name,
        "substeps": run_exp.substeps,
        "early_exit": early_exit,
        "certify": None if cert is None else {"counts": cert.counts, "other_integrator": cert.other_integrator},
        "refine_levels": refine,
        "qd1_rad": float(experiment.qd1),
        "tolerance_angle_rad": tolerance.angle,
        "tolerance_velocity_rad_s": tolerance.velocity,
        "tolerance_window_s": tolerance.window,
        "fail_angle_rad": tolerance.fail_angle,
        "fail_arm_rad": tolerance.fail_arm,
        "fail_velocity_rad_s": tolerance.fail_velocity,
        "varied": list(starts.varied),
        "starts": starts.describe(),
        "gains": system.gains.as_dict(),
    }
    summary = doa_summary(result, estimate, in_lyap, settings)
    summary["flips"] = flips
    summary["refinement"] = refinement
    slices = []
    if isinstance(starts, GridStarts) and len(starts.varied) > 1:
        slices = [
            _grid_slice(starts, system, experiment, estimate, result, a, b)
            for a, b in itertools.combinations(starts.varied, 2)
        ]
    planes = {}
    if isinstance(starts, RandomStarts):
        planes = {
            (a, b): _scatter_plane(starts, system, experiment, estimate, result, a, b)
            for a, b in itertools.combinations(starts.varied, 2)
        }
    return DoaStudy(result, starts, estimate, in_lyap, summary, slices, planes)


def _labels(experiment: Experiment, certify: Certify, mode: Loop) -> list[str]:
    return [label for label, _, _ in perturbations(experiment, certify, mode)]


UNITS = {
    "starts": "q1, q2 [rad], dq1, dq2 [rad/s], z [rad]",
    "settling_time": "s",
    "decided_at": "s, time of the verdict (NaN where a refined grid filled the start in)",
    "final_error": "q1 - qd1, wrap(q2 - pi) [rad], dq1, dq2 [rad/s]",
}
"""The units of the arrays in result.npz."""


def fraction_text(summary: dict) -> str:
    """The converged fraction, its 95 % interval and the uncertain fraction of a summary, as text."""
    lo, hi = summary["fraction_converged_ci95"]
    text = f"{100 * summary['fraction_converged']:.1f} % (95 % CI {100 * lo:.1f}-{100 * hi:.1f} %)"
    if summary.get("uncertain") is not None:
        text += f", {100 * summary['fraction_uncertain']:.1f} % uncertain"
    return text


RESULT_KIND = "doa"
"""The ``kind`` of doa's summary.json (:func:`idapbc_jax.io.result_kind`)."""

_SUMMARY_KEYS = ("starts", "converged", "fraction_converged", "lyapunov_level", "settings")
_FILE_KEYS = ("kind", "units", "config", "provenance")


@dataclass(frozen=True, eq=False)
class DoaReport:
    """What a domain-of-attraction study writes and reads back: summary.json (:meth:`to_json`)
    and result.npz (:meth:`save`, :meth:`load`), one schema for the library and the command line.

    **Fields:** ``summary``, the numbers of :func:`doa_summary` (with ``flips`` and
    ``refinement``); ``result``, the sweep's arrays (a :class:`DoaResult`, None when read from
    summary.json alone); ``in_lyapunov`` (N,) bool, the starts inside L_V(c*) (None with
    ``result``); ``config`` and ``provenance``, what makes the run repeatable (the command
    line's). ``==`` compares every field (arrays by value, NaN equal to NaN, JSON's null equal to
    NaN). Frozen.
    """

    summary: dict[str, Any]
    result: DoaResult | None = None
    in_lyapunov: np.ndarray | None = None
    config: dict | None = None
    provenance: dict | None = None

    def __post_init__(self):
        missing = [k for k in _SUMMARY_KEYS if k not in self.summary]
        if missing:
            raise ParameterError(f"DoaReport.summary lacks {', '.join(missing)}")
        clash = [k for k in _FILE_KEYS if k in self.summary]
        if clash:
            raise ParameterError(f"DoaReport.summary must not hold the file's own entries {', '.join(clash)}")
        if (self.result is None) != (self.in_lyapunov is None):
            raise ParameterError("DoaReport: give both the sweep's result and in_lyapunov, or neither")
        if self.result is not None and self.in_lyapunov is not None:
            n = int(self.result.converged.size)
            object.__setattr__(self, "in_lyapunov", np.asarray(self.in_lyapunov, dtype=bool))
            if self.in_lyapunov.shape != (n,) or n != self.summary["starts"]:
                raise ParameterError(
                    f"DoaReport: {self.summary['starts']} starts in the summary, {n} in the result and "
                    f"{self.in_lyapunov.shape} in in_lyapunov"
                )

    def __eq__(self, other) -> bool:
        if not isinstance(other, DoaReport):
            return False
        if (self.result is None) != (other.result is None):
            return False
        mine = (self.summary, self.in_lyapunov, self.config, self.provenance)
        theirs = (other.summary, other.in_lyapunov, other.config, other.provenance)
        arrays = self.result is None or same_values(tuple(self.result), tuple(other.result))  # type: ignore[arg-type]
        return arrays and same_values(mine, theirs)

    __hash__ = None  # type: ignore[assignment]  # holds dicts and arrays

    def to_json(self) -> dict[str, Any]:
        """The contents of summary.json (plain JSON values; non-finite numbers as None):
        ``kind`` ("doa"), the summary's numbers, ``units`` (of result.npz's arrays) and, where
        set, ``config`` and ``provenance``."""
        out: dict[str, Any] = {"kind": RESULT_KIND, **self.summary, "units": UNITS}
        for name in ("config", "provenance"):
            if getattr(self, name) is not None:
                out[name] = getattr(self, name)
        return json_ready(out)

    @classmethod
    def from_json(cls, doc: Mapping[str, Any], source: str = "the document") -> DoaReport:
        """The report of summary.json alone (``result`` None; :meth:`load` reads result.npz too).

        **Arguments:** ``doc``, the parsed summary.json (of earlier versions too, without
        ``kind``); ``source``, its name for the messages.

        Raises :class:`~idapbc_jax.io.ResultError`, one line, for a document that is not the
        summary of a doa run (an identify or tune result, a configuration) or lacks an entry.
        """
        kind = result_kind(doc)
        if kind != RESULT_KIND:
            raise ResultError(f"{source}: {kind_text(kind)}, not a result of idapbc doa (its summary.json)")
        summary = {k: v for k, v in doc.items() if k not in _FILE_KEYS}
        missing = [k for k in _SUMMARY_KEYS if k not in summary]
        if missing:
            raise ResultError(f"{source}: a result of idapbc doa without {', '.join(missing)}")
        return cls(summary, config=doc.get("config"), provenance=doc.get("provenance"))

    def arrays(self) -> dict[str, np.ndarray]:
        """The arrays of result.npz (see the module docstring); ``metadata`` holds the units,
        ``config`` and ``provenance`` as JSON text."""
        if self.result is None or self.in_lyapunov is None:
            raise ParameterError("DoaReport: a report read from summary.json alone has no arrays")
        res = self.result
        meta = {
            "units": UNITS,
            **{k: getattr(self, k) for k in ("config", "provenance") if getattr(self, k) is not None},
        }
        return {
            "starts": res.starts,
            "names": np.array(START_NAMES),
            "converged": res.converged,
            "settling_time": res.settling_time,
            "finite": res.finite,
            "final_error": res.final_error,
            "decided_at": res.decided_at,
            "uncertain": np.zeros(res.converged.shape, bool) if res.uncertain is None else res.uncertain,
            "evaluated": np.ones(res.converged.shape, bool) if res.evaluated is None else res.evaluated,
            "in_lyapunov": self.in_lyapunov,
            "certificate_violation": self.in_lyapunov & ~res.converged,
            "metadata": np.array(json.dumps(json_ready(meta))),
        }

    def save(self, out: str | Path) -> list[Path]:
        """Write result.npz (where there are arrays) and summary.json into the folder ``out``;
        returns the paths."""
        out = Path(out)
        out.mkdir(parents=True, exist_ok=True)
        paths = []
        if self.result is not None:
            np.savez_compressed(out / "result.npz", **self.arrays())  # type: ignore[arg-type]
            paths.append(out / "result.npz")
        write_json(out / "summary.json", self.to_json())
        return paths + [out / "summary.json"]

    @classmethod
    def load(cls, out: str | Path) -> DoaReport:
        """The report in the folder ``out``: summary.json, and result.npz when it is there (the
        uncertain and evaluated arrays read back as None where the summary says there were none).

        Raises :class:`~idapbc_jax.io.ResultError`, one line, for files that are not a doa run's.
        """
        out = Path(out)
        report = cls.from_json(read_json(out / "summary.json"), source=str(out / "summary.json"))
        npz = out / "result.npz"
        if not npz.exists():
            return report
        s = report.summary
        try:
            with np.load(npz, allow_pickle=False) as f:
                a = {k: f[k] for k in f.files}
            result = DoaResult(
                starts=a["starts"],
                converged=a["converged"],
                settling_time=a["settling_time"],
                finite=a["finite"],
                final_error=a["final_error"],
                decided_at=a["decided_at"],
                seconds=float(s["seconds"]),
                starts_per_second=float(s["starts_per_second"]),
                simulated=float(s["simulated_fraction"]),
                uncertain=None if s.get("uncertain") is None else a["uncertain"],
                evaluated=None if s.get("refinement") is None else a["evaluated"],
            )
            return replace(report, result=result, in_lyapunov=a["in_lyapunov"])
        except (OSError, ValueError, KeyError, TypeError) as e:
            text = " ".join(str(e).split())
            raise ResultError(f"{npz}: not the arrays of a doa run ({type(e).__name__}: {text})") from None


def write_study(study: DoaStudy, out: str | Path, metadata: dict | None = None) -> list[Path]:
    """Write result.npz, summary.json (:meth:`DoaReport.save` of :meth:`DoaStudy.report`) and the
    PNGs into ``out``; returns the paths written.

    ``metadata``: ``config`` and ``provenance`` of the run (:func:`idapbc_jax.cli` gives them),
    which go into summary.json and, as JSON text with the units, into result.npz's ``metadata``.
    """
    out = Path(out)
    report = study.report(**(metadata or {}))
    paths = report.save(out)
    figures = study.figures()
    paths += [save_figure(fig, out / f"{name}.png") for name, fig in figures.items()]
    s = report.summary
    lo, hi = s["lyapunov_q2_interval_deg"]
    lines = [
        f"converged {s['converged']}/{s['starts']} ({fraction_text(s)}), {s['failed_non_finite']} non-finite",
        f"Lyapunov estimate: c* = {s['lyapunov_level']:.6g} J ({s['lyapunov_limited_by']}), q2 in ({lo:.2f}, {hi:.2f}) deg",
        f"inside it: {s['converged_in_lyapunov_estimate']}/{s['starts_in_lyapunov_estimate']} converged; "
        f"{s['converged_outside_lyapunov_estimate']} converged outside"
        + (
            f"; {s['certificate_violations']} failed inside it (the certificate is for the continuous-time loop "
            "without saturation)"
            if s.get("certificate_violations")
            else ""
        ),
        f"settling time: median {fmt(s['settling_time_median_s'])} s, max {fmt(s['settling_time_max_s'])} s",
    ]
    page = summary_page(f"idapbc doa: {study.title}", lines, list(figures.values()), columns=1)
    paths.append(save_figure(page, out / "summary.png"))
    return paths
