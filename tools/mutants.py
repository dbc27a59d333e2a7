"""Fault injection, by hand: put one deliberate fault at a time into a copy of the code and check
that the test suite catches it.

    python tools/mutants.py [--only NAME ...] [--json FILE]

Each fault is a textual replacement in one file of a fresh copy of the working tree (the tree
itself is never touched). The tests named with it run first (with ``-x``); a fault they miss is
run against the whole suite before it is called a survivor. Prints a table: the fault, the tests
that caught it, the seconds it took. Exit status 1 if any fault survives.
"""

from __future__ import annotations

import argparse
import json
import os
import shutil
import subprocess
import sys
import tempfile
import time
from pathlib import Path
from typing import NamedTuple

REPO = Path(__file__).resolve().parents[1]


class Fault(NamedTuple):
    name: str
    path: str
    old: str
    new: str
    tests: tuple[str, ...]


FAULTS = (
    Fault(
        "Coriolis term's sign",
        "idapbc_jax/_plant.py",
        "-0.5 * (dm11 * dq1**2 + 2.0 * dm12 * dq1 * dq2)",
        "-0.5 * (dm11 * dq1**2 - 2.0 * dm12 * dq1 * dq2)",
        ("tests/test_plant_reference.py",),
    ),
    Fault(
        "k1 and k2 swapped in r3",
        "idapbc_jax/_furuta_design.py",
        "r3 = k1 * a1 * a3 - k1**2 * k2 * a3**2",
        "r3 = k2 * a1 * a3 - k2**2 * k1 * a3**2",
        ("tests/test_design.py",),
    ),
    Fault(
        "observer's coupling to the passive output dropped",
        "idapbc_jax/_observer.py",
        "return dq1 - y - dahl_decay_rate(friction, dq1) * zhat",
        "return dq1 - dahl_decay_rate(friction, dq1) * zhat",
        ("tests/test_certificate.py::test_hd_total_never_increases_along_trajectories",),
    ),
    Fault(
        "encoder quantiser off",
        "idapbc_jax/_twin.py",
        "    if counts is None:\n        return angle\n    step",
        "    if True:\n        return angle\n    step",
        ("tests/test_twin.py::test_quantize",),
    ),
    Fault(
        "one multiple-shooting window too few",
        "identification/_fit.py",
        "nwin = (log.t.size - 1) // W",
        "nwin = (log.t.size - 1) // W - 1",
        ("tests/test_identification_fit.py::test_shooting_windows_tile_the_whole_log",),
    ),
    Fault(
        "Dahl bristle relaxes the wrong way",
        "idapbc_jax/_dahl.py",
        "return dq1 - dahl_decay_rate(friction, dq1) * z",
        "return dq1 + dahl_decay_rate(friction, dq1) * z",
        ("tests/test_plant_reference.py",),
    ),
    Fault(
        "friction compensation's sign",
        "idapbc_jax/_closed_loop.py",
        "return friction.fv * dq1 + friction.sigma0 * zhat",
        "return -(friction.fv * dq1 + friction.sigma0 * zhat)",
        ("tests/test_certificate.py::test_rate_equals_closed_form",),
    ),
    Fault(
        "torque saturation ignored",
        "idapbc_jax/_closed_loop.py",
        "u = jnp.clip(u, -experiment.torque_limit, experiment.torque_limit)",
        "u = u",
        ("tests/test_twin.py::test_torque_saturated_and_held", "tests/test_cli.py::test_simulate_sampled_csv_and_plot"),
    ),
    Fault(
        "backward difference over two samples",
        "idapbc_jax/_twin.py",
        "v_raw = (q_m - q_prev) / ts",
        "v_raw = (q_m - q_prev) / (2 * ts)",
        ("tests/test_twin.py::test_measurements_are_quantised_and_velocities_are_backward_differences",),
    ),
    Fault(
        "(A3) bound at the edge only, as printed",
        "idapbc_jax/_furuta_design.py",
        "return k3_bound_on(rig, gains, epsilon(rig, gains) - delta)",
        "return k3_bound_at(rig, gains, epsilon(rig, gains) - delta)",
        ("tests/test_design.py::test_design_holds_for_random_gains_with_k1_not_k2",),
    ),
    Fault(
        "DoA window ignored",
        "idapbc_jax/doa/_sweep.py",
        "jnp.where(inside & (now - last >= n_window), CONVERGED, UNDECIDED)",
        "jnp.where(inside, CONVERGED, UNDECIDED)",
        ("tests/test_doa.py::test_classification_matches_the_stored_trajectory",),
    ),
    Fault(
        "DoA state not frozen at the verdict",
        "idapbc_jax/doa/_sweep.py",
        "keep = lambda new, old: jnp.where(active, new, old)  # noqa: E731",
        "keep = lambda new, old: new  # noqa: E731",
        ("tests/test_doa.py::test_early_exit_gives_the_verdicts_of_the_whole_duration",),
    ),
    Fault(
        "identifiability: the standard error's verdict forced to identifiable",
        "identification/_fit.py",
        'ok = k == "offset" or rel <= prob.settings.max_rel_std',
        "ok = True",
        ("tests/test_identification_fit.py::test_sigma0_the_data_cannot_see_is_flagged_by_its_standard_error",),
    ),
    Fault(
        "identification: the misfit warning off",
        "identification/_fit.py",
        "MISFIT_LOSS = 10.0",
        "MISFIT_LOSS = 1e300",
        ("tests/test_identification_robust.py::test_a_model_that_cannot_explain_the_log_says_so",),
    ),
    Fault(
        "twin: the controller converts velocities with the plant's rig, not its model",
        "idapbc_jax/_twin.py",
        "p_est = momenta(model, q_m, v_est)",
        "p_est = momenta(rig, q_m, v_est)",
        ("tests/test_twin.py::test_model_rig_is_what_the_controller_computes_with_and_the_plant_ignores",),
    ),
    Fault(
        "Lyapunov level from the strip's ends only (an inner pass ignored)",
        "idapbc_jax/_lyapunov.py",
        "pass_left, pass_right = float(np.max(m_left)), float(np.max(m_right))",
        "pass_left, pass_right = float(m_left[0]), float(m_right[-1])",
        ("tests/test_doa.py::test_lyapunov_level_set_by_an_inner_pass",),
    ),
    Fault(
        "CLI angles in degrees read as radians twice",
        "idapbc_jax/cli/_types.py",
        "        return math.radians(v)\n",
        "        return math.radians(math.radians(v))\n",
        ("tests/test_doa.py::test_cli_doa_writes_result_summary_and_plots",),
    ),
)


