"""The benchmark's numba model is the same model as the JAX twin (so its timings compare like with like)."""

import math
import sys

import jax
import jax.numpy as jnp
import numpy as np
import pytest
from conftest import REPO

import idapbc_jax as ij
from idapbc_jax.twin import FilteredDifference

sys.path.insert(0, str(REPO))
nm = pytest.importorskip("benchmarks.numba_model")


@pytest.mark.slow
def test_numba_model_matches_rollout_sampled():
    system, exp = ij.System(), ij.Experiment()
    rng = np.random.default_rng(4)
    starts = [
        (exp.qd1 + rng.uniform(-0.5, 0.5), math.pi + rng.uniform(-0.4, 0.4), rng.uniform(-1, 1), rng.uniform(-2, 2))
        for _ in range(6)
    ]
    x0 = np.stack([np.asarray(ij.initial_state(system.rig, *s, 1e-4, -5e-5)) for s in starts])
    got = nm.rollout_batch(nm.pack(system, exp), x0, 40, exp.substeps, 0)
    ref = jax.vmap(lambda x: ij.rollout_sampled(system, exp, x, 40).x_final)(jnp.asarray(x0))
    np.testing.assert_allclose(got, np.asarray(ref), rtol=1e-9, atol=1e-12)
    # and with other gains and friction (the parameter vector is read, not baked in)
    other = ij.System(friction=ij.Dahl(sigma0=1500.0, fc=0.5, fv=0.3), gains=ij.Gains(kv=8.0, kp=0.3))
    got = nm.rollout_batch(nm.pack(other, exp), x0, 40, exp.substeps, 0)
    ref = jax.vmap(lambda x: ij.rollout_sampled(other, exp, x, 40).x_final)(jnp.asarray(x0))
    np.testing.assert_allclose(got, np.asarray(ref), rtol=1e-9, atol=1e-12)
    # a damped pendulum driven through a motor (back-EMF compensated by the driver, volts saturating)
    motor = ij.Motor(kt=0.3, km=0.3, R=2.0, voltage_limit=20.0)
    driven = other.replace(rig=other.rig.replace(b2=0.004), motor=motor)
    got = nm.rollout_batch(nm.pack(driven, exp), x0, 40, exp.substeps, 0)
    ref = jax.vmap(lambda x: ij.rollout_sampled(driven, exp, x, 40).x_final)(jnp.asarray(x0))
    np.testing.assert_allclose(got, np.asarray(ref), rtol=1e-9, atol=1e-12)
    assert not np.allclose(got, nm.rollout_batch(nm.pack(other, exp), x0, 40, exp.substeps, 0), atol=1e-6)
    # the filtered velocity estimate (the design's, where it adopts it): a corner of 30 rad/s
    filt = exp.replace(velocity_estimator=FilteredDifference(cutoff=30.0))
    got = nm.rollout_batch(nm.pack(other, filt), x0, 40, exp.substeps, 0)
    ref = jax.vmap(lambda x: ij.rollout_sampled(other, filt, x, 40).x_final)(jnp.asarray(x0))
    np.testing.assert_allclose(got, np.asarray(ref), rtol=1e-9, atol=1e-12)
    assert not np.allclose(got, nm.rollout_batch(nm.pack(other, exp), x0, 40, exp.substeps, 0), atol=1e-6)


@pytest.mark.parametrize("integrator", ["semi-implicit", "midpoint"])
def test_numba_cheap_schemes_match_the_jax_twin(integrator):
    system = ij.System(rig=ij.Rig(b2=0.004), motor=ij.Motor(kt=0.3, km=0.3, R=2.0, voltage_limit=20.0))
    exp = ij.Experiment(integrator=integrator, substeps=5)
    rng = np.random.default_rng(5)
    starts = [
        (exp.qd1 + rng.uniform(-0.5, 0.5), math.pi + rng.uniform(-0.4, 0.4), rng.uniform(-1, 1), rng.uniform(-2, 2))
        for _ in range(6)
    ]
    x0 = np.stack([np.asarray(ij.initial_state(system.rig, *s, 1e-4, -5e-5)) for s in starts])
    got = nm.rollout_batch(nm.pack(system, exp), x0, 40, exp.substeps, nm.SCHEMES[integrator])
    ref = jax.vmap(lambda x: ij.rollout_sampled(system, exp, x, 40).x_final)(jnp.asarray(x0))
    np.testing.assert_allclose(got, np.asarray(ref), rtol=1e-9, atol=1e-12)


