"""Gains for rigs drawn at random: does ``tuning.design_gains`` stabilise them, and does an
independent twin agree?

Rigs are drawn here, with numpy alone (nothing of the package): around the paper's rig and the
common desktop rig (arm 85 mm / 95 g, pendulum 129 mm / 24 g), each mass and length log-uniform
over a decade, the inertias those of rods with a random spread, Ts log-uniform in 1–10 ms, encoders
from 1024 to 655 360 counts/rev, a torque limit of 3–10 times the rig's gravity torque m2 g lc2, and
a plant friction at the rig's scale (fc 0.1–1.3 of that torque, the paper's rig has 1.28; fv and σ0
in proportion). Each rig gets ``design_gains`` (its own sampled twin decides the status), and the
designed gains are then run in the numba twin of ``benchmarks/numba_model.py`` (scalar loops
written apart from the JAX code) from the design's box corners and random starts of the box.

    python -m benchmarks.design_rigs [--rigs 40] [--seed 2026]

Prints one row per rig and a summary: stabilised designs, the independent twin's verdict on them,
whether every design that failed said so, how its unconverged starts failed (fell, or stayed up
without settling) and what the design's suggestion reaches (the filtered velocity estimator, or a
box half as wide).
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


def independent_fraction(
    case: dict,
    gains: dict,
    box: dict,
    duration: float,
    qd1: float,
    n_random: int = 24,
    angle_tol: float = math.radians(3),
    rate_tol: float = 0.5,
) -> float:
    """The converged fraction of the box's corners and ``n_random`` starts in the numba twin:
    at the end, |q1 − qd1| and |q2 − π| under ``angle_tol`` [rad], both rates under ``rate_tol``
    [rad/s] (the design's own tolerance, which it reports)."""
    import idapbc_jax as ij
    from benchmarks.numba_model import pack, rollout_batch

    system = ij.System(rig=ij.Rig(**case["rig"]), friction=ij.Dahl(**case["friction"]), gains=ij.Gains(**gains))
    ts = case["sample_period"]
    substeps = max(1, int(math.ceil(ts / 1e-4)))
    exp = ij.Experiment(
        sample_period=ts,
        substeps=substeps,
        counts_arm=case["counts"],
        counts_pendulum=case["counts"],
        torque_limit=case["torque_limit"],
        qd1=qd1,
    )
    a1, a2, a3, _ = inertia_constants(case["rig"])
    rng = np.random.default_rng(7)
    (q2lo, q2hi), (wlo, whi) = box["q2"], box["dq2"]
    q2s = np.concatenate([[q2lo, q2lo, q2hi, q2hi], rng.uniform(q2lo, q2hi, n_random)])
    w2s = np.concatenate([[wlo, whi, wlo, whi], rng.uniform(wlo, whi, n_random)])
    c = np.cos(q2s)
    x0 = np.column_stack([np.full_like(q2s, qd1), q2s, a3 * c * w2s, a2 * w2s, np.zeros_like(q2s), np.zeros_like(q2s)])
    final = rollout_batch(pack(system, exp), x0, int(round(duration / ts)), substeps, 0)
    q2 = final[:, 1]
    s, c = np.sin(q2), np.cos(q2)
    m11, m12 = a1 + a2 * s**2, a3 * c
    det = m11 * a2 - m12**2
    dq1 = (a2 * final[:, 2] - m12 * final[:, 3]) / det
    dq2 = (-m12 * final[:, 2] + m11 * final[:, 3]) / det
    e2 = np.remainder(q2, 2 * math.pi) - math.pi
    ok = (np.abs(final[:, 0] - qd1) < angle_tol) & (np.abs(e2) < angle_tol)
    ok &= (np.abs(dq1) < rate_tol) & (np.abs(dq2) < rate_tol) & np.all(np.isfinite(final), axis=1)
    return float(np.mean(ok))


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


def run_case(case: dict) -> dict:
    from tuning import design_gains

    system, exp = case_system(case)
    t0 = time.perf_counter()
    d = design_gains(system.rig, exp, system)
    seconds = time.perf_counter() - t0
    tol = d.tolerance
    ind = independent_fraction(
        case, d.gains.as_dict(), d.box, d.duration + 4.0, float(exp.qd1), 24, tol.angle, tol.velocity
    )
    return {
        "status": d.status,
        "fraction": d.converged_fraction,
        "independent": ind,
        "candidates": len(d.tried),
        "warned": bool(d.warnings),
        "fell": d.fell,
        "unsettled": d.unsettled,
        "suggested": None if d.suggestion is None else d.suggestion["converged_fraction"],
        "suggested_what": None if d.suggestion is None else d.suggestion["what"],
        "gains": d.gains.as_dict(),
        "seconds": seconds,
    }


def main(argv=None) -> dict:
    ap = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    ap.add_argument("--rigs", type=int, default=40)
    ap.add_argument("--seed", type=int, default=2026)
    args = ap.parse_args(argv)
    import jax

    jax.config.update("jax_enable_x64", True)
    rows = []
    print(
        f"{'#':>3} {'base':>8} {'a4 [N m]':>9} {'Ts [ms]':>7} {'counts':>7} {'status':>10} {'own':>5} {'numba':>5} {'cand':>4}"
        f" {'fell':>4} {'up':>4} {'suggested':>12}"
    )
    for i, case in enumerate(draw_rigs(args.rigs, args.seed)):
        r = run_case(case)
        rows.append(r)
        a4 = inertia_constants(case["rig"])[3]
        print(
            f"{i:>3} {case['base']:>8} {a4:>9.3g} {1e3 * case['sample_period']:>7.2f} {case['counts']:>7} "
            f"{r['status']:>10} {r['fraction']:>5.2f} {r['independent']:>5.2f} {r['candidates']:>4}"
            f" {r['fell']:>4} {r['unsettled']:>4} {'' if r['suggested'] is None else r['suggested_what'] + ' ' + format(r['suggested'], '.2f'):>12}",
            flush=True,
        )
    stab = [r for r in rows if r["status"] == "stabilised"]
    summary = {
        "rigs": len(rows),
        "stabilised": len(stab),
        "independent_all_converged": sum(r["independent"] == 1.0 for r in stab),
        "independent_mean_on_stabilised": float(np.mean([r["independent"] for r in stab])) if stab else float("nan"),
        "not_stabilised_and_warned": sum(r["warned"] for r in rows if r["status"] != "stabilised"),
        "not_stabilised": len(rows) - len(stab),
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
