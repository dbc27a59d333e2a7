"""Benchmark: how much integration a domain-of-attraction verdict needs (sweep fidelity).

    python benchmarks/doa_convergence.py [--json FILE] [--quick]

Two sets of starts, both the sampled twin of the rig (default gains, compensation, saturation):

* **random**: 2 048 starts, q1 within ±0.6 rad of qd1, q2 within ±0.5 rad of π, q̇1 ±2 rad/s,
  q̇2 ±4 rad/s, 6 s;
* **grid**: the default ``idapbc doa`` grid, q2 = 150°..210° (41) × q̇2 = −3..3 rad/s (31), 10 s.

Each integrator (ETDRK4, midpoint, semi-implicit) at each sub-step count is swept in float64 and
compared, start by start, with a reference sweep of ETDRK4 at 100 sub-steps: the share of
verdicts that agree, the converged fraction with its 95 % Wilson interval, and starts/s (a second,
compiled call, one JAX device per core).

The reference's own verdicts are not all robust: shifting the starts by one encoder count, or
halving its sub-steps, flips some of them (the **noise floor** of the agreement: no integrator
can agree with the reference more than the reference agrees with itself so perturbed). The
starts whose reference verdict survives both perturbations are its **certain** starts, and the
agreement on them measures the integrator, not the chaos of the quantised loop. The default of
the sweep is the cheapest setting whose agreement on the certain starts is at least 98.5 % on
both sets and whose converged fraction lies within its own interval's half-width of the
reference's. The float32 agreement of that default is measured too.

``--rule`` adds the check of the verdict rule itself: the sweep's rule (a verdict at the first
settled window or the divergence bound) against the rule of a whole trajectory's final window
with no bound, both on stored 25-sub-step ETDRK4 trajectories.
"""

from __future__ import annotations

import argparse
import json
import math
import os
import sys
import time
from pathlib import Path

sys.path.insert(0, str(Path(__file__).resolve().parents[1]))

SETTINGS = (
    [("etdrk4", n) for n in (3, 5, 10, 25)]
    + [("midpoint", n) for n in (1, 2, 3, 5, 10)]
    + [("semi-implicit", n) for n in (2, 5, 10, 25)]
)
REFERENCE = ("etdrk4", 100)


