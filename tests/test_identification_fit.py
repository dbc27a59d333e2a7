"""Identification: recovery on the twin, an honest σ0 verdict, the EMPS benchmark, gradients."""

import json
import logging
import re

import jax
import jax.numpy as jnp
import numpy as np
import pytest
from independent_joint import Truth, read, simulate_open_loop

import idapbc_jax as ij
import identification as idn
from idapbc_jax.cli import main
from identification._fit import FitSettings
from identification._problem import WindowedLog as _Problem

TRUTH = ij.Dahl(sigma0=2000.0, fc=0.6, fv=0.2)  # not the paper's values: the fit starts from those


def twin_log(tmp_path, counts_arm, duration, seed=0):
    """Open-loop twin log driven by the excitation profile, with quantisation and noise."""
    exp = ij.Experiment(counts_arm=counts_arm, substeps=10, noise_arm=0.5 * 2 * np.pi / counts_arm, noise_pendulum=2e-4)
    t, u = idn.excitation_profile(duration, exp.sample_period, TRUTH.fc)
    _, qm = jax.jit(ij.rollout_open_loop)(
        ij.System(friction=TRUTH), exp, jnp.zeros(5), jnp.asarray(u), jax.random.PRNGKey(seed)
    )
    tmp_path.mkdir(parents=True, exist_ok=True)
    path = tmp_path / f"twin_{counts_arm}.csv"
    idn.save_log_csv(path, t, np.asarray(qm), u)
    return path


@pytest.mark.slow
def test_coarse_encoder_makes_sigma0_unidentifiable_through_the_cli_with_validation(tmp_path, capsys):
    """The Furuta model through the command line, on a twin log whose arm encoder has 4096 counts:
    the presliding displacement fc/σ0 is below two counts, so σ0 is flagged (the fixed rule), while
    fc and fv land within 3 % and the fit predicts another log of the rig (--validate)."""
    fit_log, val_log = twin_log(tmp_path, 4096, 5.0, seed=0), twin_log(tmp_path / "v", 4096, 5.0, seed=1)
    argv = ["identify", str(fit_log), "--model", "furuta", "--fit", "sigma0,fc,fv", "--window", "1"]
    argv += ["--substeps", "5", "--max-iter", "20", "--gn-iter", "3", "--validate", str(val_log)]
    argv += ["--objective", "windows"]  # the windows flag σ0; the output-error stage is tested on its own
    assert main([*argv, "--out", str(tmp_path / "o")]) == 0, capsys.readouterr().err
    r = json.loads((tmp_path / "o" / "result.json").read_text())
    assert r["model"] == "furuta" and not r["params"]["sigma0"]["identifiable"]
    assert any("sigma0" in w and "identifiable" in w for w in r["warnings"])
    for k in ("fc", "fv"):
        assert abs(r["params"][k]["value"] / getattr(TRUTH, k) - 1) < 0.03, (k, r["params"][k])
    v = r["validation"]
    assert v["source"] == str(val_log) and v["r2"] > 0.98, v  # the arm read to 4096 counts
    # k steps ahead, k of two periods of the pendulum's swing (2π √(a2/a4) each), from the start of
    # each window; the paper's friction, where the fit started, predicts the other log worse
    rig = ij.Rig()
    assert v["steps"] == round(2 * 2 * np.pi * np.sqrt(rig.a2 / rig.a4) / 2.5e-3), v
    assert v["improves_on_start"] and v["start_values"]["rms"] > 2 * v["rms"], v
    assert not any("no better than" in w for w in r["warnings"])
    back = idn.FitResult.load(tmp_path / "o" / "result.json")  # the file is the result's own, read back whole
    assert back.to_json() == r and isinstance(back.model, idn.FurutaModel) and back.validation == v


