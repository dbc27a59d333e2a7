"""Gains for rigs drawn at random: does ``tuning.design_gains`` stabilise them, and does an
independent twin agree?

Rigs are drawn here, with numpy alone (nothing of the package): around the paper's rig and the
common desktop rig (arm 85 mm / 95 g, pendulum 129 mm / 24 g), each mass and length log-uniform
over a decade, the inertias those of rods with a random spread, Ts log-uniform in 1–10 ms, encoders
from 1024 to 655 360 counts/rev, a torque limit of 3–10 times the rig's gravity torque m2 g lc2, and
a plant friction at the rig's scale (fc 0.1–1.3 of that torque, the paper's rig has 1.28; fv and σ0
in proportion). Each rig gets ``design_gains`` (its own sampled twin decides the status), and the
designed gains, with the velocity estimate the design chose, are then run in the numba twin of
``benchmarks/numba_model.py`` (scalar loops written apart from the JAX code) from the design's box
corners and 48 random starts of the box, and judged by the design's criterion (inside the
tolerance for a whole window) and, stricter, over the last window of the run.

    python -m benchmarks.design_rigs [--rigs 40] [--seed 2026] [--baseline] [--only 0,6,16]

Prints one row per rig and a summary: stabilised designs (as configured, or with the filter or
the half box the design adopted), the independent twin's verdict on them, whether every design
that failed said so, how its unconverged starts failed (fell, or stayed up without settling) and
what the design's searches reached (the filtered velocity estimator, or a box half as wide).
``--baseline`` runs the design as it was before it adopted those searches, judged by the sweep's
1 s window, and without the wide search over all five gains.
"""

from __future__ import annotations

import argparse
import math
import time

import numpy as np

G = 9.81
BASES = {
    "paper": {"l1": 0.252, "m1": 1.636, "l2": 0.366, "m2": 0.336},
    "desktop": {"l1": 0.085, "m1": 0.095, "l2": 0.129, "m2": 0.024},
}
COUNTS = (1024, 2048, 4096, 8192, 65536, 655360)
N_RANDOM = 48
"""Random starts of the box the numba twin judges a design on, beside its four corners (as many
as the design checks: 4 corners of 28 starts would weigh the hardest starts twice as much)."""


def draw_rigs(n: int, seed: int) -> list[dict]:
    """``n`` rigs as plain dicts (SI): rig, friction, sample period, encoders, torque limit."""
    rng = np.random.default_rng(seed)

    def lu(lo, hi):
        return float(np.exp(rng.uniform(np.log(lo), np.log(hi))))

    rigs = []
    for i in range(n):
        base = BASES["paper" if i % 2 == 0 else "desktop"]
        l1, m1 = base["l1"] * lu(1 / math.sqrt(10), math.sqrt(10)), base["m1"] * lu(1 / math.sqrt(10), math.sqrt(10))
        l2, m2 = base["l2"] * lu(1 / math.sqrt(10), math.sqrt(10)), base["m2"] * lu(1 / math.sqrt(10), math.sqrt(10))
        lc1, lc2 = l1 * rng.uniform(0.1, 0.5), l2 * rng.uniform(0.35, 0.5)
        rig = {
            "l1": l1,
            "m1": m1,
            "lc1": lc1,
            "I1": m1 * l1**2 / 12 * lu(0.5, 2.0),
            "l2": l2,
            "m2": m2,
            "lc2": lc2,
            "I2": m2 * l2**2 / 12 * lu(0.5, 2.0),
            "g": G,
        }
        a2, a4 = rig["I2"] + m2 * lc2**2, m2 * G * lc2
        fc = a4 * lu(0.1, 1.3)
        rigs.append(
            {
                "base": "paper" if i % 2 == 0 else "desktop",
                "rig": rig,
                "friction": {"sigma0": fc * lu(1000.0, 10000.0), "fc": fc, "fv": math.sqrt(a2 * a4) * lu(0.2, 1.6)},
                "sample_period": lu(1e-3, 1e-2),
                "counts": int(rng.choice(COUNTS)),
                "torque_limit": a4 * lu(3.0, 10.0),
            }
        )
    return rigs


def inertia_constants(rig: dict) -> tuple[float, float, float, float]:
    """a1..a4 of the rig, written out here (eq. 28)."""
    a1 = rig["I1"] + rig["m1"] * rig["lc1"] ** 2 + rig["m2"] * rig["l1"] ** 2
    a2 = rig["I2"] + rig["m2"] * rig["lc2"] ** 2
    return a1, a2, rig["m2"] * rig["l1"] * rig["lc2"], rig["m2"] * rig["g"] * rig["lc2"]