def main() -> int:
    ap = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    ap.add_argument("--json", default=None, help="also write the numbers to this JSON file")
    ap.add_argument("--quick", action="store_true", help="a quarter of the starts (a smoke run)")
    ap.add_argument("--rule", action="store_true", help="also compare the verdict rule with the final-window rule")
    ap.add_argument("--cache", default=None, help="keep the reference verdicts in this .npz (reused when present)")
    args = ap.parse_args()

    import jax

    jax.config.update("jax_enable_x64", True)
    if "xla_force_host_platform_device_count" not in os.environ.get("XLA_FLAGS", ""):
        jax.config.update("jax_num_cpu_devices", len(os.sched_getaffinity(0)))
    import jax.numpy as jnp
    import numpy as np

    import idapbc_jax as ij
    from idapbc_jax.doa import GridStarts, RandomStarts, Tolerance, sweep, wilson_interval

    system, exp = ij.System(), ij.Experiment()
    scale = 4 if args.quick else 1
    box = {"q1": (-0.6, 0.6), "q2": (-0.5, 0.5), "dq1": (-2.0, 2.0), "dq2": (-4.0, 4.0)}
    sets = {
        "random": (RandomStarts(box, n=2048 // scale, seed=0, relative=True).points(exp), 6.0),
        "grid": (
            GridStarts(
                {"q2": (math.radians(150), math.radians(210), 41 // (2 if args.quick else 1)), "dq2": (-3, 3, 31)}
            ).points(exp),
            10.0,
        ),
    }
    tol = Tolerance()

    def run(name, integrator, substeps, dtype=jnp.float64, timed=True):
        starts, duration = sets[name]
        e = exp.replace(integrator=integrator, substeps=substeps)
        res = sweep(system, e, starts, duration, tol, dtype=dtype)
        if timed:  # the second call: compiled
            t0 = time.perf_counter()
            res = sweep(system, e, starts, duration, tol, dtype=dtype)
            res = res._replace(seconds=time.perf_counter() - t0)
        return res

    cached = dict(np.load(args.cache)) if args.cache and Path(args.cache).exists() else {}
    refs, certain, floor = {}, {}, {}
    for name, (starts, duration) in sets.items():
        t0 = time.perf_counter()
        key = f"{name}_{len(starts)}"
        if f"{key}_ref" in cached:
            ref_c, shift_c, half_c = (cached[f"{key}_{k}"] for k in ("ref", "shift", "half"))
        else:
            ref_c = run(name, *REFERENCE, timed=False).converged
            shifted = starts.copy()
            shifted[:, 0] += 2 * math.pi / exp.counts_arm
            shifted[:, 1] += 2 * math.pi / exp.counts_pendulum
            e_ref = exp.replace(integrator=REFERENCE[0], substeps=REFERENCE[1])
            shift_c = sweep(system, e_ref, shifted, duration, tol).converged
            half_c = run(name, REFERENCE[0], REFERENCE[1] // 2, timed=False).converged
            cached.update({f"{key}_ref": ref_c, f"{key}_shift": shift_c, f"{key}_half": half_c})
            if args.cache:
                np.savez(args.cache, **cached)
        refs[name] = ref_c
        certain[name] = (shift_c == ref_c) & (half_c == ref_c)
        floor[name] = {
            "one_count_shift": float(np.mean(shift_c == ref_c)),
            "half_the_substeps": float(np.mean(half_c == ref_c)),
            "certain": float(np.mean(certain[name])),
        }
        print(f"reference {name}: {time.perf_counter() - t0:.1f} s, floor {floor[name]}", file=sys.stderr, flush=True)

    rows = []
    for integrator, substeps in SETTINGS:
        for name in sets:
            res = run(name, integrator, substeps)
            ref, sure = refs[name], certain[name]
            k, n = int(res.converged.sum()), res.converged.size
            lo, hi = wilson_interval(k, n)
            row = {
                "set": name,
                "integrator": integrator,
                "substeps": substeps,
                "agreement": float(np.mean(res.converged == ref)),
                "agreement_certain": float(np.mean(res.converged[sure] == ref[sure])),
                "fraction": k / n,
                "fraction_ci95": [lo, hi],
                "reference_fraction": float(ref.mean()),
                "starts_per_second": n / res.seconds,
                "seconds": res.seconds,
                "simulated": res.simulated,
            }
            rows.append(row)
            print(
                f"  {name:6s} {integrator:13s} {substeps:3d}: agree {100 * row['agreement']:6.2f} % "
                f"({100 * row['agreement_certain']:6.2f} % of certain), "
                f"fraction {100 * row['fraction']:.2f} % [{100 * lo:.2f}, {100 * hi:.2f}] "
                f"(ref {100 * ref.mean():.2f} %), {row['starts_per_second']:8.1f} starts/s",
                file=sys.stderr,
                flush=True,
            )

    def acceptable(integrator, substeps):
        mine = [r for r in rows if r["integrator"] == integrator and r["substeps"] == substeps]
        return all(
            r["agreement_certain"] >= 0.985
            and abs(r["fraction"] - r["reference_fraction"]) <= (r["fraction_ci95"][1] - r["fraction_ci95"][0]) / 2
            for r in mine
        )

    def cost(integrator, substeps):
        return sum(r["seconds"] for r in rows if r["integrator"] == integrator and r["substeps"] == substeps)

    ok = [s for s in SETTINGS if acceptable(*s)]
    choice = min(ok, key=lambda s: cost(*s)) if ok else None
    f32 = {}
    if choice is not None:
        for name in sets:
            r64 = run(name, *choice, timed=False)
            r32 = run(name, *choice, dtype=jnp.float32)
            f32[name] = {
                "agreement_with_float64": float(np.mean(r32.converged == r64.converged)),
                "agreement_with_reference": float(np.mean(r32.converged == refs[name])),
                "agreement_certain": float(np.mean(r32.converged[certain[name]] == refs[name][certain[name]])),
                "starts_per_second": r32.converged.size / r32.seconds,
            }

    rule = {}
    if args.rule:
        rule = _rule_check(system, exp, sets, tol, np)

    print("\n| set | integrator | sub-steps | verdicts agreeing | on certain starts | converged (95 % CI) | starts/s |")
    print("|---|---|---|---|---|---|---|")
    for r in rows:
        lo, hi = r["fraction_ci95"]
        print(
            f"| {r['set']} | {r['integrator']} | {r['substeps']} | {100 * r['agreement']:.2f} % | "
            f"{100 * r['agreement_certain']:.2f} % | "
            f"{100 * r['fraction']:.2f} % ({100 * lo:.2f}–{100 * hi:.2f}) | {r['starts_per_second']:.0f} |"
        )
    for name, ref in refs.items():
        f = floor[name]
        print(
            f"reference {name}: ETDRK4 x 100, converged {100 * ref.mean():.2f} %; it agrees with itself "
            f"{100 * f['one_count_shift']:.2f} % under a one-count shift, {100 * f['half_the_substeps']:.2f} % at "
            f"half the sub-steps; {100 * f['certain']:.2f} % of its starts are certain"
        )
    print(f"cheapest acceptable setting: {choice}")
    for name, v in f32.items():
        print(
            f"float32 at {choice} ({name}): {100 * v['agreement_with_float64']:.2f} % agree with float64, "
            f"{100 * v['agreement_with_reference']:.2f} % with the reference ({100 * v['agreement_certain']:.2f} % of "
            f"its certain starts), {v['starts_per_second']:.0f} starts/s"
        )
    for name, v in rule.items():
        print(f"verdict rule ({name}): {v}")
    if args.json:
        doc = {
            "rows": rows,
            "reference": list(REFERENCE),
            "reference_fraction": {k: float(v.mean()) for k, v in refs.items()},
            "noise_floor": floor,
            "choice": choice,
            "float32": f32,
            "rule": rule,
            "devices": jax.device_count(),
            "jax": jax.__version__,
        }
        Path(args.json).write_text(json.dumps(doc, indent=2))
    return 0


def _rule_check(system, exp, sets, tol, np):
    """The sweep's verdict rule against the final-window rule, both in numpy on the same stored
    25-sub-step ETDRK4 trajectories (so only the rule differs), and the sweep itself against its rule."""
    import jax
    import jax.numpy as jnp

    import idapbc_jax as ij
    from idapbc_jax.doa import initial_states, sweep

    out = {}
    for name, (starts, duration) in sets.items():
        n = ij.sample_count(duration, exp.sample_period)
        res = sweep(system, exp, starts, duration, tol)

        def states(x):  # the states at the checks t = Ts .. N Ts
            tr = ij.rollout(system, exp, x, n)
            return jnp.concatenate([tr.x[1:, :4], tr.x_final[None, :4]])

        roll = jax.jit(jax.vmap(states))
        x0 = initial_states(system, starts)
        xs = np.concatenate([np.asarray(roll(x0[i : i + 256])) for i in range(0, len(starts), 256)])
        q, p = xs[..., :2], xs[..., 2:4]
        dq = np.asarray(
            jax.vmap(jax.vmap(lambda a, b: ij.velocities(system.rig, a, b)))(jnp.asarray(q), jnp.asarray(p))
        )
        e = np.stack([q[..., 0] - exp.qd1, np.remainder(q[..., 1], 2 * np.pi) - np.pi, dq[..., 0], dq[..., 1]], -1)
        inside = np.all(np.abs(e) <= [tol.angle, tol.angle, tol.velocity, tol.velocity], axis=-1)
        beyond = np.any(np.abs(e) > [tol.fail_arm, tol.fail_angle, tol.fail_velocity, tol.fail_velocity], axis=-1)
        w = tol.window_samples(exp.sample_period)
        final = inside[:, -w:].all(axis=1)
        latched = np.zeros(len(starts), bool)
        for i in range(len(starts)):
            run = 0
            for k in range(n):
                if beyond[i, k]:
                    break
                run = run + 1 if inside[i, k] else 0
                if run >= w:
                    latched[i] = True
                    break
        out[name] = {
            "rule_agreement": float(np.mean(final == latched)),
            "converged_by_the_final_window_only": int(np.sum(final & ~latched)),
            "converged_by_the_sweep_rule_only": int(np.sum(latched & ~final)),
            "final_window_fraction": float(final.mean()),
            "sweep_rule_fraction": float(latched.mean()),
            "sweep_against_its_rule": float(np.mean(res.converged == latched)),
        }
    return out


if __name__ == "__main__":
    sys.exit(main())
