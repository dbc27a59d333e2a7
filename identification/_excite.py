"""A torque profile for identifying the Dahl parameters on the rig.

Three phases, each a fraction of the duration, all within the torque limit:

1. presliding (25 %): slow sinusoids of 0.3·fc and 0.6·fc, below breakaway, so the arm only
   deflects the bristles: the position then shows the presliding stiffness σ0;
2. slow reversals (35 %): 1.3·fc and 1.6·fc at 0.4 Hz: sliding with slow velocity reversals,
   where the Dahl transition shows;
3. sliding (40 %): 2.5·fc and 4·fc at 1 Hz (clipped to the limit): fc and fv from sliding at
   several speeds.

Amplitudes ramp in over a quarter period so that no phase starts with a step.
"""

from __future__ import annotations

import math

import numpy as np

from idapbc_jax import ParameterError, sample_count

__all__ = ["excitation_profile", "excitation_warnings", "PHASES"]


PHASES = (
    (0.25, ((0.3, 0.5), (0.6, 0.5))),
    (0.35, ((1.3, 0.4), (1.6, 0.4))),
    (0.40, ((2.5, 1.0), (4.0, 1.0))),
)
"""(fraction of the duration, ((amplitude / fc, frequency [Hz]), ...)) of the three phases."""


def excitation_warnings(duration: float, fc: float, torque_limit: float) -> list[str]:
    """What makes a profile of these settings unable to show presliding and sliding."""
    out = []
    if 1.3 * fc >= torque_limit:
        out.append(
            f"fc = {fc:g} N m against the torque limit {torque_limit:g} N m: the sliding phases (1.3 to 4 fc) are "
            "clipped below breakaway, so the profile cannot make the joint slide"
        )
    elif 4.0 * fc > torque_limit:
        out.append(f"the fastest sliding phase (4 fc = {4 * fc:g} N m) is clipped at the limit {torque_limit:g} N m")
    if 0.6 * fc >= torque_limit:
        out.append("even the presliding phase exceeds the torque limit")
    need = max(len(parts) / (frac * min(f for _, f in parts)) for frac, parts in PHASES)
    if duration < need:
        out.append(
            f"--duration {duration:g} s is too short for one full period of every phase (needs >= {need:g} s): "
            "the presliding and slow-reversal phases are cut"
        )
    return out


def excitation_profile(duration: float, ts: float = 2.5e-3, fc: float = 0.745, torque_limit: float = 4.0):
    """(t, u): samples every ``ts`` over ``duration`` seconds, |u| <= torque_limit."""
    if not (math.isfinite(duration) and duration > 0):
        raise ParameterError(f"duration must be a positive number of seconds, got {duration}")
    if not (math.isfinite(ts) and 0 < ts < duration):
        raise ParameterError(f"the sample period must be positive and shorter than the duration, got {ts}")
    n = sample_count(duration, ts)
    t = np.arange(n) * ts
    u = np.zeros(n)
    start = 0.0
    for frac, parts in PHASES:
        seg = frac * duration / len(parts)
        for amp, freq in parts:
            lo, hi = start, start + seg
            m = (t >= lo) & (t < hi)
            tau = t[m] - lo
            ramp = np.clip(tau * 4 * freq, 0, 1)
            u[m] = amp * fc * ramp * np.sin(2 * np.pi * freq * tau)
            start = hi
    return t, np.clip(u, -torque_limit, torque_limit)