def _copy_tree(dst: Path) -> None:
    ignore = shutil.ignore_patterns(".git", "__pycache__", "*.egg-info", ".ruff_cache", ".mypy_cache", "results")
    shutil.copytree(REPO, dst, ignore=ignore)


def _pytest(tree: Path, tests: list[str], env: dict) -> tuple[bool, str]:
    r = subprocess.run(
        [sys.executable, "-m", "pytest", "-x", "-q", "-p", "no:cacheprovider", *tests],
        cwd=tree,
        env=env,
        capture_output=True,
        text=True,
    )
    failed = [ln.split(" ")[1] for ln in r.stdout.splitlines() if ln.startswith("FAILED ")]
    return r.returncode != 0, ", ".join(f.replace("tests/", "") for f in failed[:1]) or r.stdout[-200:]


def run(fault: Fault, shared: Path) -> dict:
    t0 = time.perf_counter()
    with tempfile.TemporaryDirectory(prefix="mutant-") as tmp:
        tree = Path(tmp) / REPO.name
        _copy_tree(tree)
        target = tree / fault.path
        text = target.read_text()
        if text.count(fault.old) != 1:
            raise SystemExit(f"{fault.name}: the text to replace is not found once in {fault.path}")
        target.write_text(text.replace(fault.old, fault.new))
        env = dict(os.environ, PYTHONPATH=str(tree), IDAPBC_SHARED=str(shared), MPLBACKEND="Agg")
        caught, by = _pytest(tree, list(fault.tests), env)
        if not caught:
            caught, by = _pytest(tree, ["tests"], env)
    return {"fault": fault.name, "file": fault.path, "caught": caught, "by": by, "seconds": time.perf_counter() - t0}


def main() -> int:
    ap = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    ap.add_argument("--only", nargs="+", default=None, help="run only the faults whose names contain these words")
    ap.add_argument("--json", default=None, help="also write the table to this JSON file")
    args = ap.parse_args()
    shared = Path(os.environ.get("IDAPBC_SHARED", REPO.parent / "shared"))
    faults = [f for f in FAULTS if not args.only or any(w in f.name for w in args.only)]
    rows = []
    print("| fault | file | caught by | s |\n|---|---|---|---|", flush=True)
    for f in faults:
        row = run(f, shared)
        rows.append(row)
        verdict = row["by"] if row["caught"] else "**SURVIVED**"
        print(f"| {f.name} | `{f.path}` | {verdict} | {row['seconds']:.0f} |", flush=True)
    if args.json:
        Path(args.json).write_text(json.dumps(rows, indent=2) + "\n")
    return 0 if all(r["caught"] for r in rows) else 1


if __name__ == "__main__":
    sys.exit(main())
