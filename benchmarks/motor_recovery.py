"""Recovery of a voltage-driven rig's friction and pendulum damping from its voltage logs.

Each case draws, with numpy alone, a rig around the common desktop rig (every mass and length
log-uniform within ×0.7–1.4 of arm 85 mm / 95 g, pendulum 129 mm / 24 g; rod inertias), a pendulum
damping ratio ζ of 0.02–0.06, an arm friction at the rig's scale (fc 0.08–0.2 of m2 g lc2, fv
0.5–1.5 of √(a2 a4), σ0 2000–6000 fc), a DC motor (kt = km 0.03–0.06, R 5–12 Ω, 10 V) and a
sample period log-uniform in 2–8 ms. It records three experiments of 3 s on the independent rig of
``tests/test_motor.py`` (Euler–Lagrange equations and the armature circuit τ = n kt (V − n km q̇1)/R
written out, scipy's DOP853; nothing of the package's plant): the pendulum hanging, a binary
drive of 12–20 fc in volts, 2048-count encoders after a third of a count of Gaussian noise. Then
``idapbc identify LOG1 LOG2 LOG3 --model furuta --input voltage`` runs with the drawn rig and
motor in the config and a friction and damping started 30 % off, fitting σ0, fc, fv and b2.

    python -m benchmarks.motor_recovery [--cases 20] [--seed 7] [--json out.json] [--only 0-9]
        [--identify "--max-iter 300 --gn-iter 100"]

Prints one row per case (relative errors and z = error / standard error of fc, fv and b2) and
the summary: the cases with all three within 10 %, and those whose 3 standard errors cover.
"""

from __future__ import annotations

import argparse
import contextlib
import io
import json
import math
import sys
import tempfile
import time
from pathlib import Path

import numpy as np

REPO = Path(__file__).resolve().parents[1]
G = 9.81
DESKTOP = {"l1": 0.085, "m1": 0.095, "l2": 0.129, "m2": 0.024}
NAMES = ("fc", "fv", "b2")


def draw_case(rng) -> dict:
    def lu(lo, hi):
        return float(np.exp(rng.uniform(np.log(lo), np.log(hi))))

    l1, m1, l2, m2 = (DESKTOP[k] * lu(0.7, 1.4) for k in ("l1", "m1", "l2", "m2"))
    lc1, lc2 = l1 * rng.uniform(0.3, 0.5), l2 * rng.uniform(0.4, 0.5)
    i1, i2 = m1 * l1**2 / 12 * lu(0.7, 1.4), m2 * l2**2 / 12 * lu(0.7, 1.4)
    a2, a4 = i2 + m2 * lc2**2, m2 * G * lc2
    zeta = rng.uniform(0.02, 0.06)
    fc = a4 * rng.uniform(0.08, 0.2)
    k = rng.uniform(0.03, 0.06)
    motor = {"kt": k, "km": k, "R": rng.uniform(5.0, 12.0), "gear": 1.0, "voltage_limit": 10.0}
    level = min(10.0, fc * rng.uniform(12.0, 20.0) * motor["R"] / k)
    return {
        "rig": {"l1": l1, "m1": m1, "lc1": lc1, "I1": i1, "l2": l2, "m2": m2, "lc2": lc2, "I2": i2, "g": G},
        "b2": 2 * zeta * math.sqrt(a2 * a4),
        "friction": {
            "sigma0": fc * rng.uniform(2000.0, 6000.0),
            "fc": fc,
            "fv": math.sqrt(a2 * a4) * rng.uniform(0.5, 1.5),
        },
        "motor": motor,
        "sample_period": lu(2e-3, 8e-3),
        "level_V": level,
        "start_factor": {name: float(rng.choice([0.7, 1.3])) for name in ("sigma0", "fc", "fv", "b2")},
    }


def _toml(case: dict, start: bool) -> str:
    f = dict(case["friction"])
    b2 = case["b2"]
    if start:
        f = {k: v * case["start_factor"][k] for k, v in f.items()}
        b2 *= case["start_factor"]["b2"]
    lines = ["[rig]", *(f"{k} = {v!r}" for k, v in case["rig"].items()), f"b2 = {b2!r}", "[friction]"]
    lines += [f"{k} = {v!r}" for k, v in f.items()]
    lines += [
        "[experiment]",
        f"sample_period = {case['sample_period']!r}",
        "counts_arm = 2048",
        "counts_pendulum = 2048",
    ]
    lines += ["[motor]", *(f"{k} = {v!r}" for k, v in case["motor"].items())]
    return "\n".join(lines) + "\n"


