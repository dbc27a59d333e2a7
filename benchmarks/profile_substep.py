"""Where the time of a batched JAX rollout goes: per-start cost of its parts, in ns.

    python benchmarks/profile_substep.py [--batch N]

Each part runs in a ``lax.scan`` of 200 iterations over a batch of N starts on one JAX
device (XLA may use all cores inside a device); the numba row is one plant sub-step of
``benchmarks/numba_model.py`` on one core, from the same 5 s rollout timing. This is the
profile that explains the gap between the JAX path and the numba loop in BENCHMARKS.md.
"""

from __future__ import annotations

import argparse
import sys
import time
from pathlib import Path

sys.path.insert(0, str(Path(__file__).resolve().parents[1]))


def main() -> int:
    ap = argparse.ArgumentParser()
    ap.add_argument("--batch", type=int, default=16384)
    args = ap.parse_args()
    import jax

    jax.config.update("jax_enable_x64", True)
    import jax.numpy as jnp
    import numpy as np

    import idapbc_jax as ij
    from idapbc_jax import dynamics, integrate
    from idapbc_jax.integrate import phi_functions

    system, exp = ij.System(), ij.Experiment()
    rig, fr = system.rig, system.friction
    b = args.batch
    y0 = jnp.tile(jnp.array([0.0, 3.0, 0.01, 0.02, 0.0]), (b, 1)) + 0.01 * jax.random.normal(
        jax.random.PRNGKey(0), (b, 5)
    )
    h = exp.sample_period / exp.substeps
    rows = []

    def bench(name, fn, length=200):
        def many(y):
            return jax.lax.scan(lambda c, _: (jax.vmap(fn)(c), None), y, None, length=length)[0]

        f = jax.jit(many)
        f(y0).block_until_ready()
        t0 = time.perf_counter()
        f(y0).block_until_ready()
        ns = (time.perf_counter() - t0) / (length * b) * 1e9
        rows.append((name, ns))
        print(f"  {name}: {ns:.1f} ns", file=sys.stderr, flush=True)

    bench("sin + cos of q2", lambda y: y.at[1].add(1e-6 * (jnp.sin(y[1]) + jnp.cos(y[1]))))
    bench("velocity_components", lambda y: y.at[0].add(1e-6 * dynamics.velocity_components(rig, y[1], y[2], y[3])[0]))
    bench("velocities (stacked 2-vector)", lambda y: y.at[:2].add(1e-6 * ij.velocities(rig, y[:2], y[2:4])))
    bench("plant_rate", lambda y: y + 1e-6 * dynamics.plant_rate(rig, fr, y, 0.1))
    bench("phi_functions (one scalar)", lambda y: y.at[4].add(1e-3 * sum(phi_functions(-jnp.abs(y[2]) * 1e-4))))

    def substep(unroll):
        def f(y):
            dq1, _ = dynamics.velocity_components(rig, y[1], y[2], y[3])
            decay = ((4, dynamics.dahl_decay_rate(fr, dq1)),)
            coupling = ((2, 4, -jnp.asarray(fr.sigma0)),)
            return integrate.etdrk4_step(lambda v: dynamics.plant_rate(rig, fr, v, 0.1), y, decay, h, coupling, unroll)

        return f

    bench("ETDRK4 plant sub-step, unrolled (sweep)", substep(True))
    bench("ETDRK4 plant sub-step, stages in scan (gradients)", substep(False))

    try:
        import numba

        from benchmarks import numba_model as nm

        P = nm.pack(system, exp)
        x0 = np.stack([np.asarray(ij.initial_state(rig, 0.0, 3.0 + 0.001 * i, 0.01, 0.02)) for i in range(64)])
        nm.rollout_batch(P, x0[:2], 2, exp.substeps, 0)
        numba.set_num_threads(1)
        t0 = time.perf_counter()
        nm.rollout_batch(P, x0, 2000, exp.substeps, 0)
        ns = (time.perf_counter() - t0) / (64 * 2000 * exp.substeps) * 1e9
        rows.append(("numba, whole sample / sub-steps (1 core)", ns))
    except ModuleNotFoundError:
        pass
    print(f"\nper start, batch {b}, {jax.device_count()} device(s):")
    for name, ns in rows:
        print(f"| {name:<52} | {ns:8.1f} ns |")
    return 0


if __name__ == "__main__":
    sys.exit(main())
