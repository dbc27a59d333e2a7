"""Repeated tunes in one process: the objective is compiled once per shape of the problem.

Run: python benchmarks/tune_reuse.py [--calls 3] [--horizon 0.5] [--json FILE]. Each call tunes
the paper's loop on the default sampled twin (dithered encoders) from other starts, another
initial kv and another rig (masses 10 % apart) and seed, with the same shapes; the first call
traces and compiles the objective, the later ones reuse it. Printed: the seconds of each call
and of its iteration 0 (the one that compiles).
"""

from __future__ import annotations

import argparse
import json
import time

import jax

jax.config.update("jax_enable_x64", True)

import numpy as np  # noqa: E402

import idapbc_jax as ij  # noqa: E402
import tuning as tn  # noqa: E402
from idapbc_jax.doa import RandomStarts, initial_states  # noqa: E402


def main() -> int:
    ap = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    ap.add_argument("--calls", type=int, default=3)
    ap.add_argument("--horizon", type=float, default=0.5, help="rollout horizon [s] (default 0.5)")
    ap.add_argument("--starts", type=int, default=4)
    ap.add_argument("--steps", type=int, default=3)
    ap.add_argument("--json", default=None)
    args = ap.parse_args()
    exp = ij.Experiment()
    settings = tn.TuneSettings(
        optimiser=tn.OptimiserSettings(steps=args.steps),
        objective=tn.ObjectiveSettings(horizon=args.horizon),
    )
    rows = []
    for i in range(args.calls):
        rig = ij.Rig().replace(m1=ij.Rig().m1 * (1 + 0.1 * i), m2=ij.Rig().m2 * (1 - 0.05 * i))
        system = ij.System(rig=rig, gains=ij.Gains(kv=ij.Gains().kv * (1 + 0.2 * i)))
        box = RandomStarts(tn.TRAINING_RANGES, n=args.starts, seed=i, relative=True)
        starts = initial_states(system, box.points(exp))
        t0 = time.perf_counter()
        res = tn.tune(system, exp, starts, tn.TuneSettings(**{**vars(settings), "seed": i}), progress=lambda m: None)
        seconds = time.perf_counter() - t0
        rows.append({"call": i, "seconds": seconds, "iteration0_s": res.history[0]["seconds"], "kv": res.tuned.kv})
        print(
            f"call {i}: {seconds:.2f} s (iteration 0: {res.history[0]['seconds']:.2f} s), tuned kv {res.tuned.kv:.5g}"
        )
    if args.json:
        with open(args.json, "w") as f:
            json.dump(
                {"rows": rows, "settings": vars(args), "jax": jax.__version__, "numpy": np.__version__}, f, indent=1
            )
    return 0


if __name__ == "__main__":
    raise SystemExit(main())
