"""Benchmark: sampled-data rollouts of 5 s per second, side by side, in one run.

    python benchmarks/rollouts.py [--starts N] [--scipy-starts N] [--json FILE]

Rows (all the same model: the sampled twin with Ts = 2.5 ms, 25 plant sub-steps,
rounding encoders, backward differences, compensation, saturation):

* JAX sweep, float64 / float32: ``idapbc_jax.sweep``'s batched rollouts (the
  domain-of-attraction path: unrolled ETDRK4, statistics-only carry, early exit off so that
  every start runs the whole duration, as in the numba loop), one chunk of N starts sharded
  over one JAX device per core;
* JAX rollout_sampled, float64: ``jax.vmap(rollout_sampled)``, full trajectories
  (the gradient path: stages in a scan), same sharding;
* numba, all cores: ``benchmarks/numba_model.py``, a prange loop over starts of
  scalar code (the hardware's proxy);
* scipy loop: what users write today, a Python loop over starts and samples calling
  ``solve_ivp`` (LSODA, rtol 1e-8, atol 1e-10) on the plant over each sample;
* gradient: ``jax.grad`` of tuning's batch cost (16 starts, 5 s) with respect to the
  five gains, in rollout-gradients per second;
* the sweep's default scheme (``SweepFidelity()``): the JAX sweep without early exit (the same
  work as the numba loop) and numba's loop of the same scheme, and the cost of each per start and
  plant sub-step (the per-sample controller included).

Prints a table of rollouts/s and the ratios to numba and to scipy, and the machine.
"""

from __future__ import annotations

import argparse
import json
import os
import platform
import sys
import time
from pathlib import Path

sys.path.insert(0, str(Path(__file__).resolve().parents[1]))


def _cores() -> int:
    return len(os.sched_getaffinity(0)) if hasattr(os, "sched_getaffinity") else os.cpu_count()