def test_sigma0_the_data_cannot_see_is_flagged_by_its_standard_error(caplog):
    """A log of steady sliding in one direction (from an independent simulator, recorded from 0.3 s
    on, q̇ > 1.5 rad/s throughout): the bristle stays saturated, σ0 z = fc whatever σ0, so σ0 is
    invisible, while fc/σ0 spans many encoder counts and the fixed presliding rule cannot decide.
    The statistical verdict must flag it; fc and fv, which the log shows, are found within 1 %."""
    truth = Truth(inertia=0.0294, sigma0=2764.0, fc=0.745, fv=0.144, offset=0.0)
    dt, k = 1e-3, 300
    t = np.arange(1300) * dt
    u = truth.fc * (1.5 + 0.5 * np.sin(2 * np.pi * 3 * t))
    q = simulate_open_loop(truth, u, dt)
    assert np.diff(q[k:]).min() / dt > 1.5
    step = 2 * np.pi / 2**18
    log = idn.Log.from_arrays(t[k:] - t[k], read(q[k:], step, 0.0, np.random.default_rng(0)), u[k:])
    settings = FitSettings(window=0.5, objective="windows", multistart=False)
    jax.clear_caches()  # what the suite's earlier tests compiled is not this test's to count
    with jax.log_compiles(True), caplog.at_level(logging.WARNING):
        r = idn.fit(
            log,
            idn.JointModel(inertia=truth.inertia),
            ("sigma0", "fc", "fv"),
            settings=settings,
            progress=lambda m: None,
        )
        n_first = len(caplog.records)
        # a second fit in the same process, of other readings of the same shapes, from another start
        other = idn.Log.from_arrays(t[k:] - t[k], read(q[k:], step, 0.0, np.random.default_rng(1)), u[k:])
        idn.fit(
            other,
            idn.JointModel(inertia=truth.inertia * 1.1),
            ("sigma0", "fc", "fv"),
            settings=settings,
            progress=lambda m: None,
        )
    # each stage's program compiles once per shape: within a fit, and across fits (a second
    # compilation of one function for the same input types is a retrace: optax's weakly typed
    # initial line-search state once made the whole L-BFGS step compile again, about 10 s a fit)
    pattern = r"Compiling (jit\((?:_lbfgs_step|_lbfgs_init|_normal|_damped|_accept|residuals|jacobian|simulated|_profile_states|free_run_residuals|free_run_jacobian)\) with .*)"
    compiled = [m.group(1) for rec in caplog.records if (m := re.match(pattern, rec.getMessage()))]
    second = [m.group(1) for rec in caplog.records[n_first:] if (m := re.match(pattern, rec.getMessage()))]
    assert any(c.startswith("jit(_lbfgs_step)") for c in compiled), compiled  # 3 globals, 2 states: optax's
    assert len(compiled) == len(set(compiled)), [c[:60] for c in compiled if compiled.count(c) > 1]
    assert second == [], [c[:80] for c in second]
    assert r.values["fc"] / r.values["sigma0"] > 2 * step  # the fixed rule does not decide ...
    assert not r.identifiable["sigma0"]  # ... the standard error does
    assert any(w.startswith("sigma0 is practically unidentifiable") for w in r.warnings), r.warnings
    assert not any("presliding displacement" in w for w in r.warnings)
    for name in ("fc", "fv"):
        assert r.identifiable[name] and abs(r.values[name] / getattr(truth, name) - 1) < 0.01, (name, r.values)


EMPS_REF = {"inertia": 95.1089, "fc": 20.3935, "fv": 203.5034, "offset": -3.1648}  # IDIM-LS, SOURCE.md


