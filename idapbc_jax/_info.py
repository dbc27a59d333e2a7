"""Design report: a1..a4, ε, the k3 bound, the admissible q2 interval, and
where the printed paper disagrees with what its own formulas give."""

from __future__ import annotations

import math
from typing import Any

from ._furuta_design import admissibility, admissible_q2_halfwidth, k3_bound_at
from ._params import Dahl, Experiment, Gains, Rig, is_paper_rig

__all__ = ["design_report", "rig_proportions", "PRINTED_PAPER", "PROPORTION_FACTOR"]

PROPORTION_FACTOR = 5.0
"""A rig's dimensionless ratio this many times the paper's (or a fifth of it) is out of proportion."""


def _units(rig: Rig) -> tuple[float, float, float]:
    a2, a4 = float(rig.a2), float(rig.a4)
    return a2, a4, math.sqrt(a2 / a4)


def _ratios(rig: Rig, friction: Dahl, gains: Gains, experiment: Experiment) -> dict[str, float]:
    a2, a4, tau = _units(rig)
    return {
        "torque limit / a4": float(experiment.torque_limit) / a4,
        "fc / a4": float(friction.fc) / a4,
        "fv / sqrt(a2 a4)": float(friction.fv) / math.sqrt(a2 * a4),
        "Ts / tau": experiment.sample_period / tau,
        "k3 / a2": float(gains.k3) / a2,
        "kp / a4": float(gains.kp) / a4,
        "kv / sqrt(a2 a4)": float(gains.kv) / math.sqrt(a2 * a4),
    }


def rig_proportions(rig: Rig, friction: Dahl, gains: Gains, experiment: Experiment) -> dict:
    """The rig's scales (a2 [kg m²], a4 = m2 g lc2 [N m], τ = √(a2/a4) [s]) and the friction,
    torque limit, sample period and gains in them, beside the paper's rig's; a ratio more than
    :data:`PROPORTION_FACTOR` times off the paper's (the sample period and the friction: larger
    only) is flagged,
    with what it means.

    **Returns:** {"inertia", "torque", "time": the scales, "ratios": [{what, value, paper, times,
    out_of_proportion, meaning}]}.
    """
    a2, a4, tau = _units(rig)
    mine = _ratios(rig, friction, gains, experiment)
    paper = _ratios(Rig(), Dahl(), Gains(), Experiment())
    meaning = {
        "torque limit / a4": "the motor's limit against the torque that holds the pendulum",
        "fc / a4": "the arm's Coulomb friction against the pendulum's gravity torque",
        "fv / sqrt(a2 a4)": "the arm's viscous friction in the rig's units",
        "Ts / tau": "samples per time constant of the pendulum: a coarser loop needs gentler gains",
        "k3 / a2": "the gains are out of this rig's scale (idapbc design scales them)",
        "kp / a4": "the gains are out of this rig's scale (idapbc design scales them)",
        "kv / sqrt(a2 a4)": "the gains are out of this rig's scale (idapbc design scales them)",
    }
    rows = []
    for what, v in mine.items():
        times = v / paper[what]
        larger_only = what in ("Ts / tau", "fc / a4", "fv / sqrt(a2 a4)")  # less friction, a finer Ts: no harm
        off = times > PROPORTION_FACTOR or (not larger_only and times < 1 / PROPORTION_FACTOR)
        rows.append(
            {
                "what": what,
                "value": v,
                "paper": paper[what],
                "times": times,
                "out_of_proportion": bool(off),
                "meaning": meaning[what],
            }
        )
    return {"inertia": a2, "torque": a4, "time": tau, "ratios": rows}


# What the paper prints (Appendix and eq. 27), kept only to report the
# discrepancies against the values computed from the parameters.
PRINTED_PAPER: dict[str, Any] = {
    "epsilon_rad": 0.45,
    "epsilon_deg": 25.78,
    "q2_interval_deg": (154.22, 205.78),
    "k3_bound_delta_0.15": 0.1288,
    "a3_over_a2": 1.03,
}


