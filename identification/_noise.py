"""The measurement noise of a log's position readings, measured from the log itself.

Two kinds of readings are told apart:

- **on a grid** (a quantising encoder, no added noise): every step between readings is a whole
  multiple of one step Δ. The reading error is then uniform on ±Δ/2, of standard deviation
  Δ/√12;
- **off any grid** (noise on top of, or instead of, quantisation): the white-noise level σ is
  estimated from the m-th differences of the readings. A smooth trajectory sampled fast
  contributes almost nothing to them, while white noise of std σ gives a difference of std
  σ·√C(2m, m); the median absolute deviation makes the estimate robust to the few samples
  where the motion is not smooth (stick-slip, impacts)::

      σ̂ = min over m of  MAD(Δᵐ y) / 0.6745 / √C(2m, m),    m = 3 … 6

  (the minimum because leakage of the motion only ever adds to a difference).

:class:`MeasurementNoise` carries the result: ``std`` weights the fit's residuals, and
``resolution`` is the smallest displacement the readings can show, against which presliding
(fc/σ0) is judged.
"""

from __future__ import annotations

import math
from typing import NamedTuple

import numpy as np

from idapbc_jax import ParameterError

__all__ = ["MeasurementNoise", "measurement_noise", "NOISE_KINDS"]

NOISE_KINDS = ("grid", "white", "given")
"""How a noise level was found: readings on a grid, white noise estimated, or given (``--noise``)."""

_GRID_TOLERANCE = 1e-3
"""A step lies on the grid when it is within this fraction of Δ from a whole multiple of Δ."""


class MeasurementNoise(NamedTuple):
    """The reading error of one position column.

    **Fields:** ``kind`` (one of :data:`NOISE_KINDS`); ``step`` Δ, the grid step (0 when the
    readings lie on no grid); ``sigma``, the white-noise std (0 on a grid); both in the log's
    position units.
    """

    kind: str
    step: float
    sigma: float

    @property
    def std(self) -> float:
        """Standard deviation of one reading's error: √(Δ²/12 + σ²)."""
        return math.sqrt(self.step**2 / 12 + self.sigma**2)

    @property
    def resolution(self) -> float:
        """The smallest displacement the readings show: Δ on a grid, else 2σ."""
        return self.step if self.step > 0 else 2 * self.sigma

    def as_dict(self) -> dict[str, float | str]:
        return {"kind": self.kind, "step": self.step, "sigma": self.sigma, "std": self.std}


def _grid_step(y: np.ndarray) -> float:
    """Δ if (nearly) every step between readings is a whole multiple of the smallest one, else 0."""
    d = np.abs(np.diff(y))
    span = float(np.ptp(y))
    if span <= 0:
        return 0.0
    moved = d[d > 1e-12 * max(span, np.abs(y).max())]
    if moved.size < 10:
        return 0.0
    step = float(moved.min())
    ratio = moved / step
    off = np.abs(ratio - np.round(ratio))
    # a reading off the grid shows as steps that are not multiples; allow rounding of the stored value
    return step if np.mean(off < _GRID_TOLERANCE + 1e-9 * ratio) >= 0.99 else 0.0


def _white_sigma(y: np.ndarray) -> float:
    best = math.inf
    for m in range(3, 7):
        d = np.diff(y, n=m)
        if d.size < 20:
            continue
        mad = float(np.median(np.abs(d - np.median(d))))
        best = min(best, mad / 0.6745 / math.sqrt(math.comb(2 * m, m)))
    return best if math.isfinite(best) else 0.0


def measurement_noise(y: np.ndarray, given: float | None = None) -> MeasurementNoise:
    """The reading error of positions ``y`` (N,) (see the module docstring).

    **Arguments:** ``y``, one position column; ``given``, a std to use instead (``--noise``).

    **Returns:** a :class:`MeasurementNoise`. Readings that never move give a std of 0; the fit
    then falls back to a fraction of the span and says so.
    """
    y = np.asarray(y, dtype=float).ravel()
    if given is not None:
        if not (math.isfinite(given) and given > 0):
            raise ParameterError(f"the noise level must be a positive number, got {given}")
        return MeasurementNoise("given", 0.0, float(given))
    step = _grid_step(y)
    if step > 0:
        return MeasurementNoise("grid", step, 0.0)
    return MeasurementNoise("white", 0.0, _white_sigma(y))