@pytest.mark.slow
def test_emps_from_perturbed_starts_through_the_cli_against_the_published_reference(shared_dir, tmp_path):
    """The EMPS benchmark through the command line, started 30 % away from the published reference
    (not from the IDIM-LS guess, which already lies within 1 %), so the fit must move: its loss falls
    more than 20-fold, it lands within 10 % of the reference, and it predicts the held-out
    DATA_EMPS_PULSES run (R² > 0.99)."""
    emps = shared_dir / "data" / "emps"
    start = {"inertia": EMPS_REF["inertia"] * 1.3, "fc": EMPS_REF["fc"] * 0.7, "fv": EMPS_REF["fv"] * 1.3}
    start.update(offset=0.0, sigma0=1e5)
    argv = ["identify", str(emps / "DATA_EMPS.mat"), "--model", "joint", "--fit", "inertia,fc,fv,offset,sigma0"]
    argv += ["--set", ",".join(f"{k}={v!r}" for k, v in start.items()), "--window", "1.0", "--substeps", "1"]
    argv += [
        "--max-iter",
        "30",
        "--gn-iter",
        "3",
        "--objective",
        "windows",
        "--validate",
        str(emps / "DATA_EMPS_PULSES.mat"),
    ]
    assert main([*argv, "--out", str(tmp_path)]) == 0
    r = json.loads((tmp_path / "result.json").read_text())
    p = {k: v["value"] for k, v in r["params"].items()}
    log = idn.load_log(emps / "DATA_EMPS.mat")
    settings = FitSettings(window=1.0, substeps=1, objective="windows")
    prob = _Problem(log, idn.JointModel(), tuple(start), start, settings)
    start_loss = float(prob.loss(prob.theta0()))
    assert r["loss"] < 0.05 * start_loss, (r["loss"], start_loss)  # measured: about 80 times lower
    for k in ("inertia", "fc", "fv"):
        assert abs(p[k] / EMPS_REF[k] - 1) < 0.10, (k, p[k])
    assert abs(p["offset"] - EMPS_REF["offset"]) < 1.0
    assert r["r2"] > 0.999 and r["validation"]["r2"] > 0.99, r["validation"]
    assert len(r["correlation"]["matrix"]) == 5
    for name in ("positions.png", "residuals.png", "friction_hysteresis.png", "loss_history.png", "free_run.png"):
        assert (tmp_path / name).stat().st_size > 1000


def test_fit_loss_gradient_matches_central_differences():
    t = np.arange(400) * 2.5e-3
    u = 1.5 * np.sin(2 * np.pi * 1.0 * t)
    # a smooth synthetic joint log (no quantisation): positions from the joint model itself
    p_true = {"sigma0": 2000.0, "fc": 0.6, "fv": 0.2, "inertia": 0.03, "offset": 0.05}
    x0 = jnp.array([0.0, 0.0, 0.0])
    model = idn.JointModel(**{k: jnp.asarray(v) for k, v in p_true.items()})
    q, _ = model.simulate_window(x0, jnp.asarray(u), 2.5e-3, 4)
    log = idn.Log(t=t, q=np.concatenate([[0.0], np.asarray(q)[:-1, 0]])[:, None], u=u, dt=2.5e-3, source="synthetic")
    start = {"sigma0": 2500.0, "fc": 0.5, "fv": 0.25, "inertia": 0.035, "offset": 0.0}
    prob = _Problem(
        log, idn.JointModel(), ("sigma0", "fc", "fv", "inertia", "offset"), start, FitSettings(window=0.25, substeps=4)
    )
    th = prob.theta0()
    g = np.asarray(jax.jit(jax.grad(prob.loss))(th))
    f = jax.jit(prob.loss)
    for i in range(th.size):
        h = 1e-6 * max(1.0, abs(float(th[i])))
        fd = (float(f(th.at[i].add(h))) - float(f(th.at[i].add(-h)))) / (2 * h)
        assert g[i] == pytest.approx(fd, rel=1e-5, abs=1e-8 * np.abs(g).max()), i
    # the structured Jacobian (one tangent per window-state component) is the dense one, on the
    # joint's windows and on the Furuta plant's two-joint windows (whose Jacobian steps the
    # ETDRK4 stages in a scan, against the dense one of the stages written out)
    np.testing.assert_allclose(jax.jit(prob.jacobian)(th), jax.jacfwd(prob.residuals)(th), rtol=1e-10, atol=1e-12)
    # L-BFGS starts from the gradient 2 Jᵀr / M of that Jacobian (the reverse-mode one, above, is not compiled)
    r, jac = prob.residuals(th), prob.jacobian(th)
    np.testing.assert_allclose(2 * np.asarray(jac.T @ r) / r.size, g, rtol=1e-9, atol=1e-12 * np.abs(g).max())
    log2 = idn.Log(t=t, q=np.stack([log.q[:, 0], np.pi + 0.01 * np.sin(9 * t)], axis=1), u=u, dt=2.5e-3, source="s")
    fur = _Problem(log2, idn.FurutaModel(), ("fc", "inertia"), idn.FurutaModel().start_values(log2), FitSettings(0.1))
    th2 = fur.theta0() + 0.01
    assert fur.nwin == 9 and th2.size == 2 + 9 * 3
    np.testing.assert_allclose(jax.jit(fur.jacobian)(th2), jax.jacfwd(fur.residuals)(th2), rtol=1e-10, atol=1e-12)


