"""``idapbc doa``: the domain of attraction by massive rollouts, from the command line.

Start components q1, q2 are angles in rad unless suffixed ``deg`` (``q2=150deg:210deg:41``); rates
in rad/s, z in rad.
"""

from __future__ import annotations

import argparse
import math
import os
import sys

import jax
import jax.numpy as jnp
import numpy as np

from idapbc_jax import Experiment, Loop, admissible_q2_halfwidth
from idapbc_jax.doa import (
    START_NAMES,
    GridStarts,
    RandomStarts,
    SweepFidelity,
    Tolerance,
    domain_of_attraction,
    fraction_text,
    refined_lattice,
    write_study,
)
from idapbc_jax.twin import method_names

from ._common import (
    CliError,
    Command,
    add_compensation_option,
    add_experiment_options,
    add_qd1_option,
    add_system_options,
    build_experiment,
    build_system,
    check_memory,
    configured,
    progress,
    provenance,
    show_progress,
    unique_names,
    warn,
)
from ._types import (
    angle,
    component_value,
    loop,
    name_value,
    named_range,
    nonneg_int,
    output_dir,
    positive_float,
    positive_int,
)

__all__ = ["DOA"]


HELP = (
    "domain of attraction: classify starts on a grid or at random as converged/failed, with settling times, "
    "against the Lyapunov estimate L_V(c*)"
)
_DEFAULT_GRID_Q2 = ("q2", (math.radians(150), math.radians(210), 41))
_DEFAULT_GRID_DQ2 = ("dq2", (-3.0, 3.0, 31))


_start_value = component_value(2 * math.pi + math.pi)  # a bare q1, q2 beyond 3π rad looks like degrees


def _args(p: argparse.ArgumentParser) -> None:
    src = p.add_mutually_exclusive_group()
    src.add_argument(
        "--grid",
        nargs="+",
        type=named_range(START_NAMES, "start component", points=True, value=_start_value),
        metavar="NAME=LO:HI:N",
        help="grid over start components q1, q2 [rad, or deg suffix], dq1, dq2 [rad/s], z [rad] "
        "(default: q2=150deg:210deg:41 dq2=-3:3:31)",
    )
    src.add_argument("--samples", type=positive_int, help="this many random starts in the --box")
    p.add_argument(
        "--box",
        nargs="+",
        type=named_range(START_NAMES, "start component", points=False, value=_start_value),
        metavar="NAME=LO:HI",
        help="box of the random starts (same units as --grid)",
    )
    p.add_argument(
        "--fixed",
        nargs="+",
        type=name_value(START_NAMES, "--fixed", value=_start_value),
        metavar="NAME=VALUE",
        default=[],
        help="values of the components not varied (default: the equilibrium q1 = qd1, q2 = pi, at rest, z = 0)",
    )
    p.add_argument("--duration", type=positive_float, default=10.0, help="simulated time per start [s] (default 10)")
    p.add_argument("--mode", type=loop, choices=Loop, default=Loop.SAMPLED, help="closed loop (default sampled)")
    add_qd1_option(p)
    add_compensation_option(p)
    p.add_argument(
        "--integrator",
        dest="sweep_integrator",
        choices=method_names("integrator"),
        default=None,
        help=f"the sweep's plant integrator (default {SweepFidelity().integrator}, measured: see BENCHMARKS.md); "
        "in --mode continuous, the integrator of the rollouts",
    )
    p.add_argument(
        "--substeps",
        dest="sweep_substeps",
        type=positive_int,
        default=None,
        help=f"the sweep's plant steps per sample (default {SweepFidelity().substeps})",
    )
    p.add_argument("--float32", action="store_true", help="run the rollouts in float32 (faster; see README)")
    p.add_argument(
        "--angle-tol",
        type=angle(0.5, "--angle-tol"),
        default=math.radians(3.0),
        help="angle tolerance [rad, or deg suffix] (default 3deg)",
    )
    p.add_argument("--velocity-tol", type=positive_float, default=0.5, help="rate tolerance [rad/s] (default 0.5)")
    p.add_argument(
        "--window", type=positive_float, default=1.0, help="how long the state must stay inside to converge [s] (1)"
    )
    p.add_argument(
        "--certify",
        action=argparse.BooleanOptionalAction,
        default=None,
        help="mark starts whose verdict flips under one encoder count or the other integrator as uncertain "
        "(default: on for grids, where only boundary starts are re-run; off for --samples)",
    )
    p.add_argument(
        "--refine",
        type=nonneg_int,
        default=0,
        metavar="LEVELS",
        help="refine the grid's boundary LEVELS times: cells whose corners disagree are split in two along "
        "every varied axis (default 0)",
    )
    p.add_argument(
        "--no-early-exit", action="store_true", help="run every chunk for the whole duration (same verdicts, slower)"
    )
    p.add_argument("--chunk", type=positive_int, default=16384, help="starts per chunk (bounds memory; default 16384)")
    p.add_argument(
        "--devices",
        type=positive_int,
        default=None,
        help="split the CPU into this many JAX devices (default: one per core); ignored on GPU",
    )
    g = p.add_argument_group("several machines (jax.distributed; run the same command on every host)")
    g.add_argument("--coordinator", default=None, help="HOST:PORT of process 0")
    g.add_argument("--num-processes", type=positive_int, default=None, help="number of processes")
    g.add_argument("--process-id", type=int, default=None, help="this process's index, 0 .. N-1")
    p.add_argument("--out", type=output_dir, required=True, help="folder for result.npz, summary.json and the PNGs")
    add_system_options(p)
    add_experiment_options(p, fidelity=False)