def independent_fractions(
    case: dict,
    gains: dict,
    box: dict,
    duration: float,
    qd1: float,
    n_random: int = 24,
    angle_tol: float = math.radians(3),
    rate_tol: float = 0.5,
    experiment_settings: dict | None = None,
    window: float = 0.0,
) -> tuple[float, float]:
    """The converged fractions of the box's corners and ``n_random`` starts in the numba twin,
    one rollout each: |q1 − qd1| and |q2 − π| under ``angle_tol`` [rad], both rates under
    ``rate_tol`` [rad/s] (the design's own tolerance, which it reports), (for a whole ``window``
    [s] at some time of the run (the design's criterion; at the end where ``window`` is 0), and
    over the last ``window`` of the run: a limit cycle can pass through the tolerance for a window
    and leave it again). ``experiment_settings``: the design's own (its filtered velocity
    estimate, where it adopted one)."""
    import idapbc_jax as ij
    from benchmarks.numba_model import pack, rollout_tail_batch
    from idapbc_jax.io import experiment_with

    system = ij.System(rig=ij.Rig(**case["rig"]), friction=ij.Dahl(**case["friction"]), gains=ij.Gains(**gains))
    ts = case["sample_period"]
    substeps = max(1, int(math.ceil(ts / 1e-4)))
    exp = experiment_with(
        ij.Experiment(
            sample_period=ts,
            substeps=substeps,
            counts_arm=case["counts"],
            counts_pendulum=case["counts"],
            torque_limit=case["torque_limit"],
            qd1=qd1,
        ),
        experiment_settings or {},
    )
    _, a2, a3, _ = inertia_constants(case["rig"])
    rng = np.random.default_rng(7)
    (q2lo, q2hi), (wlo, whi) = box["q2"], box["dq2"]
    q2s = np.concatenate([[q2lo, q2lo, q2hi, q2hi], rng.uniform(q2lo, q2hi, n_random)])
    w2s = np.concatenate([[wlo, whi, wlo, whi], rng.uniform(wlo, whi, n_random)])
    c = np.cos(q2s)
    x0 = np.column_stack([np.full_like(q2s, qd1), q2s, a3 * c * w2s, a2 * w2s, np.zeros_like(q2s), np.zeros_like(q2s)])
    tail = max(1, int(round(window / ts))) if window > 0 else 1
    final, err, run = rollout_tail_batch(
        pack(system, exp), x0, int(round(duration / ts)), substeps, 0, tail, angle_tol, rate_tol
    )
    finite = np.all(np.isfinite(err), axis=1) & np.all(np.isfinite(final), axis=1)  # NaN stays NaN to the end
    last = (err[:, 0] < angle_tol) & (err[:, 1] < angle_tol) & (err[:, 2] < rate_tol) & (err[:, 3] < rate_tol)
    return float(np.mean((run >= tail) & finite)), float(np.mean(last & finite))


def judge_design(case: dict, design, qd1: float, n_random: int = N_RANDOM) -> tuple[float, float]:
    """:func:`independent_fractions` of a ``tuning.GainDesign`` of ``case``: its gains, box,
    tolerance, window and velocity estimate, run 4 s longer than its check."""
    tol = design.tolerance
    return independent_fractions(
        case,
        design.gains.as_dict(),
        design.box,
        design.duration + 4.0,
        qd1,
        n_random,
        tol.angle,
        tol.velocity,
        design.experiment_settings,
        window=tol.window,
    )


def case_system(case: dict):
    """(the drawn rig's ``idapbc_jax.System``, with its friction; its ``Experiment``: sample period,
    encoders, torque limit), as ``idapbc design`` gets them from the rig's config."""
    import idapbc_jax as ij

    rig = ij.Rig(**case["rig"])
    exp = ij.Experiment(
        sample_period=case["sample_period"],
        counts_arm=case["counts"],
        counts_pendulum=case["counts"],
        torque_limit=case["torque_limit"],
    )
    return ij.System(rig=rig, friction=ij.Dahl(**case["friction"])), exp


def run_case(case: dict, baseline: bool = False) -> dict:
    """``design_gains`` on the drawn rig, and its gains judged in the numba twin; ``baseline``:
    the design as it was before it adopted its searches (judged by the sweep's 1 s window, with
    the filter's and the half box's searches only reported)."""
    from tuning import DesignSettings, design_gains, natural_units
    from tuning._design import rig_tolerance

    system, exp = case_system(case)
    settings = DesignSettings()
    if baseline:
        settings = DesignSettings(
            adopt=False, tolerance=rig_tolerance(natural_units(system.rig), exp), wide_candidates=0
        )
    t0 = time.perf_counter()
    d = design_gains(system.rig, exp, system, settings)
    seconds = time.perf_counter() - t0
    ind, last = judge_design(case, d, float(exp.qd1), N_RANDOM)
    return {
        "independent_last_window": last,
        "status": d.status,
        "adopted": d.adopted,
        "configured": d.converged_fraction if d.configured_fraction is None else d.configured_fraction,
        "fraction": d.converged_fraction,
        "independent": ind,
        "candidates": len(d.tried),
        "warned": bool(d.warnings),
        "fell": d.fell,
        "unsettled": d.unsettled,
        "suggested": None if d.suggestion is None else d.suggestion["converged_fraction"],
        "suggested_what": None if d.suggestion is None else d.suggestion["what"],
        "ideal_encoders": d.ideal_encoder_fraction,
        "wide": None if d.wide_search is None else d.wide_search["converged_fraction"],
        "gains": d.gains.as_dict(),
        "seconds": seconds,
    }