def test_identify_cli_errors(tmp_path, capsys):
    bad = tmp_path / "bad.csv"
    bad.write_text("t,q,u\n0,0,0\n")
    for argv, words in [
        (["identify", str(bad), "--out", str(tmp_path / "o")], "at least"),
        (["identify", str(tmp_path / "none.csv"), "--out", str(tmp_path / "o")], "no such file"),
        (["identify", str(bad), "--fit", "sigma0,mass", "--out", str(tmp_path / "o")], "unknown parameter"),
        (["identify", str(bad), "--set", "fc=abc", "--out", str(tmp_path / "o")], "expected a number"),
        (["excite", "--duration", "-1", "--out", str(tmp_path / "p.csv")], "positive"),
        (["identify", str(bad), "--validate-horizon", "1", "--out", str(tmp_path / "o")], "give --validate"),
    ]:
        rc = main(argv)
        err = capsys.readouterr().err
        assert rc != 0 and words in err and len(err.strip().splitlines()) == 1, err


def test_excite_cli(tmp_path, capsys):
    out = tmp_path / "profile.csv"
    assert main(["excite", "--duration", "10", "--out", str(out)]) == 0
    data = np.loadtxt(out, delimiter=",", skiprows=1)
    assert data.shape == (4000, 2) and np.abs(data[:, 1]).max() <= 4.0


@pytest.mark.parametrize(
    "n, dt, window", [(400, 2.5e-3, 0.25), (1001, 1e-3, 0.1), (777, 5e-4, 0.05), (123, 2e-3, 0.06)]
)
def test_shooting_windows_tile_the_whole_log(n, dt, window):
    """Windows start at sample 0, follow each other without gaps and leave less than one window."""
    t = np.arange(n) * dt
    log = idn.Log.from_arrays(t, np.sin(t), np.cos(t))
    prob = _Problem(log, idn.JointModel(), ("fc",), idn.JointModel().start_values(log), FitSettings(window=window))
    assert prob.starts[0] == 0 and np.all(np.diff(prob.starts) == prob.W)
    last = prob.starts[-1] + prob.W  # the last sample the windows reach
    assert n - prob.W <= last + 1 <= n
    np.testing.assert_array_equal(np.asarray(prob.q_meas)[:, -1, 0], log.q[prob.starts + prob.W, 0])


