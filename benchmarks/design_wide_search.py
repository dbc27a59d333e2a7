"""A wider search than ``tuning.design_gains``'s on the random rigs it does not stabilise: does
another k1·k2, another split of k1 and k2, a larger k3 or other kp and kv reach them?

For each rig of ``benchmarks/design_rigs.py``'s draw whose arm is light (a1/a2 < 0.4) or which
samples slowly for its pendulum (Ts/τ ≥ 0.059), after the design itself: 60 candidates, k1·k2
× (1, 0.5, 1.6, 0.25) of the design's (kept below (A1)'s a3/a2), k1/k2 in (1, 3, 1/3, 10, 0.1),
k3 at least (1.5, 5, 20) times (A3)'s bound, each admissible on the design's whole check box; then,
for the three best, kp and kv × 0.25 or 4 (8 pairs each). Each candidate is run in the sampled
twin from the design's own check box and judged by its tolerance, as the design judges its own.

    python -m benchmarks.design_wide_search [--rigs 40] [--seed 2026] [--only 3,17,20]

Prints one JSON line per rig: the design's status and converged fraction, and the best candidate
(k1k2 factor, k1/k2, k3 margin, kp factor, kv factor) with its converged fraction.
"""

from __future__ import annotations

import argparse
import itertools
import json
import math
import time

import numpy as np

PRODUCTS = (1.0, 0.5, 1.6, 0.25)
SPLITS = (1.0, 3.0, 1 / 3, 10.0, 0.1)
K3_MARGINS = (1.5, 5.0, 20.0)
KP_KV = ((0.25, 1), (4, 1), (1, 0.25), (1, 4), (4, 4), (0.25, 0.25), (4, 0.25), (0.25, 4))


def search(case: dict) -> dict:
    import idapbc_jax as ij
    from benchmarks.design_rigs import case_system
    from idapbc_jax.doa import sweep
    from tuning import PAPER_SCALED, DesignSettings, design_gains, natural_units
    from tuning._design import _PAPER_A1_RATIO, _delta, check_fidelity, check_starts  # the design's own

    system, exp = case_system(case)
    rig = system.rig
    t0 = time.perf_counter()
    d = design_gains(rig, exp, system)
    t_design = time.perf_counter() - t0
    units, settings = natural_units(rig), DesignSettings()
    check = check_fidelity(exp, units).apply(exp.replace(noise_arm=0.0, noise_pendulum=0.0, sample_jitter=0.0))
    starts = check_starts(d.box, float(exp.qd1), settings, check)
    w = d.box["q2"][1] - math.pi
    k12_sq = _PAPER_A1_RATIO * float(rig.a3 / rig.a2)

    def converged(pf, r, km, fp, fv):
        prod = k12_sq * pf
        if prod >= 0.95 * float(rig.a3 / rig.a2):  # (A1) with a margin
            return None
        scaled = {**PAPER_SCALED, "k1": math.sqrt(prod * r), "k2": math.sqrt(prod / r)}
        scaled.update(kp=PAPER_SCALED["kp"] * fp, kv=PAPER_SCALED["kv"] * fv)
        g = units.unscaled(scaled)
        adm = ij.admissibility(rig, g, _delta(rig, g, None))  # the design's δ
        if not adm.delta_valid:
            return None
        g = g.replace(k3=max(float(g.k3), km * adm.k3_bound))
        if ij.admissible_q2_halfwidth(rig, g) < w:  # Md ≻ 0 over the whole box
            return None
        return float(np.mean(sweep(system.replace(gains=g), check, starts, d.duration, d.tolerance).converged))

    t0 = time.perf_counter()
    found = []
    for pf, r, km in itertools.product(PRODUCTS, SPLITS, K3_MARGINS):
        f = converged(pf, r, km, 1.0, 1.0)
        if f is not None:
            found.append(((pf, r, km, 1.0, 1.0), f))
    found.sort(key=lambda x: -x[1])
    for (pf, r, km, _, _), _f in found[:3]:
        for fp, fv in KP_KV:
            f = converged(pf, r, km, fp, fv)
            if f is not None:
                found.append(((pf, r, km, fp, fv), f))
    found.sort(key=lambda x: -x[1])
    return {
        "status": d.status,
        "design": d.converged_fraction,
        "best": found[0] if found else None,
        "candidates": len(found),
        "seconds_design": round(t_design, 1),
        "seconds_search": round(time.perf_counter() - t0, 1),
    }


def main(argv=None) -> list[dict]:
    ap = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    ap.add_argument("--rigs", type=int, default=40)
    ap.add_argument("--seed", type=int, default=2026)
    ap.add_argument("--only", default=None, help="comma-separated rig numbers (default: the light and slow ones)")
    args = ap.parse_args(argv)
    import jax

    jax.config.update("jax_enable_x64", True)
    from benchmarks.design_rigs import draw_rigs, inertia_constants

    only = None if args.only is None else {int(x) for x in args.only.split(",")}
    rows = []
    for i, case in enumerate(draw_rigs(args.rigs, args.seed)):
        a1, a2, _, a4 = inertia_constants(case["rig"])
        ts_tau = case["sample_period"] / math.sqrt(a2 / a4)
        if (only is not None and i not in only) or (only is None and not (a1 / a2 < 0.4 or ts_tau >= 0.059)):
            continue
        row = {"rig": i, "a1/a2": round(a1 / a2, 3), "Ts/tau": round(ts_tau, 3), **search(case)}
        print(json.dumps(row), flush=True)
        rows.append(row)
    return rows


if __name__ == "__main__":
    main()
