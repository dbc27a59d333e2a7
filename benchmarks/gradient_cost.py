"""Gradient cost and training fidelity of the tuning objective, scheme by scheme.

Run: python benchmarks/gradient_cost.py [--starts 128] [--horizon 5] [--json FILE]
     python benchmarks/gradient_cost.py --agreement [--gain-sets 6] [--starts 128] [--finer]
     python benchmarks/gradient_cost.py --tune [--steps 15] [--starts 8] [--seeds 0 1 2]

**Cost** (the default): for each plant scheme (ETDRK4 x 25, the evaluation twin; ETDRK4 x 5;
midpoint x 3, the sweep's), on the dithered sampled twin from ``--starts`` starts of tuning's
default box over ``--horizon`` s, the seconds of

* the forward rollout costs (``tuning.rollout_costs``, no checkpointing) and
* the reverse-mode gradient of the batch cost (``tuning.batch_cost``) in the five gains,

side by side with the same two computations in the rollout of before (the ETDRK4 stages in a
``lax.scan``, one checkpoint per sample; rebuilt here from ``closed_loop_stepper``), with the
compile seconds and the memory XLA reserves for the gradient's temporaries. Each time is the
best of ``--repeat`` calls after the compiling one.

**Agreement** (``--agreement``): for each scheme, at the paper's gains and ``--gain-sets``
admissible gain sets drawn log-uniformly within a factor 1.5 of them (seed 0), the batch cost
and its gradient in log-gains (the direction the optimiser follows) against the evaluation twin's
(ETDRK4 x 25, the same starts and dither): the relative cost difference and the cosine of the
two gradients. ``--finer`` adds ETDRK4 x 50, the evaluation twin at half its step, whose cosine
with the evaluation twin is how well that twin's own gradient direction is defined at each set
(the floor a cheaper scheme is judged against).

**Tuning** (``--tune``): tune from the paper's gains on each scheme, as ``tuning.tune`` does (the
command line's 8 training starts and 15 steps), and judge the tuned gains on 32 held-out starts
in the exact twin (BENCHMARKS.md, "Gradient cost").
"""

from __future__ import annotations

import argparse
import json
import math
import time

import jax

jax.config.update("jax_enable_x64", True)

import jax.numpy as jnp  # noqa: E402
import numpy as np  # noqa: E402

import idapbc_jax as ij  # noqa: E402
import tuning as tn  # noqa: E402
from idapbc_jax.doa import RandomStarts, initial_states  # noqa: E402
from idapbc_jax.twin import closed_loop_stepper, encoder_model, run_stepper, sample_periods  # noqa: E402

SCHEMES = (("etdrk4", 25), ("etdrk4", 5), ("midpoint", 3))


def _best(f, arg, repeat: int) -> float:
    times = []
    for _ in range(repeat):
        t0 = time.perf_counter()
        jax.block_until_ready(f(arg))
        times.append(time.perf_counter() - t0)
    return min(times)


def _compiled(f, arg):
    t0 = time.perf_counter()
    c = jax.jit(f).lower(arg).compile()
    return c, time.perf_counter() - t0


def _before_ise(system, exp, starts, n, key, remat: bool):
    """The mean tracking ISE through the rollout of before: stages in a scan, one checkpoint per sample."""

    def one(x0, k):
        loop = closed_loop_stepper(
            system,
            exp,
            "sampled",
            encoder_model(exp, k, n, x0.dtype),
            unroll=False,
            periods=sample_periods(exp, k, n, x0.dtype),
        )
        xs, us, _ = run_stepper(loop, x0, n, remat)
        e1, e2 = xs[:, 0] - exp.qd1, xs[:, 1] - jnp.pi
        return exp.sample_period * jnp.sum(e1**2 + 4.0 * e2**2 + 0.01 * us**2)

    return jnp.mean(jax.vmap(one)(starts, jax.random.split(key, starts.shape[0])))


def _now_ise(system, exp, starts, n, key, remat: bool):
    """The same through :func:`idapbc_jax.rollout` as it is now."""

    def one(x0, k):
        ro = ij.rollout(system, exp, x0, n, key=k, remat=remat)
        e1, e2 = ro.x[:, 0] - exp.qd1, ro.x[:, 1] - jnp.pi
        return exp.sample_period * jnp.sum(e1**2 + 4.0 * e2**2 + 0.01 * ro.u**2)

    return jnp.mean(jax.vmap(one)(starts, jax.random.split(key, starts.shape[0])))


def _setup(n_starts: int, horizon: float, integrator: str, substeps: int):
    system = ij.System()
    exp = ij.Experiment(integrator=integrator, substeps=substeps).differentiable(dither=True)
    box = RandomStarts(tn.TRAINING_RANGES, n=n_starts, seed=tn.stream_seed(0, "training_starts"), relative=True)
    starts = jnp.asarray(initial_states(system, box.points(exp)))
    return system, exp, starts, ij.sample_count(horizon, exp.sample_period), tn.stream_key(0, "dither")