def main() -> int:
    ap = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    ap.add_argument("--starts", type=int, default=4096, help="starts per JAX / numba batch (default 4096)")
    ap.add_argument("--scipy-starts", type=int, default=6, help="starts for the scipy loop (default 6)")
    ap.add_argument("--duration", type=float, default=5.0, help="simulated seconds per rollout (default 5)")
    ap.add_argument("--json", default=None, help="also write the numbers to this JSON file")
    args = ap.parse_args()

    import jax

    jax.config.update("jax_enable_x64", True)
    if "xla_force_host_platform_device_count" not in os.environ.get("XLA_FLAGS", ""):
        jax.config.update("jax_num_cpu_devices", _cores())
    import jax.numpy as jnp
    import numpy as np
    from jax.sharding import Mesh, NamedSharding, PartitionSpec

    import idapbc_jax as ij
    from idapbc_jax.doa import RandomStarts, Tolerance, sweep

    system, exp = ij.System(), ij.Experiment()
    n_samples = ij.sample_count(args.duration, exp.sample_period)
    box = {"q2": (2.8, 3.5), "dq2": (-1.0, 1.0), "q1": (exp.qd1 - 0.5, exp.qd1 + 0.5)}
    starts = RandomStarts(box, n=2 * args.starts, seed=0).points(exp)
    x0s = np.stack([np.asarray(ij.initial_state(system.rig, *s, 0.0)) for s in starts[: min(len(starts), 1024)]])
    x0s = np.concatenate([x0s] * int(np.ceil(args.starts / len(x0s))))[: args.starts]
    rows: list[dict] = []

    def record(name, n, seconds, unit="rollouts/s"):
        rows.append({"method": name, "starts": n, "seconds": seconds, "rate": n / seconds, "unit": unit})
        print(f"  {name}: {n} in {seconds:.2f} s -> {n / seconds:.2f} {unit}", file=sys.stderr, flush=True)

    tol = Tolerance(window=0.5)
    for dtype in (jnp.float64, jnp.float32):
        # two chunks: the first compiles, the second is timed (from the progress callback)
        marks: list[float] = []
        sweep(
            system,
            exp,
            starts,
            args.duration,
            tol,
            chunk_size=args.starts,
            dtype=dtype,
            early_exit=False,  # the whole duration, as the numba loop: the same work
            progress=lambda done, total, elapsed, eta: marks.append(elapsed),
        )
        record(f"JAX sweep {jnp.dtype(dtype).name}", args.starts, marks[1] - marks[0])

    # full trajectories (the gradient path)
    mesh = Mesh(np.array(jax.devices()), ("b",))
    sh = NamedSharding(mesh, PartitionSpec("b"))
    n_full = min(args.starts, 512 * jax.device_count())
    xs = jax.device_put(jnp.asarray(x0s[:n_full]), sh)
    full = jax.jit(jax.vmap(lambda x: ij.rollout_sampled(system, exp, x, n_samples).x_final))
    full(xs).block_until_ready()
    t0 = time.perf_counter()
    full(xs).block_until_ready()
    record("JAX rollout_sampled float64 (trajectories)", n_full, time.perf_counter() - t0)

    # gradient of a batch cost with respect to the gains
    from idapbc_jax.doa import initial_states
    from tuning import TRAINING_RANGES, batch_cost

    g_starts = initial_states(system, RandomStarts(TRAINING_RANGES, n=16, seed=0, relative=True).points(exp))

    def cost(gains):
        return batch_cost(system.replace(gains=gains), exp, g_starts, n_samples)

    grad = jax.jit(jax.grad(cost))
    jax.block_until_ready(grad(system.gains))
    t0 = time.perf_counter()
    jax.block_until_ready(grad(system.gains))
    record("JAX grad of the batch cost wrt gains (16 starts)", 16, time.perf_counter() - t0, "rollout-gradients/s")

    # the sweep's cheap default scheme, JAX against numba on the same work (no early exit)
    from idapbc_jax.doa import SweepFidelity

    fid = SweepFidelity()
    cheap = fid.apply(exp)
    per_substep: list[dict] = []
    for dtype in (jnp.float64, jnp.float32):
        marks = []
        sweep(
            system,
            cheap,
            starts,
            args.duration,
            tol,
            chunk_size=args.starts,
            dtype=dtype,
            early_exit=False,
            progress=lambda done, total, elapsed, eta: marks.append(elapsed),
        )
        secs = marks[1] - marks[0]
        name = f"JAX sweep {jnp.dtype(dtype).name}, {fid.integrator} x {fid.substeps}"
        record(name, args.starts, secs)
        per_substep.append({"method": name, "ns": secs / (args.starts * n_samples * fid.substeps) * 1e9})
    # numba last of all: its worker threads keep spinning after a parallel loop and would slow
    # every JAX row measured after it (by 1.7x on this machine)
    # numba
    try:
        import numba

        from benchmarks import numba_model as nm
    except ModuleNotFoundError:
        print("  numba not installed: pip install '.[bench]'", file=sys.stderr)
        nm = None
    if nm is not None:
        P = nm.pack(system, exp)
        nm.rollout_batch(P, x0s[:4], 4, exp.substeps, nm.SCHEMES["etdrk4"])  # compile
        t0 = time.perf_counter()
        nm.rollout_batch(P, x0s, n_samples, exp.substeps, nm.SCHEMES["etdrk4"])
        record(f"numba ({numba.get_num_threads()} threads)", len(x0s), time.perf_counter() - t0)
    if nm is not None:
        P = nm.pack(system, cheap)
        nm.rollout_batch(P, x0s[:4], 4, fid.substeps, nm.SCHEMES[fid.integrator.name])  # compile
        t0 = time.perf_counter()
        nm.rollout_batch(P, x0s, n_samples, fid.substeps, nm.SCHEMES[fid.integrator.name])
        secs = time.perf_counter() - t0
        name = f"numba ({numba.get_num_threads()} threads), {fid.integrator} x {fid.substeps}"
        record(name, len(x0s), secs)
        per_substep.append({"method": name, "ns": secs / (len(x0s) * n_samples * fid.substeps) * 1e9})

    # scipy loop
    from scipy.integrate import solve_ivp

    def scipy_rollout(x0):  # only run when numba_model imported: it borrows its plain-Python functions
        P = nm.pack(system, exp)
        rate = nm._plant_rate.py_func
        control = nm._control.py_func
        y = np.array(x0[:5])
        zhat = x0[5]
        ts = exp.sample_period
        step_arm, step_pen = 2 * np.pi / exp.counts_arm, 2 * np.pi / exp.counts_pendulum
        q_prev = None
        out = np.empty(5)
        nfev = 0

        def f(t, yy, u):
            rate(P, yy, u, out)
            return out.copy()

        for _ in range(n_samples):
            qm = np.array([np.rint(y[0] / step_arm) * step_arm, np.rint(y[1] / step_pen) * step_pen])
            q_prev = qm if q_prev is None else q_prev
            v = (qm - q_prev) / ts
            pe = _momenta(qm, v)
            u, w = control(P, qm[0], qm[1], pe[0], pe[1], zhat)
            lam = system.friction.sigma0 / system.friction.fc * abs(v[0]) * ts
            zhat = np.exp(-lam) * zhat + ts * (-np.expm1(-lam) / lam if lam > 0 else 1.0) * (v[0] - w)
            sol = solve_ivp(f, (0.0, ts), y, method="LSODA", rtol=1e-8, atol=1e-10, args=(u,))
            y = sol.y[:, -1]
            nfev += sol.nfev
            q_prev = qm
        return y, nfev

    rig = system.rig

    def _momenta(q, dq):
        s, c = np.sin(q[1]), np.cos(q[1])
        m11, m12 = rig.a1 + rig.a2 * s * s, rig.a3 * c
        return np.array([m11 * dq[0] + m12 * dq[1], m12 * dq[0] + rig.a2 * dq[1]])

    if nm is not None:
        t0 = time.perf_counter()
        nfev = [scipy_rollout(x0)[1] for x0 in x0s[: args.scipy_starts]]
        record("scipy solve_ivp loop (1 core)", args.scipy_starts, time.perf_counter() - t0)
        fixed = n_samples * exp.substeps * 4
        print(
            f"  scipy (LSODA) used {np.mean(nfev):.0f} plant-rate evaluations per rollout on average; the fixed-step "
            f"twin uses {fixed} ({fixed / np.mean(nfev):.0f}x as many)",
            file=sys.stderr,
        )

    by = {r["method"]: r["rate"] for r in rows}
    numba_rate = next((v for k, v in by.items() if k.startswith("numba")), None)
    scipy_rate = by.get("scipy solve_ivp loop (1 core)")
    machine = {
        "cpu": platform.processor() or platform.machine(),
        "cores": _cores(),
        "jax_devices": [str(d) for d in jax.devices()],
        "python": platform.python_version(),
        "jax": jax.__version__,
        "numpy": np.__version__,
    }
    try:
        machine["cpu_model"] = next(
            ln.split(":", 1)[1].strip() for ln in open("/proc/cpuinfo") if ln.startswith("model name")
        )
    except (OSError, StopIteration):
        pass
    print(
        f"\n{args.duration:g} s sampled-data rollouts (Ts = {exp.sample_period * 1e3:g} ms, {exp.substeps} sub-steps)"
    )
    print(
        f"machine: {machine.get('cpu_model', machine['cpu'])}, {machine['cores']} cores, "
        f"{len(machine['jax_devices'])} JAX device(s), jax {machine['jax']}"
    )
    print(f"| {'method':<48} | {'rate':>12} | {'unit':<19} | {'/ numba':>8} | {'/ scipy':>8} |")
    print(f"|{'-' * 50}|{'-' * 14}|{'-' * 21}|{'-' * 10}|{'-' * 10}|")
    for r in rows:
        rn = f"{r['rate'] / numba_rate:.3f}" if numba_rate else "-"
        rs = f"{r['rate'] / scipy_rate:.0f}" if scipy_rate else "-"
        print(f"| {r['method']:<48} | {r['rate']:>12.2f} | {r['unit']:<19} | {rn:>8} | {rs:>8} |")
    print(f"\nper plant sub-step (the sweep's default scheme, {fid.integrator} x {fid.substeps}, whole duration):")
    base = next((r["ns"] for r in per_substep if r["method"].startswith("numba")), None)
    for r in per_substep:
        ratio = f"{r['ns'] / base:.2f}x numba" if base else ""
        print(f"  {r['method']:<48} {r['ns']:8.1f} ns per start and sub-step  {ratio}")
    if args.json:
        Path(args.json).write_text(
            json.dumps(
                {"machine": machine, "duration_s": args.duration, "rows": rows, "per_substep": per_substep}, indent=2
            )
        )
    return 0


if __name__ == "__main__":
    sys.exit(main())