def design_report(rig: Rig, gains: Gains, delta: float = 0.15) -> dict:
    """Everything ``idapbc info`` prints, as plain Python values (JSON-ready).

    The errata compare the printed paper with what its formulas give for ``rig``: "from Table I"
    where ``rig`` is the paper's (:func:`idapbc_jax.is_paper_rig`), "from the configured rig"
    otherwise, whose epsilon is then not compared with the printed one (that is Table I's).
    """
    adm = admissibility(rig, gains, delta)
    half = admissible_q2_halfwidth(rig, gains) if adm.a1_holds else 0.0
    eps = adm.epsilon
    eps_printed = PRINTED_PAPER["epsilon_rad"]
    paper = is_paper_rig(rig)
    source = "Table I" if paper else "the configured rig"
    discrepancies = [
        {
            "what": "potential energy, eq. (27)",
            "printed": "V = a4 cos q2",
            "used": "V = -a4 cos q2",
            "why": "the potential matching equation (10) with the printed Md, Vd holds only for "
            "V = -a4 cos q2, which is also the physics of q2 = pi upright",
        },
        {
            "what": "Lambda in the Appendix",
            "printed": "Lambda = a1 a3 - a2^2 (garbled)",
            "used": "Lambda(q2) = (a1 + a2 sin^2 q2) a2 - a3^2 cos^2 q2 = det M(q2)",
            "why": "gamma1 is a row entry of Md M^-1, which needs the q2-dependent determinant",
        },
        {
            "what": "epsilon, Appendix",
            "printed": f"{eps_printed} rad ({PRINTED_PAPER['epsilon_deg']} deg), "
            f"q2 in ({PRINTED_PAPER['q2_interval_deg'][0]}, {PRINTED_PAPER['q2_interval_deg'][1]}) deg",
            "used": f"{eps:.4f} rad ({math.degrees(eps):.2f} deg) = arccos(sqrt(r1/r2)) from {source}",
            "why": f"the printed k3 > {PRINTED_PAPER['k3_bound_delta_0.15']} (delta = 0.15) agrees with "
            f"the computed epsilon (bound {adm.k3_bound:.4f}), not with 0.45 rad"
            if paper
            else f"the printed values are Table I's; the configured rig's epsilon (k3 bound {adm.k3_bound:.4f}) "
            "is its own, and Table I's (idapbc info without a configured rig) is what the paper misprints",
        },
    ]
    if adm.delta_valid:
        edge = float(k3_bound_at(rig, gains, eps - delta))
        if edge < adm.k3_bound * (1 - 1e-9):
            discrepancies.append(
                {
                    "what": "(A3), Appendix",
                    "printed": f"k3 > {edge:.6g} (the bound at the edge q2 = pi -+ (epsilon - delta))",
                    "used": f"k3 > {adm.k3_bound:.6g} (the largest bound over the interval)",
                    "why": "for these gains the bound is larger inside the interval than at its edge, so the "
                    "printed (A3) would leave Md indefinite there (docs/errata.md)",
                }
            )
    return {
        "a1": float(rig.a1),
        "a2": float(rig.a2),
        "a3": float(rig.a3),
        "a4": float(rig.a4),
        "a3_over_a2": float(rig.a3 / rig.a2),
        "gains": gains.as_dict(),
        "epsilon_rad": eps,
        "epsilon_deg": math.degrees(eps) if math.isfinite(eps) else float("nan"),
        "delta": delta,
        "k3_bound": adm.k3_bound,
        "A1": {"holds": adm.a1_holds, "k1k2": float(gains.k1 * gains.k2), "limit_a3_over_a2": float(rig.a3 / rig.a2)},
        "A3": {"holds": adm.a3_holds, "k3": float(gains.k3), "bound": adm.k3_bound, "delta_valid": adm.delta_valid},
        "guaranteed_q2_interval_rad": list(adm.interval),
        "guaranteed_q2_interval_deg": [math.degrees(v) for v in adm.interval],
        "md_positive_q2_interval_rad": [math.pi - half, math.pi + half],
        "md_positive_q2_interval_deg": [math.degrees(math.pi - half), math.degrees(math.pi + half)],
        "discrepancies": discrepancies,
    }
