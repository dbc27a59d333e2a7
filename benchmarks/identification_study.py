"""Randomised recovery study of the friction fit on logs it never saw.

Each case is drawn by ``tests/independent_joint.draw_case`` (an independent numba RK4 simulator,
sharing no code with the package): rotary or prismatic, J, σ0, fc and fv log-uniform over two
decades, an offset, 0.5-5 kHz, quantised readings with or without 0.1-3 steps of white noise,
four input shapes. Every case is fitted with the command line's defaults (all five parameters
free) and judged by ``judge``: fc, fv and J within 5 %, σ0 within 30 % where the log shows
presliding, 3-std coverage, and whether every flagged parameter is in fact poorly determined.

    python benchmarks/identification_study.py [--cases 40] [--seed 2026] [--duration 4] [--out FILE.json]
"""

from __future__ import annotations

import argparse
import json
import sys
import time
from pathlib import Path

import jax

jax.config.update("jax_enable_x64", True)

import numpy as np  # noqa: E402

sys.path.insert(0, str(Path(__file__).resolve().parents[1] / "tests"))

from independent_joint import draw_case, judge  # noqa: E402

import identification as idn  # noqa: E402

FIT = ("sigma0", "fc", "fv", "inertia", "offset")


def cli_settings(dt: float) -> idn.FitSettings:
    """The settings ``idapbc identify`` uses for a log of sample period dt."""
    return idn.FitSettings(window=0.5, substeps=max(1, int(round(dt / 2.5e-4))), max_iter=60, gn_iter=40, rtol=1e-8)


def run_case(case) -> dict:
    log = idn.Log.from_arrays(case.t, case.y, case.u, source=case.describe())
    t0 = time.perf_counter()
    r = idn.fit(log, idn.JointModel(), FIT, settings=cli_settings(case.dt), progress=lambda m: None)
    verdict = judge(case, r.values, r.std, r.identifiable)
    return {
        "case": case.describe(),
        "presliding": case.shows_presliding,
        "values": r.values,
        "std": r.std,
        "truth": case.truth.as_dict(),
        "identifiable": r.identifiable,
        "warnings": r.warnings,
        "seconds": time.perf_counter() - t0,
        "noise_std_found": r.noise[0].std,
        "noise_std_true": float(np.sqrt(case.step**2 / 12 + case.noise**2)),
        **verdict,
    }


def summary(rows: list[dict]) -> dict:
    n = len(rows)
    all_within = [all(r["within"][k] for k in r["checked"]) for r in rows]
    cover = [r["covered"][k] for r in rows for k in r["covered"]]
    flags = [v for r in rows for v in r["flag_ok"].values()]
    per = {k: float(np.mean([r["within"][k] for r in rows if k in r["checked"]])) for k in FIT}
    return {
        "cases": n,
        "all_within_tolerance": float(np.mean(all_within)),
        "within_by_parameter": per,
        "coverage_3std": float(np.mean(cover)),
        "flags": len(flags),
        "flags_honest": float(np.mean(flags)) if flags else 1.0,
        "median_seconds": float(np.median([r["seconds"] for r in rows])),
    }


def main(argv=None) -> int:
    p = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    p.add_argument("--cases", type=int, default=40)
    p.add_argument("--seed", type=int, default=2026)
    p.add_argument("--duration", type=float, default=4.0)
    p.add_argument("--out", type=Path, default=None)
    a = p.parse_args(argv)
    rng = np.random.default_rng(a.seed)
    rows = []
    t0 = time.perf_counter()
    for i in range(a.cases):
        case = draw_case(rng, a.duration)
        row = run_case(case)
        rows.append(row)
        left = (time.perf_counter() - t0) / (i + 1) * (a.cases - i - 1)
        bad = [k for k in row["checked"] if not row["within"][k]]
        print(
            f"[{i + 1}/{a.cases}] {row['case']}: {'ok' if not bad else 'OFF ' + ','.join(bad)}, "
            f"{row['seconds']:.0f} s, ~{left / 60:.0f} min left",
            flush=True,
        )
        if a.out:  # written after every case, so that a long study can be read while it runs
            a.out.write_text(
                json.dumps({"summary": summary(rows), "seed": a.seed, "duration_s": a.duration, "rows": rows}, indent=1)
            )
    s = summary(rows)
    print(json.dumps(s, indent=1))
    return 0


if __name__ == "__main__":
    raise SystemExit(main())