@pytest.mark.slow
def test_emps_output_error_reaches_the_free_run_minimum_through_the_cli(shared_dir, tmp_path, capsys):
    """The EMPS benchmark's protocol, everything chosen on DATA_EMPS, the command's defaults (the
    windows, then the output error; BENCHMARKS.md's command): the output-error fit of the
    protocol's own criterion reaches the free-run minimum an independent least-squares fit finds
    (scipy on a numba simulator: 2.72 mm on DATA_EMPS, BENCHMARKS.md), not the worse minimum of a
    whole-log fit with its state free (6.4 mm): DATA_EMPS ≤ 3.1 mm and the PULSES free run ≤ 5.5 mm,
    printed by ``identify --validate`` and recorded in result.json; the independent simulator
    (benchmarks/emps_independent.py, its own initial state) agrees at the package's parameters."""
    emps_dir = shared_dir / "data" / "emps"
    argv = ["identify", str(emps_dir / "DATA_EMPS.mat"), "--model", "joint", "--fit", "inertia,fc,fv,offset,sigma0"]
    argv += ["--window", "1", "--validate", str(emps_dir / "DATA_EMPS_PULSES.mat")]  # the default objective
    assert main([*argv, "--out", str(tmp_path)]) == 0
    captured = capsys.readouterr()
    out = captured.out
    r = json.loads((tmp_path / "result.json").read_text())
    # the windows end far above the noise (residuals ~4e4 reading errors): they are not run again
    # from other σ0 starts, and the output error after them compares σ0 starts itself
    assert "no restart: the windows ended at residuals" in captured.err
    assert "restarts" not in r["start"] and r["objective"] == "both"
    assert r["start"]["no_restart"]["windows_loss"] > r["start"]["no_restart"]["ceiling"] == idn.RESTART_CEILING_LOSS
    train, pulses = r["training_free_run"]["rmse"], r["validation"]["free_run"]["rmse"]
    assert train <= 3.1e-3 and pulses <= 5.5e-3, (train, pulses)  # measured 2.767 and 5.10 mm
    assert f"RMSE {pulses:.4g}" in out and f"RMSE {train:.4g}" in out
    # no --joint: the EMPS files name a prismatic joint, and the results are in its units
    assert r["joint"] == "prismatic" and r["units"]["position"] == "m" and r["units"]["fc"] == "N"
    emps = pytest.importorskip("benchmarks.emps_independent")
    p = {k: v["value"] for k, v in r["params"].items()}
    kind, *_ = emps.MODELS["dahl"]
    for name, bar in (("DATA_EMPS.mat", 3.1), ("DATA_EMPS_PULSES.mat", 5.5)):
        _, q, force, dt = emps.load(emps_dir / name)
        q0, v0 = emps.initial_state(q, dt)
        params = np.array([p["inertia"], p["fv"], p["fc"], p["offset"], p["sigma0"]])
        q_sim = emps.simulate(kind, params, q0, v0, force, dt, emps.SUBSTEPS)
        assert emps.scores(q_sim, q)["rmse_mm"] <= bar, (name, emps.scores(q_sim, q))  # measured 2.74 / 5.00


def test_a_fit_that_predicts_the_validation_log_worse_than_its_start_values_says_so(tmp_path, capsys):
    """Two joints of an independent simulator: the fit of joint A's log, validated on joint B's log
    and started from B's values, predicts B worse than its start does. The command says so (a
    warning, improves_on_start false), and a horizon longer than the log is refused before work."""
    rng = np.random.default_rng(3)
    dt, n = 1e-3, 1500
    t = np.arange(n) * dt
    u = np.where(t < 0.3, 0.3 * np.sin(2 * np.pi * 3 * t), 1.2 * np.sin(2 * np.pi * 1.3 * t))
    a = Truth(inertia=0.03, sigma0=3000.0, fc=0.5, fv=0.10, offset=0.0)
    b = Truth(inertia=0.03, sigma0=3000.0, fc=0.8, fv=0.25, offset=0.0)
    for name, truth in (("a", a), ("b", b)):
        q = simulate_open_loop(truth, u, dt)
        idn.save_log_csv(tmp_path / f"{name}.csv", t, read(q, 2 * np.pi / 2**18, 0.0, rng)[:, None], u)
    argv = ["identify", str(tmp_path / "a.csv"), "--fit", "fc,fv", "--objective", "windows", "--restarts", "0"]
    argv += ["--set", ",".join(f"{k}={v!r}" for k, v in b.as_dict().items()), "--validate", str(tmp_path / "b.csv")]
    assert main([*argv, "--validate-horizon", "2", "--out", str(tmp_path / "x")]) == 2
    err = capsys.readouterr().err
    assert "longer than" in err and len(err.strip().splitlines()) == 1 and not (tmp_path / "x").exists()
    with pytest.MonkeyPatch.context() as mp:  # the threads a fit may use, from the environment
        mp.setenv("IDAPBC_THREADS", "two")
        assert main([*argv, "--out", str(tmp_path / "x")]) == 2
        err = capsys.readouterr().err
        assert "IDAPBC_THREADS must be a whole number" in err and len(err.strip().splitlines()) == 1
        assert not (tmp_path / "x").exists()
        mp.setenv("IDAPBC_THREADS", "3")
        assert idn.threads() == 3
    assert main([*argv, "--model", "furuta", "--joint", "rotary", "--out", str(tmp_path / "x")]) == 2
    err = capsys.readouterr().err
    assert (
        "--joint is for --model joint" in err and len(err.strip().splitlines()) == 1 and not (tmp_path / "x").exists()
    )
    assert main([*argv, "--validate-horizon", "0.25", "--joint", "rotary", "--out", str(tmp_path / "o")]) == 0
    captured = capsys.readouterr()
    r = json.loads((tmp_path / "o" / "result.json").read_text())
    assert (
        r["joint"] == "rotary" and r["units"]["fc"] == "N m" and r["units"]["position"] == "rad"
    )  # --joint names them
    assert r["params"]["fc"]["value"] == pytest.approx(a.fc, rel=0.02)  # the fit found A
    v = r["validation"]
    assert v["steps"] == 250 and v["windows"] == 5 and v["horizon_s"] == pytest.approx(0.25)
    assert not v["improves_on_start"] and v["rms"] > v["start_values"]["rms"], v
    assert any("no better than the values the fit started from" in w for w in r["warnings"])
    assert "no better than" in captured.err and "250-step" in captured.out
    assert (tmp_path / "o" / "prediction.png").stat().st_size > 20_000  # both predictions and the log
    # the prediction's windows are the log's samples after each start, from B's values nearly exact
    log = idn.load_log(tmp_path / "b.csv")
    p = idn.predict(idn.JointModel(**b.as_dict()), log, horizon=0.25, label="B")
    assert p.q_sim.shape == (5, 250, 1) and p.steps == 250 and p.dropped_tail_s == pytest.approx(0.249, abs=1e-9)
    np.testing.assert_array_equal(p.q_meas[2, :, 0], log.q[501:751, 0])
    np.testing.assert_allclose(p.t[2], log.t[501:751])
    assert p.metrics()["rms"] == pytest.approx(v["start_values"]["rms"], rel=1e-9)
    # from Python, validate gives what the command recorded: the same numbers, the same warning
    res = idn.FitResult.from_json(r)
    checked = idn.validate(res, res.model.with_parameters(**b.as_dict()), log, res.settings, horizon=0.25)

    def same(x, y):  # to the last digits: the fitted values read back from the file
        if isinstance(x, dict):
            return x.keys() == y.keys() and all(same(x[k], y[k]) for k in x)
        return x == pytest.approx(y, rel=1e-12) if isinstance(x, float) else x == y

    assert same(json.loads(json.dumps(checked.result.validation)), v), (checked.result.validation, v)
    assert checked.free_run is not None and same(checked.free_run.as_dict(), v["free_run"])
    assert checked.result.warnings[-1] == r["warnings"][-1] and "no better than" in r["warnings"][-1]
    assert checked.prediction.metrics()["rms"] == pytest.approx(v["rms"], rel=1e-12)
    assert checked.start_prediction.label == "start values"


