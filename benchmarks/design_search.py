"""Is there a better design than ``tuning.design_gains`` finds? A random search over all five gains
in the independent numba twin, on the rigs of ``benchmarks/design_rigs.py``.

The design searches kp and kv over a few factors of the paper's gains scaled to the rig, with k1,
k2 and k3 fixed by that scaling. Here, for each rig, candidates draw every gain log-uniform within
a factor ``--spread`` either side of the design's own (k1 and k2 apart, the velocity estimate the
paper's backward difference or the filtered one at 10/τ, half each), keep those admissible on the
design's box (Md ≻ 0 on its whole q2 range, (A1) and (A3): ``tuning.satisfies`` with the box's
half-width), and run in the numba twin of ``benchmarks/numba_model.py`` (scalar loops written
apart from the JAX code) from the box's corners and 12 random starts, judged by the design's own
tolerance and window. The best five are judged again from the corners and 48 other random
starts. Prints, per rig, the design's fraction and the best the search reached, with its gains.

    python -m benchmarks.design_search [--only 0,6,16,17,34,36] [--candidates 200] [--spread 10]
"""

from __future__ import annotations

import argparse
import math
import time

import numpy as np

from benchmarks.design_rigs import _indices, case_system, draw_rigs, independent_fractions

GAINS = ("k1", "k2", "k3", "kp", "kv")


def search_rig(case: dict, candidates: int, spread: float, seed: int, progress=print) -> dict:
    """The design of ``case`` and the best of ``candidates`` random admissible gain sets around it."""
    from idapbc_jax import Gains
    from tuning import GainConstraints, design_gains, satisfies

    system, exp = case_system(case)
    t0 = time.perf_counter()
    d = design_gains(system.rig, exp, system)
    design_s = time.perf_counter() - t0
    tol = d.tolerance
    half = (d.box["q2"][1] - d.box["q2"][0]) / 2
    constraints = GainConstraints(halfwidth=half)
    qd1 = float(exp.qd1)
    filtered = {"velocity_estimator": "filtered", "velocity_cutoff": 10.0 / d.units.time}

    def judge(gains: dict, settings: dict, n_random: int) -> float:
        return independent_fractions(
            case, gains, d.box, d.duration, qd1, n_random, tol.angle, tol.velocity, settings, window=tol.window
        )[0]

    own = judge(d.gains.as_dict(), d.experiment_settings, 48)
    rng = np.random.default_rng(seed)
    centre = np.log([float(getattr(d.gains, k)) for k in GAINS])
    scored: list[tuple[float, dict, dict]] = []
    drawn = admissible = 0
    t1 = time.perf_counter()
    while admissible < candidates and drawn < 200 * candidates:
        drawn += 1
        g = dict(zip(GAINS, np.exp(centre + rng.uniform(-math.log(spread), math.log(spread), 5)).tolist()))
        if not satisfies(system.rig, Gains(**g), constraints):
            continue
        admissible += 1
        settings = filtered if admissible % 2 == 0 else {}
        scored.append((judge(g, settings, 12), g, settings))
        if admissible % 50 == 0:
            left = (candidates - admissible) * (time.perf_counter() - t1) / admissible
            progress(
                f"  {admissible}/{candidates} candidates, best {max(s[0] for s in scored):.2f} (~{left:.0f} s left)"
            )
    scored.sort(key=lambda s: -s[0])
    finals = [(judge(g, st, 48), g, st) for _, g, st in scored[:5]]
    best = max(finals, key=lambda s: s[0]) if finals else (float("nan"), {}, {})
    return {
        "status": d.status,
        "design_fraction": d.converged_fraction,
        "design_numba": own,
        "search_best": best[0],
        "search_gains": best[1],
        "search_filtered": bool(best[2]),
        "admissible": admissible,
        "drawn": drawn,
        "design_gains": d.gains.as_dict(),
        "seconds": time.perf_counter() - t0,
        "design_seconds": design_s,
    }


def main(argv=None) -> list[dict]:
    ap = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    ap.add_argument("--rigs", type=int, default=40)
    ap.add_argument("--seed", type=int, default=2026)
    ap.add_argument("--only", type=_indices, default={0, 6, 16, 17, 34, 36}, help="comma-separated rig indices")
    ap.add_argument("--candidates", type=int, default=200, help="admissible random gain sets per rig")
    ap.add_argument("--spread", type=float, default=10.0, help="each gain within this factor of the design's")
    args = ap.parse_args(argv)
    if args.candidates < 1 or not args.spread > 1:
        ap.error("--candidates must be >= 1 and --spread > 1")
    import jax

    jax.config.update("jax_enable_x64", True)
    rows = []
    for i, case in enumerate(draw_rigs(args.rigs, args.seed)):
        if i not in args.only:
            continue
        r = search_rig(case, args.candidates, args.spread, seed=i)
        rows.append(r)
        gains = " ".join(f"{k}={v:.3g}" for k, v in r["search_gains"].items())
        print(
            f"rig {i:>2}: {r['status']:>10}, design {r['design_fraction']:.2f} (numba {r['design_numba']:.2f}); "
            f"search best {r['search_best']:.2f} of {r['admissible']} admissible "
            f"({'filtered' if r['search_filtered'] else 'backward'}: {gains}); {r['seconds']:.0f} s",
            flush=True,
        )
    return rows


if __name__ == "__main__":
    main()