def cost(args) -> list[dict]:
    rows = []
    for integrator, substeps in SCHEMES:
        system, exp, starts, n, key = _setup(args.starts, args.horizon, integrator, substeps)
        g0 = system.gains

        def with_gains(g):
            return system.replace(gains=g)

        row: dict = {"scheme": f"{integrator} x {substeps}"}
        programs = {
            "forward": lambda g: tn.rollout_costs(with_gains(g), exp, starts, n, key=key)[0],
            "gradient": jax.grad(lambda g: tn.batch_cost(with_gains(g), exp, starts, n, key=key)),
            "forward_ise": lambda g: _now_ise(with_gains(g), exp, starts, n, key, False),
            "gradient_ise": jax.grad(lambda g: _now_ise(with_gains(g), exp, starts, n, key, True)),
            "before_forward_ise": lambda g: _before_ise(with_gains(g), exp, starts, n, key, False),
            "before_gradient_ise": jax.grad(lambda g: _before_ise(with_gains(g), exp, starts, n, key, True)),
        }
        for name, f in programs.items():
            c, compile_s = _compiled(f, g0)
            c(g0)
            row[f"{name}_s"] = _best(c, g0, args.repeat)
            row[f"{name}_compile_s"] = compile_s
            if name.startswith(("gradient", "before_gradient")):
                row[f"{name}_temp_MB"] = c.memory_analysis().temp_size_in_bytes / 1e6
        row["ratio"] = row["gradient_s"] / row["forward_s"]
        row["ratio_ise"] = row["gradient_ise_s"] / row["forward_ise_s"]
        row["before_ratio_ise"] = row["before_gradient_ise_s"] / row["before_forward_ise_s"]
        rows.append(row)
        print(
            f"{row['scheme']:>14}: objective forward {row['forward_s']:.3f} s, gradient {row['gradient_s']:.3f} s "
            f"({row['ratio']:.2f}x, {row['gradient_temp_MB']:.0f} MB, compile {row['gradient_compile_s']:.1f} s); "
            f"ISE forward/gradient now {row['forward_ise_s']:.3f}/{row['gradient_ise_s']:.3f} s "
            f"({row['ratio_ise']:.2f}x), before {row['before_forward_ise_s']:.3f}/{row['before_gradient_ise_s']:.3f} s "
            f"({row['before_ratio_ise']:.2f}x, {row['before_gradient_ise_temp_MB']:.0f} MB, "
            f"compile {row['before_gradient_ise_compile_s']:.1f} s)",
            flush=True,
        )
    return rows


def _gain_sets(k: int, rig: ij.Rig) -> list[ij.Gains]:
    rng = np.random.default_rng(0)
    paper = ij.Gains()
    names = ij.GAIN_NAMES
    sets = [paper]
    while len(sets) < k + 1:
        f = np.exp(rng.uniform(-math.log(1.5), math.log(1.5), len(names)))
        g = ij.Gains(**{n: getattr(paper, n) * float(x) for n, x in zip(names, f)})
        if tn.satisfies(rig, g, tn.GainConstraints()):
            sets.append(g)
    return sets


def agreement(args) -> list[dict]:
    names = ij.GAIN_NAMES
    ref_setup = _setup(args.starts, args.horizon, *SCHEMES[0])
    gain_sets = _gain_sets(args.gain_sets, ref_setup[0].rig)

    def programs(setup):
        system, exp, starts, n, key = setup

        def of_log(lg):
            g = ij.Gains(**{nm: jnp.exp(lg[i]) for i, nm in enumerate(names)})
            return tn.batch_cost(system.replace(gains=g), exp, starts, n, key=key)

        return jax.jit(jax.value_and_grad(of_log))

    def log_gains(g):
        return jnp.log(jnp.asarray([getattr(g, nm) for nm in names]))

    ref = programs(ref_setup)
    ref_vals = [ref(log_gains(g)) for g in gain_sets]
    rows = []
    schemes = ((("etdrk4", 50),) if args.finer else ()) + SCHEMES[1:]
    for integrator, substeps in schemes:
        f = programs(_setup(args.starts, args.horizon, integrator, substeps))
        for i, g in enumerate(gain_sets):
            (j, dj), (j_ref, dj_ref) = f(log_gains(g)), ref_vals[i]
            cos = float(jnp.dot(dj, dj_ref) / (jnp.linalg.norm(dj) * jnp.linalg.norm(dj_ref)))
            row = {
                "scheme": f"{integrator} x {substeps}",
                "gain_set": i,
                "gains": g.as_dict(),
                "cost": float(j),
                "reference_cost": float(j_ref),
                "relative_cost_difference": float((j - j_ref) / j_ref),
                "gradient_cosine": cos,
            }
            rows.append(row)
            print(
                f"{row['scheme']:>14} gains {i}: J {row['cost']:.5f} vs {row['reference_cost']:.5f} "
                f"({100 * row['relative_cost_difference']:+.3f} %), gradient cosine {cos:.5f}",
                flush=True,
            )
    return rows