def _indices(text: str) -> set[int]:
    """``--only``'s rig indices, or argparse's one-line refusal."""
    try:
        found = {int(k) for k in text.split(",")}
    except ValueError:
        raise argparse.ArgumentTypeError(f"expected comma-separated rig indices, got {text!r}") from None
    if min(found) < 0:
        raise argparse.ArgumentTypeError(f"rig indices start at 0, got {text!r}")
    return found


def main(argv=None) -> dict:
    ap = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    ap.add_argument("--rigs", type=int, default=40)
    ap.add_argument("--seed", type=int, default=2026)
    ap.add_argument(
        "--baseline", action="store_true", help="the earlier design: the sweep's 1 s window, no adopted search"
    )
    ap.add_argument("--only", type=_indices, help="comma-separated indices of the drawn rigs to run (default: all)")
    args = ap.parse_args(argv)
    import jax

    jax.config.update("jax_enable_x64", True)
    rows = []
    print(
        f"{'#':>3} {'base':>8} {'a4 [N m]':>9} {'Ts [ms]':>7} {'counts':>7} {'status':>10} {'own':>5} {'numba':>5} {'last':>5} {'cand':>4}"
        f" {'fell':>4} {'up':>4} {'suggested':>12} {'adopted':>7} {'config':>6} {'ideal':>5} {'wide':>5}"
    )
    only = args.only
    for i, case in enumerate(draw_rigs(args.rigs, args.seed)):
        if only is not None and i not in only:
            continue
        r = run_case(case, args.baseline)
        rows.append(r)
        a4 = inertia_constants(case["rig"])[3]
        print(
            f"{i:>3} {case['base']:>8} {a4:>9.3g} {1e3 * case['sample_period']:>7.2f} {case['counts']:>7} "
            f"{r['status']:>10} {r['fraction']:>5.2f} {r['independent']:>5.2f} {r['independent_last_window']:>5.2f} {r['candidates']:>4}"
            f" {r['fell']:>4} {r['unsettled']:>4} {'' if r['suggested'] is None else r['suggested_what'] + ' ' + format(r['suggested'], '.2f'):>12}"
            f" {r['adopted'] or '':>7} {r['configured']:>6.2f} {'' if r['ideal_encoders'] is None else format(r['ideal_encoders'], '.2f'):>5}"
            f" {'' if r['wide'] is None else format(r['wide'], '.2f'):>5}",
            flush=True,
        )
    stab = [r for r in rows if r["status"] == "stabilised"]
    summary = {
        "rigs": len(rows),
        "stabilised": len(stab),
        "stabilised_as_configured": sum(r["adopted"] is None for r in stab),
        "stabilised_with_the_filter_adopted": sum(r["adopted"] == "filter" for r in stab),
        "stabilised_on_the_half_box_adopted": sum(r["adopted"] == "box" for r in stab),
        "stabilised_with_the_wide_search_adopted": sum(r["adopted"] == "gains" for r in stab),
        "independent_at_least_0.9": sum(r["independent"] >= 0.9 for r in stab),
        "independent_all_converged": sum(r["independent"] == 1.0 for r in stab),
        "independent_last_window_at_least_0.9": sum(r["independent_last_window"] >= 0.9 for r in stab),
        "independent_mean_on_stabilised": float(np.mean([r["independent"] for r in stab])) if stab else float("nan"),
        "not_stabilised_and_warned": sum(r["warned"] for r in rows if r["status"] != "stabilised"),
        "not_stabilised": len(rows) - len(stab),
        "not_stabilised_that_ideal_encoders_stabilise": sum((r["ideal_encoders"] or 0) >= 0.9 for r in rows),
        "stabilised_with_the_suggested_filter": sum(
            (r["suggested"] or 0) >= 0.9 for r in rows if r["suggested_what"] == "filter"
        ),
        "holding_the_suggested_half_box": sum(
            (r["suggested"] or 0) >= 0.9 for r in rows if r["suggested_what"] == "box"
        ),
        "seconds_per_rig": float(np.mean([r["seconds"] for r in rows])),
    }
    print(summary)
    return summary


if __name__ == "__main__":
    main()
