"""Standard errors, correlations and identifiability of a fit, from its residuals and Jacobian.

Gauss–Newton at the optimum, with J the Jacobian of the residuals with respect to every free
parameter (the per-window states too, so that the global standard errors account for them):

- **plain**: Cov(θ) = s² (JᵀJ)⁻¹, s² = SSR/(N − p), the residual variance (a model that does not
  reach the noise scales its standard errors up by it);
- **sandwich** (cluster-robust over windows, or over blocks of a single simulation):
  (JᵀJ)⁻¹ (Σ_b g_b g_bᵀ) (JᵀJ)⁻¹ · B/(B − 1), g_b = J_bᵀ r_b the score of cluster b: within a
  window the residuals are correlated (model error, quantisation), which the plain formula ignores.

Each parameter's variance is the larger of the two (:attr:`Uncertainty.method` says which), its
correlations the sandwich's. Neither sees the bias of the integrator, which a model that does not
reach the noise often has: the **integrator's shift**, the Gauss–Newton step to the optimum of the
same residuals simulated with twice the sub-steps, δ = −(JᵀJ)⁻¹Jᵀ(r₂ₓ − r), estimates it (a
fourth-order integrator leaves 1/16 of its error at twice the sub-steps), and is added in
quadrature: std² = max(plain, sandwich) + δ². Standard errors of positive parameters are value ×
std of their logarithm.
"""

from __future__ import annotations

import math
from dataclasses import dataclass

import numpy as np

from ._models import NONNEGATIVE

__all__ = ["Uncertainty", "covariance", "identifiability"]


@dataclass(frozen=True)
class Uncertainty:
    """The uncertainty of the first ``ng`` components of θ.

    **Fields:** ``std`` (ng,) standard errors in θ's units (of the logarithm for positive
    parameters); ``correlation`` (ng, ng); ``method`` per component, 'plain' or 'sandwich' (the
    larger variance); ``s2``, the residual variance SSR/(N − p); ``clusters``, B; ``shift``
    (ng,), the integrator's shift in θ's units (None where not estimated), included in ``std``.
    """

    std: np.ndarray
    correlation: np.ndarray
    method: tuple[str, ...]
    s2: float
    clusters: int
    shift: np.ndarray | None = None

    def as_dict(self, names) -> dict:
        """For result.json: which estimate each standard error is, and the residual variance."""
        return {
            "method": dict(zip(names, self.method)),
            "methods": {
                "plain": "s^2 (J^T J)^-1, s^2 = SSR/(N - p): scaled by the residual variance",
                "sandwich": "cluster-robust (J^T J)^-1 (sum_b g_b g_b^T) (J^T J)^-1 B/(B-1) over the windows",
            },
            "residual_variance": self.s2,
            "clusters": self.clusters,
            "integrator_shift": None if self.shift is None else dict(zip(names, (float(v) for v in self.shift))),
            "integrator_shift_is": "the Gauss-Newton step to the optimum at twice the sub-steps, in the fitted "
            "coordinates (log of positive parameters), added in quadrature to each standard error",
        }


def covariance(
    J: np.ndarray, r: np.ndarray, clusters: np.ndarray, ng: int, r_fine: np.ndarray | None = None
) -> Uncertainty:
    """The uncertainty of θ[:ng] at a least-squares optimum.

    **Arguments:** ``J`` (N, p) the Jacobian of the residuals ``r`` (N,); ``clusters`` (N,) the
    cluster index of each residual (0 … B−1); ``ng``, the leading components to report;
    ``r_fine``, the same residuals simulated with twice the sub-steps (the integrator's shift),
    or None.

    **Returns:** an :class:`Uncertainty` (see the module docstring for the equations).
    """
    J, r = np.asarray(J, dtype=float), np.asarray(r, dtype=float)
    N, p = J.shape
    s2 = float(r @ r) / max(N - p, 1)
    JtJ = J.T @ J
    try:
        a_inv = np.linalg.inv(JtJ)
    except np.linalg.LinAlgError:
        a_inv = np.linalg.pinv(JtJ)
    cov = s2 * a_inv
    ids = np.asarray(clusters, dtype=int)
    nb = int(ids.max()) + 1
    scores = np.zeros((nb, p))
    np.add.at(scores, ids, J * r[:, None])
    cov_s = a_inv @ (scores.T @ scores) @ a_inv * (nb / max(nb - 1, 1))
    plain = np.clip(np.diag(cov[:ng, :ng]), 0, None)
    sand = np.clip(np.diag(cov_s[:ng, :ng]), 0, None)
    var = np.maximum(plain, sand)
    sd_s = np.sqrt(sand)
    with np.errstate(invalid="ignore", divide="ignore"):
        denom = np.outer(sd_s, sd_s)
        corr = np.where(denom > 0, cov_s[:ng, :ng] / np.where(denom > 0, denom, 1.0), 0.0)
    method = tuple("plain" if a > b else "sandwich" for a, b in zip(plain, sand))
    shift = None
    if r_fine is not None:
        d = np.asarray(r_fine, dtype=float) - r
        if np.all(np.isfinite(d)):
            shift = -(a_inv @ (J.T @ d))[:ng]
            var = var + shift**2
    return Uncertainty(np.sqrt(var), corr, method, s2, nb, shift)


def identifiability(
    names,
    values: dict[str, float],
    std: dict[str, float],
    max_rel_std: float,
    resolution: float = 0.0,
    presliding: float = math.nan,
) -> tuple[dict[str, bool], list[str]]:
    """Which fitted parameters the log determines, and why not the others.

    A parameter is flagged when its standard error is not a positive finite number, or when its
    relative standard error exceeds ``max_rel_std`` (the offset is judged by its standard error
    alone); σ0 also when the ``presliding`` displacement fc/σ0 is below twice the readings'
    ``resolution`` (the encoder cannot show presliding).

    **Returns:** ({name: identifiable}, the warnings in words).
    """
    ident: dict[str, bool] = {}
    warnings: list[str] = []
    for k in names:
        if not (math.isfinite(std[k]) and std[k] > 0):
            warnings.append(
                f"{k}: the standard error is {std[k]:.3g}; the residuals do not respond to it as a "
                "well-posed fit would (ill-conditioned or degenerate), so its uncertainty is unknown"
            )
            ident[k] = False
            continue
        rel = abs(std[k] / values[k]) if values[k] != 0 else math.inf
        ok = k == "offset" or k in NONNEGATIVE or rel <= max_rel_std  # may be 0: judged by their standard errors alone
        if not ok:
            how = (
                f"relative standard error {100 * rel:.0f} %"
                if rel < 1e3
                else f"standard error {rel:.2g} times its value"
            )
            warnings.append(f"{k} is practically unidentifiable from this log: {how}")
        ident[k] = ok
    if "sigma0" in names and resolution > 0:
        disp = presliding
        if math.isfinite(disp) and disp < 2 * resolution:
            if ident.get("sigma0", True):
                warnings.append(
                    f"sigma0 is not identifiable: the presliding displacement fc/sigma0 = {disp:.3g} is below "
                    f"twice the resolution {resolution:.3g} of the readings (they cannot show presliding)"
                )
            ident["sigma0"] = False
    return ident, warnings
