"""EMPS: the two output-error criteria, and why the fit uses the benchmark protocol's.

1. **The protocol's criterion** (the fit's output-error stage, ``idapbc identify --objective
   simulation``): the whole DATA_EMPS run simulated from the state fitted on its first 20
   samples, Levenberg–Marquardt in the five global parameters, the Jacobian through the state fit.
2. **The whole run with its initial state free** (the earlier stage): from the first criterion's
   minimum, Levenberg–Marquardt on the same simulation with the initial velocity and the bristle
   state ζ (z0 = ζ fc/σ0) free as well.

Both are scored by the protocol's free run of DATA_EMPS and of DATA_EMPS_PULSES (``free_run``);
the second moves ζ past its saturation (|ζ| > 1) and its free runs get worse.

    python benchmarks/emps_output_error.py [--shared ../shared]
"""

from __future__ import annotations

import argparse
import time
from pathlib import Path

import jax

jax.config.update("jax_enable_x64", True)

import identification as idn  # noqa: E402
from identification._problem import jacobian, residuals  # noqa: E402

NAMES = ("inertia", "fc", "fv", "offset", "sigma0")


def main(argv=None) -> int:
    p = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    p.add_argument("--shared", type=Path, default=Path(__file__).resolve().parents[2] / "shared")
    args = p.parse_args(argv)
    emps = args.shared / "data" / "emps"
    train, pulses = idn.load_log(emps / "DATA_EMPS.mat"), idn.load_log(emps / "DATA_EMPS_PULSES.mat")
    settings = idn.FitSettings(window=1.0, objective="simulation")
    t0 = time.perf_counter()
    res = idn.fit(train, idn.JointModel(), NAMES, settings=settings, progress=lambda m: None)
    rows = [("the protocol's criterion", res.model, time.perf_counter() - t0, None)]
    values = {**res.fixed, **res.values}
    whole = idn.WindowedLog(train, res.model, NAMES, values, settings, idn.noise_of(train), samples=train.t.size - 1)
    t0 = time.perf_counter()
    sol = idn.iterate(idn.LevenbergMarquardt(residuals, jacobian), whole.theta0(), whole.args, 60)
    _, v0, zeta = whole.split(sol.value)
    rows.append(("then the initial state free", whole.model_at(sol.value), time.perf_counter() - t0, float(zeta[0])))
    print("| criterion | DATA_EMPS free run | PULSES free run | M | Fv | Fc | offset | sigma0 | zeta0 | s |")
    print("| --- | --- | --- | --- | --- | --- | --- | --- | --- | --- |")
    for label, model, seconds, z in rows:
        a, b = idn.free_run(model, train), idn.free_run(model, pulses)
        q = {k: float(v) for k, v in model.parameters().items()}
        print(
            f"| {label} | {1e3 * a.rmse:.3f} mm | {1e3 * b.rmse:.3f} mm | {q['inertia']:.2f} | {q['fv']:.1f} | "
            f"{q['fc']:.2f} | {q['offset']:.3f} | {q['sigma0']:.3g} | {'' if z is None else f'{z:.2f}'} | {seconds:.0f} |"
        )
    return 0


if __name__ == "__main__":
    raise SystemExit(main())