def tune_by_scheme(args) -> list[dict]:
    """Tune from the paper's gains on each scheme (``--steps`` Adam steps, ``--starts`` training
    starts of the stream ``training_starts`` of seed 0, dithered), judge the tuned gains on 32
    held-out starts (stream ``held_out_starts``) in the exact twin (ETDRK4 x 25, rounding encoders)."""
    system = ij.System()
    exact = ij.Experiment()
    n = ij.sample_count(args.horizon, exact.sample_period)
    rows = []
    for seed in args.seeds:
        train_box = RandomStarts(
            tn.TRAINING_RANGES, n=args.starts, seed=tn.stream_seed(seed, "training_starts"), relative=True
        )
        held_box = RandomStarts(tn.TRAINING_RANGES, n=32, seed=tn.stream_seed(seed, "held_out_starts"), relative=True)
        train = jnp.asarray(initial_states(system, train_box.points(exact)))
        held = jnp.asarray(initial_states(system, held_box.points(exact)))
        settings = tn.TuneSettings(
            optimiser=tn.OptimiserSettings(steps=args.steps),
            objective=tn.ObjectiveSettings(horizon=args.horizon),
            seed=seed,
        )
        table1 = tn.cost_report(system, exact, held, n)["mean_cost"]
        print(f"seed {seed}, Table I: held-out cost {table1:.5f}", flush=True)
        for integrator, substeps in SCHEMES:
            exp = exact.replace(integrator=integrator, substeps=substeps)
            t0 = time.perf_counter()
            res = tn.tune(system, exp, train, settings, progress=lambda m: None)
            seconds = time.perf_counter() - t0
            cost = tn.cost_report(system.replace(gains=res.tuned), exact, held, n)["mean_cost"]
            row = {
                "seed": seed,
                "scheme": f"{integrator} x {substeps}",
                "seconds": seconds,
                "first_step_s": res.history[0]["seconds"],
                "held_out_cost": cost,
                "table1_held_out_cost": table1,
                "tuned": res.tuned.as_dict(),
            }
            rows.append(row)
            print(
                f"{row['scheme']:>14}: tuned in {seconds:.1f} s (step 0 {row['first_step_s']:.1f} s), held-out cost "
                f"{cost:.5f} ({100 * (cost / table1 - 1):+.1f} % against Table I)",
                flush=True,
            )
    for integrator, substeps in SCHEMES:
        mine = [r for r in rows if r["scheme"] == f"{integrator} x {substeps}"]
        gain = np.mean([r["held_out_cost"] / r["table1_held_out_cost"] - 1 for r in mine])
        secs = np.mean([r["seconds"] for r in mine])
        print(f"{integrator} x {substeps}: mean {100 * gain:+.1f} % against Table I, mean {secs:.1f} s per tune")
    return rows


def main() -> int:
    ap = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    ap.add_argument("--starts", type=int, default=None, help="starts (default 128 for cost, 16 for agreement)")
    ap.add_argument("--horizon", type=float, default=5.0, help="rollout horizon [s] (default 5)")
    ap.add_argument("--repeat", type=int, default=3)
    ap.add_argument("--agreement", action="store_true", help="the schemes' cost and gradient against ETDRK4 x 25")
    ap.add_argument("--gain-sets", type=int, default=6)
    ap.add_argument(
        "--finer", action="store_true", help="with --agreement: also ETDRK4 x 50, the twin at half its step"
    )
    ap.add_argument("--tune", action="store_true", help="tune on each scheme, judge in the exact twin")
    ap.add_argument("--steps", type=int, default=15, help="Adam steps of --tune (default 15)")
    ap.add_argument("--seeds", type=int, nargs="+", default=[0, 1, 2], help="seeds of --tune (default 0 1 2)")
    ap.add_argument("--json", default=None)
    args = ap.parse_args()
    if args.starts is None:
        args.starts = 8 if args.tune else 128
    rows = agreement(args) if args.agreement else tune_by_scheme(args) if args.tune else cost(args)
    if args.json:
        with open(args.json, "w") as f:
            doc = {"rows": rows, "settings": vars(args), "jax": jax.__version__, "numpy": np.__version__}
            json.dump(doc, f, indent=1)
    return 0


if __name__ == "__main__":
    raise SystemExit(main())