@pytest.mark.slow
def test_rollouts_benchmark_runs_and_reports_the_per_substep_comparison(tmp_path):
    """The benchmark script itself, on a few starts: every row is measured and the JSON written."""
    import json
    import subprocess

    out = tmp_path / "r.json"
    env = {"JAX_PLATFORMS": "cpu", "PATH": "/usr/bin:/bin", "IDAPBC_NO_CACHE": "1"}
    proc = subprocess.run(
        [
            sys.executable,
            "benchmarks/rollouts.py",
            "--starts",
            "8",
            "--scipy-starts",
            "1",
            "--duration",
            "0.6",
            "--json",
            str(out),
        ],
        cwd=REPO,
        env=env,
        capture_output=True,
        text=True,
        timeout=600,
    )
    assert proc.returncode == 0, proc.stderr[-2000:]
    doc = json.loads(out.read_text())
    methods = [r["method"] for r in doc["rows"]]
    assert any(m.startswith("numba") and "x" in m for m in methods) and len(doc["per_substep"]) == 3
    assert all(r["rate"] > 0 for r in doc["rows"]) and "per plant sub-step" in proc.stdout


def test_the_emps_runs_plants_differ_by_the_benchmarks_own_inverse_model(shared_dir):
    """The independent EMPS check's inverse-model least squares: on DATA_EMPS it reproduces the
    reference published with the data (SOURCE.md) to within 1 % in M and 2 % in Fv and Fc
    (measured 0.01 %, 1.0 %, 1.0 %); fitted
    to DATA_EMPS_PULSES alone, M and Fv move by many of their standard errors (measured 16 and 4.4),
    which is why no rigid-body model trained on DATA_EMPS follows PULSES to the published baselines
    (BENCHMARKS.md)."""
    emps = pytest.importorskip("benchmarks.emps_independent")
    folder = shared_dir / "data" / "emps"
    fits = {}
    for name in ("DATA_EMPS.mat", "DATA_EMPS_PULSES.mat"):
        _, q, force, dt = emps.load(folder / name)
        fits[name] = emps.idim_ls(q, force, dt)
    train, test = fits["DATA_EMPS.mat"], fits["DATA_EMPS_PULSES.mat"]
    ref = emps.REFERENCE
    for k, tol in (("M", 0.01), ("Fc", 0.02), ("Fv", 0.02)):
        assert abs(train["values"][k] / ref[k] - 1) < tol, (k, train)
    for k in ("M", "Fv"):
        gap = abs(test["values"][k] - train["values"][k])
        assert gap > 3 * math.hypot(test["std"][k], train["std"][k]), (k, train, test)


@pytest.mark.parametrize(
    "script, argv, words",
    [
        ("design_rigs", ["--only", "1,x"], "error: argument --only"),
        ("design_rigs", ["--only", "-1"], "error: argument --only"),
        ("design_rigs", ["--only", ""], "error: argument --only"),
        ("design_search", ["--only", "1,x"], "error: argument --only"),
        ("design_search", ["--candidates", "0"], "--candidates must be >= 1"),
        ("design_search", ["--spread", "1"], "--spread > 1"),
    ],
)
def test_the_rig_benchmarks_refuse_bad_arguments_in_one_line(script, argv, words, capsys):
    import importlib

    main = importlib.import_module(f"benchmarks.{script}").main
    with pytest.raises(SystemExit) as e:
        main(argv)
    assert e.value.code == 2
    err = capsys.readouterr().err.strip().splitlines()
    assert words in err[-1] and "Traceback" not in "\n".join(err)
