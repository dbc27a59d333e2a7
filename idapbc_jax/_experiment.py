"""The paper's experiment (Section 3.1) in the sampled-data twin.

qd1 = −90°, start at rest with q1 = 0 and the pendulum 10° from upright
(q2 = 170°, inside the admissible interval), 20 s, once with and once without
the friction compensation. The summary numbers are taken over the last 5 s.
"""

from __future__ import annotations

import math
import warnings

import numpy as np

from ._params import Experiment, System
from ._rollout import Loop
from ._simulate import LoopWarning, loop_verdict, simulate

__all__ = ["PAPER_START", "PAPER_DURATION", "summarize", "reproduce_experiment"]

PAPER_START = (0.0, math.pi - math.radians(10.0), 0.0, 0.0)
"""(q1, q2, dq1, dq2) of the reproduction [rad, rad/s]."""
PAPER_DURATION = 20.0
"""Length of the paper's experiment [s]."""


def summarize(table: dict[str, np.ndarray], qd1: float, window: float = 5.0) -> dict[str, float]:
    """q1 mean error and peak-to-peak, q2 peak-to-peak over the last ``window`` s [deg]; max |u| [N m]."""
    t = table["t"]
    last = t >= t[-1] - window + 1e-12
    q1 = np.degrees(table["q1"][last])
    q2 = np.degrees(table["q2"][last])
    return {
        "q1_mean_error_deg": float(np.mean(q1) - math.degrees(qd1)),
        "q1_peak_to_peak_deg": float(np.ptp(q1)),
        "q2_mean_error_deg": float(np.mean(q2) - 180.0),
        "q2_peak_to_peak_deg": float(np.ptp(q2)),
        "u_max": float(np.max(np.abs(table["u"]))),
        "finite": bool(all(np.all(np.isfinite(v)) for v in table.values())),
    }


def reproduce_experiment(
    system: System | None = None,
    experiment: Experiment | None = None,
    x0=PAPER_START,
    duration: float = PAPER_DURATION,
    window: float = 5.0,
) -> dict:
    """Run the experiment with and without compensation.

    Returns ``{"compensated": table, "uncompensated": table, "summary": {...}}``
    where the tables hold the columns of :data:`TABLE_COLUMNS`; each case's summary holds its
    :class:`LoopVerdict` under ``"verdict"``, and a case whose pendulum fell, left the interval
    where Md ≻ 0 or is not upright at the end is warned of (:class:`LoopWarning`).
    """
    system = System() if system is None else system
    experiment = Experiment() if experiment is None else experiment
    out: dict = {"summary": {}}
    for name, comp in (("compensated", True), ("uncompensated", False)):
        exp = experiment.replace(compensation=comp)
        table = simulate(system, exp, x0, duration, mode=Loop.SAMPLED, check=False)
        out[name] = table
        out["summary"][name] = summarize(table, float(experiment.qd1), window)
        verdict = loop_verdict(system, table)
        out["summary"][name]["verdict"] = verdict.as_dict()
        for msg in verdict.messages():
            warnings.warn(f"{name}: {msg}", LoopWarning, stacklevel=2)
    out["summary"]["settings"] = {
        "x0": list(map(float, x0)),
        "duration_s": duration,
        "window_s": window,
        "qd1_deg": math.degrees(float(experiment.qd1)),
        "sample_period_s": experiment.sample_period,
        "substeps": experiment.substeps,
        "counts_arm": experiment.counts_arm,
        "counts_pendulum": experiment.counts_pendulum,
        "velocity_estimator": experiment.velocity_estimator.name,
        "observer": experiment.observer.name,
        "torque_limit": float(experiment.torque_limit),
    }
    return out