def test_a_log_whose_angle_runs_the_other_way_is_found_and_named(tmp_path):
    """An open-loop twin log, and the same log with q1, q2 or both negated (an encoder counting
    the other way, or the input's sign): the start values predict the log best in the sense that
    undoes the flip, and the fit says which column to flip."""
    log = idn.load_log(twin_log(tmp_path, 4096, 3.0, seed=2), joints=2)
    model = idn.FurutaModel.of(ij.System())  # the paper's values, where a Furuta fit starts
    settings = FitSettings(window=0.5, substeps=5)
    for signs, expect in (
        ((1, 1), "as logged"),
        ((1, -1), "q2 flipped"),
        ((-1, 1), "q1 flipped"),
        ((-1, -1), "both flipped"),
    ):
        senses = idn.angle_senses(model, log._replace(q=log.q * np.array(signs)), settings)
        assert min(senses, key=senses.__getitem__) == expect, senses
        warned = idn.sense_warnings(senses)
        assert bool(warned) == (expect != "as logged"), (expect, senses)
        if warned:
            assert f"with {expect.split()[0]} flipped" in warned[0] and "--columns" in warned[0], warned
    # in a fit: the warning, and the numbers in the result's start
    quick = FitSettings(window=0.5, substeps=5, max_iter=2, gn_iter=1, objective="windows", restarts=0)
    r = idn.fit(log._replace(q=log.q * np.array([1, -1])), model, ("fc",), settings=quick, progress=lambda m: None)
    assert any("pendulum angle q2 runs opposite" in w for w in r.warnings), r.warnings
    assert set(r.start["angle_senses"]) == set(idn.SENSES)