def run_case(case: dict, seed: int, folder: Path, extra: tuple[str, ...] = ()) -> dict:
    sys.path.insert(0, str(REPO / "tests"))
    from test_motor import binary_volts, voltage_rig  # the independent rig

    import idapbc_jax as ij
    import identification as idn
    from idapbc_jax.cli import main

    rig = ij.Rig(**case["rig"], b2=case["b2"])
    friction = ij.Dahl(**case["friction"])
    dt = case["sample_period"]
    n = int(round(3.0 / dt))
    step = 2 * np.pi / 2048
    rng = np.random.default_rng(seed)
    logs = []
    for e in range(3):
        volts = np.append(binary_volts(n, case["level_V"], seed * 10 + e, hold=max(2, int(round(0.04 / dt)))), 0.0)
        ys = voltage_rig(rig, friction, case["motor"], volts[:-1], dt, [0.0, rng.uniform(-0.3, 0.3), 0.0, 0.0, 0.0])
        q = np.round((ys[:, :2] + rng.normal(scale=step / 3, size=(n + 1, 2))) / step) * step
        path = folder / f"exp{e}.csv"
        idn.save_log_csv(path, np.arange(n + 1) * dt, q, volts)
        logs.append(str(path))
    (folder / "start.toml").write_text(_toml(case, start=True))
    argv = ["identify", *logs, "--model", "furuta", "--input", "voltage", "--config", str(folder / "start.toml")]
    argv += ["--fit", "sigma0,fc,fv,b2", *extra, "--out", str(folder / "fit")]
    t0 = time.perf_counter()
    with contextlib.redirect_stdout(io.StringIO()), contextlib.redirect_stderr(io.StringIO()):
        rc = main(argv)
    seconds = time.perf_counter() - t0
    if rc != 0:
        return {"rc": rc, "seconds": seconds}
    r = json.loads((folder / "fit" / "result.json").read_text())
    truth = {"fc": friction.fc, "fv": friction.fv, "b2": rig.b2}
    row = {"rc": 0, "seconds": seconds, "stopped": r["stopped"]}
    for k in NAMES:
        v, s = r["params"][k]["value"], r["params"][k]["std"]
        row[k] = {"value": v, "truth": truth[k], "rel_error": v / truth[k] - 1, "z": (v - truth[k]) / s}
    row["within_10pct"] = all(abs(row[k]["rel_error"]) <= 0.10 for k in NAMES)
    row["covered_3se"] = all(abs(row[k]["z"]) <= 3 for k in NAMES)
    return row


def main(argv=None) -> int:
    ap = argparse.ArgumentParser(description=__doc__.split("\n\n")[0])
    ap.add_argument("--cases", type=int, default=20)
    ap.add_argument("--seed", type=int, default=7)
    ap.add_argument("--json", type=Path, default=None)
    ap.add_argument("--only", type=str, default=None, help="run these cases of the draw only: 0,3,5 or 10-19")
    ap.add_argument("--identify", type=str, default="", help="more identify flags, e.g. '--max-iter 300'")
    args = ap.parse_args(argv)
    import jax

    jax.config.update("jax_enable_x64", True)
    rng = np.random.default_rng(args.seed)
    cases = [draw_case(rng) for _ in range(args.cases)]
    only = range(args.cases)
    if args.only:
        only = [
            i
            for part in args.only.split(",")
            for i in (range(int(part.split("-")[0]), int(part.split("-")[1]) + 1) if "-" in part else [int(part)])
        ]
    rows = []
    print(
        f"{'case':>4} {'Ts ms':>6} {'zeta':>5}  " + "  ".join(f"{k + ' err':>8} {'z':>5}" for k in NAMES) + "   seconds"
    )
    for i, case in enumerate(cases):
        if i not in only:
            continue
        with tempfile.TemporaryDirectory() as d:
            row = run_case(case, args.seed * 1000 + i, Path(d), tuple(args.identify.split()))
        rows.append({"index": i, "case": case, **row})
        if row["rc"] != 0:
            print(f"{i:>4} identify exited {row['rc']}")
            continue
        a2 = case["rig"]["I2"] + case["rig"]["m2"] * case["rig"]["lc2"] ** 2
        zeta = case["b2"] / (2 * math.sqrt(a2 * case["rig"]["m2"] * G * case["rig"]["lc2"]))
        cells = "  ".join(f"{100 * row[k]['rel_error']:>7.2f}% {row[k]['z']:>5.2f}" for k in NAMES)
        print(f"{i:>4} {1e3 * case['sample_period']:>6.2f} {zeta:>5.3f}  {cells}   {row['seconds']:.0f}", flush=True)
    ok = [r for r in rows if r["rc"] == 0]
    within = sum(r["within_10pct"] for r in ok)
    covered = sum(r["covered_3se"] for r in ok)
    print(
        f"{len(ok)}/{len(rows)} fits ran; all of fc, fv, b2 within 10 %: {within}/{len(rows)}; covered by 3 SE: {covered}/{len(rows)}"
    )
    if args.json is not None:
        args.json.write_text(json.dumps({"seed": args.seed, "identify": args.identify, "rows": rows}, indent=1))
    return 0


if __name__ == "__main__":
    raise SystemExit(main())
