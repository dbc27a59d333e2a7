"""Closed-loop identification against the open-loop windows, on a Furuta log recorded under
IDA-PBC.

The log is the one of ``tests/test_identification_closed_loop.closed_loop_log``: the paper's rig
and controller (which believes the paper's Dahl friction) on a plant with σ0 1800, fc 0.55,
fv 0.21, 25 ETDRK4 sub-steps per sample, quantising encoders with Gaussian noise (2 µrad on the
arm, 0.3 mrad on the pendulum), the compensation off for the first half and on for the second.
σ0, fc and fv are fitted twice with the command line's settings: driven by the logged torque
(``--loop open``) and with the controller closing the simulated loop (``--loop closed``).

    python benchmarks/identification_closed_loop.py [--duration 16] [--seeds 0[,1,...]]
        [--loop {both,closed,open}] [--window 0.5] [--substeps 4] [--max-iter 20] [--out FILE.json]

Every seed draws another log (its encoders' noise) of the same duration.
"""

from __future__ import annotations

import argparse
import json
import sys
import time
from pathlib import Path

import jax

jax.config.update("jax_enable_x64", True)

sys.path.insert(0, str(Path(__file__).resolve().parents[1] / "tests"))

from test_identification_closed_loop import TRUTH, closed_loop_log  # noqa: E402

import idapbc_jax as ij  # noqa: E402
import identification as idn  # noqa: E402

NAMES = ("sigma0", "fc", "fv")


def run(duration: float, seed: int, window: float, substeps: int, max_iter: int, loops: str = "both") -> dict:
    log = closed_loop_log(duration, duration / 2, seed=seed)
    settings = idn.FitSettings(
        window=window, substeps=substeps, max_iter=max_iter, gn_iter=40, rtol=1e-8, objective="windows"
    )
    rows = {}
    for name, loop in (("open", None), ("closed", idn.ClosedLoop(ij.System(), ij.Experiment()))):
        if loops not in ("both", name):
            continue
        t0 = time.perf_counter()
        r = idn.fit(log, idn.FurutaModel(), NAMES, None, settings, progress=lambda m: None, loop=loop)
        rows[name] = {
            "seconds": time.perf_counter() - t0,
            "params": {
                k: {
                    "value": r.values[k],
                    "std": r.std[k],
                    "error_percent": 100 * (r.values[k] / getattr(TRUTH, k) - 1),
                    "z": (r.values[k] - getattr(TRUTH, k)) / r.std[k] if r.std[k] > 0 else None,
                }
                for k in NAMES
            },
            "loss": r.loss,
            "warnings": r.warnings,
            "loop": r.loop,
        }
        print(
            f"{duration:g} s seed {seed} --loop {name:6s} {rows[name]['seconds']:6.0f} s  loss {r.loss:8.4g}  "
            + "  ".join(f"{k} {p['error_percent']:+6.2f} % (z {p['z']:+.2f})" for k, p in rows[name]["params"].items()),
            flush=True,
        )
    return {
        "truth": {k: float(getattr(TRUTH, k)) for k in NAMES},
        "duration_s": duration,
        "seed": seed,
        "settings": {"window_s": window, "substeps": substeps, "max_iter": max_iter, "gn_iter": 40},
        "fits": rows,
    }


def main(argv: list[str] | None = None) -> int:
    p = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    p.add_argument("--duration", type=float, default=16.0)
    p.add_argument("--seeds", default="0", help="comma-separated seeds, one log each (default 0)")
    p.add_argument("--loop", choices=("both", "closed", "open"), default="both")
    p.add_argument("--window", type=float, default=0.5)
    p.add_argument("--substeps", type=int, default=4)
    p.add_argument("--max-iter", type=int, default=20)
    p.add_argument("--out", type=Path, default=None)
    a = p.parse_args(argv)
    try:
        seeds = [int(x) for x in a.seeds.split(",")]
    except ValueError:
        p.error(f"--seeds: comma-separated integers, got {a.seeds!r}")
    doc = {"runs": [run(a.duration, s, a.window, a.substeps, a.max_iter, a.loop) for s in seeds]}
    if a.out is not None:
        a.out.write_text(json.dumps(doc, indent=2))
    return 0


if __name__ == "__main__":
    raise SystemExit(main())