def _start_jax(args: argparse.Namespace) -> None:
    dist = (args.coordinator, args.num_processes, args.process_id)
    if any(v is not None for v in dist) and not all(v is not None for v in dist):
        raise CliError("--coordinator, --num-processes and --process-id go together")
    if args.process_id is not None and not 0 <= args.process_id < args.num_processes:
        raise CliError(f"--process-id must lie in 0 .. {args.num_processes - 1}, got {args.process_id}")
    n_cpu = args.devices or (len(os.sched_getaffinity(0)) if hasattr(os, "sched_getaffinity") else os.cpu_count() or 1)
    if "xla_force_host_platform_device_count" not in os.environ.get("XLA_FLAGS", ""):
        try:
            jax.config.update("jax_num_cpu_devices", int(n_cpu))
        except RuntimeError:  # JAX already ran something in this process (e.g. called from Python)
            if args.devices is not None:
                warn(f"--devices {args.devices} ignored: JAX was already started with {jax.device_count()} device(s)")
    if args.coordinator is not None:
        jax.distributed.initialize(
            coordinator_address=args.coordinator, num_processes=args.num_processes, process_id=args.process_id
        )


def _run(args: argparse.Namespace) -> int:
    if args.samples is not None and not args.box:
        raise CliError("--samples needs a --box NAME=LO:HI ...")
    if args.box and args.samples is None:
        raise CliError("--box goes with --samples N")
    if args.duration <= args.window:
        raise CliError(f"--duration {args.duration:g} s must exceed --window {args.window:g} s")
    fixed = unique_names(args.fixed, "--fixed")
    if args.samples is None:
        ranges = unique_names(args.grid or [_DEFAULT_GRID_Q2, _DEFAULT_GRID_DQ2], "--grid")
    else:
        ranges = unique_names(args.box, "--box")
    both = set(ranges) & set(fixed)
    if both:
        raise CliError(f"{', '.join(sorted(both))} is both varied and --fixed")
    if args.samples is None:
        starts: GridStarts | RandomStarts = GridStarts(ranges, fixed=fixed)
    else:
        starts = RandomStarts(ranges, fixed=fixed, n=args.samples, seed=args.seed)
        if args.refine:
            raise CliError("--refine refines a --grid, not random --samples")
    lattice = refined_lattice(starts, args.refine) if isinstance(starts, GridStarts) else None
    size = starts.size if lattice is None else lattice.size
    check_memory(size * 16 * 8 * 3, "this sweep", "use fewer starts per run")
    default = SweepFidelity()
    fidelity = SweepFidelity(args.sweep_integrator or default.integrator, args.sweep_substeps or default.substeps)
    experiment = build_experiment(args)
    if args.mode is Loop.CONTINUOUS and (args.sweep_integrator or args.sweep_substeps):
        experiment = experiment.replace(
            integrator=args.sweep_integrator or experiment.integrator,
            substeps=args.sweep_substeps or experiment.substeps,
        )
    conf = configured(args)[1]
    if (
        args.mode is Loop.SAMPLED
        and (conf.integrator, conf.substeps) != (Experiment().integrator, Experiment().substeps)
        and (args.sweep_integrator is None or args.sweep_substeps is None)
    ):
        warn(
            f"the configuration's {conf.integrator} x {conf.substeps} sub-steps are simulation's fidelity; the sweep "
            f"runs {fidelity.integrator} x {fidelity.substeps} (--integrator and --substeps, or [doa] integrator "
            "and substeps, set it)"
        )
    if float(experiment.noise_arm) > 0 or float(experiment.noise_pendulum) > 0:
        raise CliError(
            "doa sweeps are noise-free: set the position noise to 0 (--noise-arm/--noise-pendulum, --config)"
        )
    if float(experiment.sample_jitter) > 0:
        raise CliError("doa sweeps sample at the nominal period: set the jitter to 0 (--jitter, --config)")
    _start_jax(args)  # before anything computes with JAX: it sets the number of CPU devices
    system = build_system(args)
    if args.angle_tol <= 0:
        raise CliError(f"--angle-tol must be positive, got {args.angle_tol:g} rad")
    tol = Tolerance(angle=args.angle_tol, velocity=args.velocity_tol, window=args.window)
    progress(
        f"doa: {starts.size} starts, {args.mode}, {args.duration:g} s each, {'float32' if args.float32 else 'float64'}, "
        + (
            f"{fidelity.integrator} x {fidelity.substeps} sub-steps"
            if args.mode is Loop.SAMPLED
            else f"{experiment.integrator} x {experiment.substeps} sub-steps"
        )
        + (
            f", boundary refined {args.refine} times to {'x'.join(map(str, lattice.shape))}"
            if args.refine and lattice is not None
            else ""
        )
    )
    half = admissible_q2_halfwidth(system.rig, system.gains)
    q2 = starts.points(experiment)[:, 1]
    outside = int(np.sum(np.abs(np.remainder(q2, 2 * math.pi) - math.pi) >= half))
    if outside:
        progress(
            f"  {outside} of {starts.size} starts lie outside the interval where Md > 0 "
            f"(|q2 - pi| < {half:.4f} rad), where the stability proof does not apply"
        )
    study = domain_of_attraction(
        system,
        experiment,
        starts,
        duration=args.duration,
        tolerance=tol,
        mode=args.mode,
        dtype=jnp.float32 if args.float32 else None,
        chunk_size=args.chunk,
        fidelity=fidelity,
        certify=args.certify,
        refine=args.refine,
        early_exit=not args.no_early_exit,
        progress=show_progress,
        log=progress,
    )
    summary = study.summary
    if jax.process_index() == 0:
        write_study(study, args.out, provenance(args, system, experiment, {"starts": args.seed}))
    lo, hi = summary["lyapunov_q2_interval_deg"]
    print(
        f"converged {summary['converged']}/{summary['starts']}: {fraction_text(summary)}; "
        f"{summary['starts_per_second']:.1f} starts/s on {summary['devices']} device(s)"
    )
    if summary["refinement"] is not None:
        r = summary["refinement"]
        print(
            f"refined to {'x'.join(map(str, r['shape']))}: {r['evaluated']} of {r['full_grid']} starts run "
            f"({100 * r['cost_fraction']:.1f} % of the full grid)"
        )
    print(
        f"Lyapunov level c* = {summary['lyapunov_level']:.6g} J, q2 in ({lo:.2f}, {hi:.2f}) deg; "
        f"{summary['converged_in_lyapunov_estimate']}/{summary['starts_in_lyapunov_estimate']} starts inside converged, "
        f"{summary['converged_outside_lyapunov_estimate']} converged outside"
    )
    if summary.get("certificate_violations"):
        warn(
            f"{summary['certificate_violations']} of the {summary['starts_in_lyapunov_estimate']} starts inside "
            "L_V(c*) failed: the estimate certifies the continuous-time loop without saturation, not the sampled, "
            "saturated loop swept here (marked in result.npz as certificate_violation and on the figures)"
        )
    print(f"wrote {args.out}/result.npz, summary.json and PNGs", file=sys.stderr)
    return 0


DOA = Command("doa", HELP, _args, _run)
