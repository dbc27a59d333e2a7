"""Identification on logs it never saw (issue #13): the measured noise model, a start that cannot
be absurd, the output-error stage, the benchmark free run, and a randomised recovery study on
logs from an independent simulator (tests/independent_joint.py, numba RK4, no package code)."""

import json
import math

import numpy as np
import pytest
from independent_joint import Truth, draw_case, excitation, judge, read, simulate_open_loop

import identification as idn
from idapbc_jax.cli import main

ROTARY = Truth(inertia=0.0294, sigma0=2764.0, fc=0.745, fv=0.144, offset=0.0)  # the issue's rotary joint


def _sine_log(rng, truth, dt, duration, step, noise):
    t = np.arange(int(round(duration / dt))) * dt
    pre = t < 0.25 * duration
    u = np.where(pre, 0.3 * truth.fc * np.sin(2 * np.pi * 2 * t), 2.2 * truth.fc * np.sin(2 * np.pi * 1.0 * t))
    q = simulate_open_loop(truth, u, dt)
    return t, read(q, step, noise, rng), u


@pytest.mark.parametrize("seed", range(6))
def test_noise_model_finds_the_grid_or_the_white_level(seed):
    """Random encoders (2^12-2^20 counts or 0.1-10 µm), with and without 0.1-3 steps of white
    noise, at 0.5-5 kHz: a clean log's grid step exactly, a noisy one's total std within 25 %."""
    rng = np.random.default_rng(seed)
    dt = 1.0 / float(np.exp(rng.uniform(np.log(500), np.log(5000))))
    step = 2 * np.pi / 2 ** int(rng.integers(12, 21))
    t, y, _ = _sine_log(rng, ROTARY, dt, 3.0, step, 0.0)
    n = idn.measurement_noise(y)
    assert n.kind == "grid" and n.step == pytest.approx(step, rel=1e-9)
    assert n.std == pytest.approx(step / math.sqrt(12), rel=1e-9)
    sigma = float(rng.uniform(0.3, 3.0)) * step
    _, y, _ = _sine_log(rng, ROTARY, dt, 3.0, step, sigma)
    n = idn.measurement_noise(y)
    assert n.kind == "white" and n.std == pytest.approx(math.sqrt(step**2 / 12 + sigma**2), rel=0.25)
    assert idn.measurement_noise(y, given=1e-3).std == 1e-3
    with pytest.raises(ValueError, match="positive"):
        idn.measurement_noise(y, given=-1.0)


@pytest.mark.slow
def test_the_noisy_rotary_log_of_the_issue_is_fitted_to_the_noise():
    """The issue's log: 2^20 counts plus 2 µrad of white noise, 1 kHz, truth J 0.0294, σ0 2764,
    fc 0.745, fv 0.144. Before: a loss of 1e27 at the start, J 99.9 % off, fv 45 % off. Now
    J, fc and fv land within 5 % and σ0 within 30 % (the issue's criteria), each covered by its
    3-std interval, and the windows fit to within a few noise stds."""
    rng = np.random.default_rng(1)
    t, u = excitation("sines", ROTARY, 10.0, 1e-3, rng)  # a slow presliding sinusoid, then sliding ones
    y = read(simulate_open_loop(ROTARY, u, 1e-3), 2 * np.pi / 2**20, 2e-6, rng)
    log = idn.Log.from_arrays(t, y, u, source="rotary")
    start = idn.initial_guess(log)
    for k in ("inertia", "fc", "fv"):  # IDIM-LS on filtered derivatives: already near
        assert start.values[k] == pytest.approx(getattr(ROTARY, k), rel=0.05), k
    r = idn.fit(
        log,
        idn.JointModel(),
        ("sigma0", "fc", "fv", "inertia"),
        settings=idn.FitSettings(window=0.5, substeps=4, max_iter=20, gn_iter=40, rtol=1e-8, objective="windows"),
        progress=lambda m: None,
    )
    total = math.sqrt((2 * np.pi / 2**20) ** 2 / 12 + 2e-6**2)  # quantisation and white noise together
    assert r.noise[0].kind == "white" and r.noise[0].std == pytest.approx(total, rel=0.2)
    for k in ("inertia", "fc", "fv"):
        assert r.values[k] == pytest.approx(getattr(ROTARY, k), rel=0.05), k
    assert r.values["sigma0"] == pytest.approx(ROTARY.sigma0, rel=0.30)
    for k in r.names:
        assert r.identifiable[k] and r.std[k] > 0
        assert abs(r.values[k] - getattr(ROTARY, k)) <= 3 * r.std[k], (k, r.values[k], r.std[k])
    # nothing is wrong but the windows' tiling, which leaves the last half second out and says so
    assert [w for w in r.warnings if "are not fitted" not in w] == []
    assert r.windows["dropped_tail_s"] == pytest.approx(0.499, abs=1e-3)


def test_a_capped_fit_says_so_and_a_zero_std_is_flagged():
    rng = np.random.default_rng(3)
    t, y, u = _sine_log(rng, ROTARY, 1e-3, 2.0, 2 * np.pi / 2**18, 0.0)
    log = idn.Log.from_arrays(t, y, u)
    r = idn.fit(
        log,
        idn.JointModel(),
        ("fc", "fv"),
        settings=idn.FitSettings(window=0.5, max_iter=1, gn_iter=1, objective="windows", multistart=False),
        progress=lambda m: None,
    )
    assert r.stages["windows"]["stopped"].startswith("max_iter")
    assert any("iteration cap" in w and "--max-iter" in w for w in r.warnings)


def test_a_model_that_cannot_explain_the_log_says_so():
    """Readings with an interpolation error of the encoder that the model lacks (5e-5 rad·sin 8q):
    the fit converges, but its residuals stay many reading errors above the noise, and it says the
    standard errors understate. The same log without that error fits to its noise, with no warning
    (test_the_noisy_rotary_log_of_the_issue_is_fitted_to_the_noise is that control)."""
    rng = np.random.default_rng(4)
    t, y, u = _sine_log(rng, ROTARY, 1e-3, 1.0, 2 * np.pi / 2**18, 0.0)
    log = idn.Log.from_arrays(t, y + 5e-5 * np.sin(8 * y), u)
    r = idn.fit(
        log,
        idn.JointModel(inertia=ROTARY.inertia),
        ("fc", "fv"),
        settings=idn.FitSettings(window=0.5, objective="windows", multistart=False),
        progress=lambda m: None,
    )
    ratio = r.rms / r.noise[0].std
    assert ratio > 3.2
    assert any("times the reading error" in w and "understate" in w for w in r.warnings), (ratio, r.warnings)


def test_output_error_stage_and_the_benchmark_free_run():
    """The simulation stage refines the windows' optimum on the whole log; the free run of a
    second log from a state fitted on its first 20 samples reproduces it to near the noise."""
    rng = np.random.default_rng(4)
    truth = Truth(inertia=0.05, sigma0=5000.0, fc=0.4, fv=0.1, offset=0.02)
    step = 2 * np.pi / 2**18
    t, y, u = _sine_log(rng, truth, 1e-3, 3.0, step, 0.0)
    log = idn.Log.from_arrays(t, y, u, source="train")
    r = idn.fit(
        log,
        idn.JointModel(),
        ("sigma0", "fc", "fv", "inertia", "offset"),
        settings=idn.FitSettings(window=0.5, substeps=4, max_iter=20, gn_iter=30, objective="both"),
        progress=lambda m: None,
    )
    assert set(r.stages) == {"windows", "simulation"} and r.objective == "both"
    assert r.stages["simulation"]["rms"] < 20 * step
    t2 = np.arange(3000) * 1e-3
    u2 = 1.5 * truth.fc * np.sin(2 * np.pi * 0.7 * t2) + 0.3 * truth.fc * np.sin(2 * np.pi * 2.3 * t2)
    y2 = read(simulate_open_loop(truth, u2, 1e-3), step, 0.0, rng)
    run = idn.free_run(r, idn.Log.from_arrays(t2, y2, u2, source="test"))
    assert run.state_samples == 20 and run.q_sim.shape == (2999, 1)
    e = run.q_sim - run.q_meas
    assert run.rmse == pytest.approx(float(np.sqrt(np.mean(e**2))))
    dev = run.q_meas - run.q_meas.mean()
    assert run.fit_percent == pytest.approx(100 * (1 - np.linalg.norm(e) / np.linalg.norm(dev)))
    assert run.rmse < 50 * step and run.fit_percent > 99.0
    # the true model's free run: the protocol's state from 20 samples adds little (measured: 2.7 steps)
    true_run = idn.free_run(idn.JointModel(**truth.as_dict()), idn.Log.from_arrays(t2, y2, u2))
    assert true_run.rmse < 10 * step and true_run.rmse < run.rmse * 1.5
    with pytest.raises(ValueError, match="unstable in open loop"):
        idn.free_run(idn.FurutaModel(), idn.Log.from_arrays(t2, np.column_stack([y2, y2]), u2))


@pytest.mark.slow
@pytest.mark.parametrize("seed", [11])
def test_randomised_recovery_on_logs_from_an_independent_simulator(seed):
    """The study of benchmarks/identification_study.py at reduced size: a drawn case (rotary or
    prismatic, two decades in each parameter, 0.5-5 kHz, noise on top of quantisation, four
    input shapes), fitted with the command line's defaults, all five parameters free."""
    case = draw_case(np.random.default_rng(seed), duration=3.0)
    log = idn.Log.from_arrays(case.t, case.y, case.u, source=case.describe())
    settings = idn.FitSettings(window=0.5, substeps=max(1, int(round(case.dt / 2.5e-4))), gn_iter=40, rtol=1e-8)
    r = idn.fit(log, idn.JointModel(), ("sigma0", "fc", "fv", "inertia", "offset"), settings=settings, progress=print)
    v = judge(case, r.values, r.std, r.identifiable)
    off = {k: round(v["errors"][k], 4) for k in v["checked"] if not v["within"][k]}
    assert not off, (case.describe(), off, r.warnings)
    assert all(v["covered"].values()), (case.describe(), v["covered"], r.values, r.std)
    assert all(v["flag_ok"].values()), (case.describe(), v["flag_ok"], r.warnings)


def test_a_fit_that_ends_above_the_noise_restarts_from_the_next_sigma0_candidates_and_keeps_the_lowest(monkeypatch):
    """A log with an encoder interpolation error the model lacks (as in
    test_a_model_that_cannot_explain_the_log_says_so) ends above the misfit threshold from any
    start, on any machine: the fit runs again from the next σ0 candidates, records every run's
    start and final loss, keeps the lowest, and still warns. The σ0 candidates and the restarts
    run side by side on two threads, and the fit is the one a single thread makes, to the bit."""
    rng = np.random.default_rng(4)
    t, y, u = _sine_log(rng, ROTARY, 1e-3, 1.0, 2 * np.pi / 2**18, 0.0)
    log = idn.Log.from_arrays(t, y + 5e-5 * np.sin(8 * y), u)
    settings = idn.FitSettings(window=0.5, max_iter=10, gn_iter=5, objective="windows", restarts=2)
    fits, said = {}, {}
    for threads in (2, 1):
        monkeypatch.setattr("identification._programs.THREADS", threads)
        said[threads] = []
        fits[threads] = idn.fit(
            log,
            idn.JointModel(inertia=ROTARY.inertia),
            ("sigma0", "fc", "fv"),
            settings=settings,
            progress=said[threads].append,
        )
    r, lines = fits[2], said[2]
    assert r.values == fits[1].values and r.std == fits[1].std and r.loss == fits[1].loss
    assert r.start["restarts"] == fits[1].start["restarts"]
    assert any("side by side with restart 1" in m for m in lines)
    assert not any("side by side" in m for m in said[1])
    runs = r.start["restarts"]
    assert len(runs) == 3 and all(x["loss"] > idn.MISFIT_LOSS for x in runs)
    best_scored = float(next(m for m in lines if m.startswith("sigma0 start:")).rsplit("-> ", 1)[1].split()[0])
    assert runs[0]["sigma0_start"] == pytest.approx(best_scored, rel=1e-3)  # the best-scored candidate first
    assert len({round(math.log10(x["sigma0_start"]), 6) for x in runs}) == 3  # then the next ones, each once
    assert [x["kept"] for x in runs].count(True) == 1
    kept = next(x for x in runs if x["kept"])
    assert kept["loss"] == min(x["loss"] for x in runs) == pytest.approx(r.loss, rel=1e-12)
    assert r.stopped.endswith("+restarts(2)")
    assert sum(m.startswith("restart ") and "again from sigma0" in m for m in lines) == 2
    assert any("times the reading error" in w for w in r.warnings)


@pytest.mark.slow
def test_a_case_whose_first_run_can_end_in_a_local_minimum_is_recovered():
    """Draw 16 of the study's seed 2026 (a prismatic axis, 1 kHz, a 1.8 µm encoder plus noise,
    σ0 2.4e6, no presliding to judge σ0 by). On the Intel Xeon of 2026-12-17 its first run, from the
    best-scored σ0 candidate, ended at residuals of 7.5 reading errors with fv 7 % off, and the
    restart from the next candidate reached the noise; on the AMD EPYC of 2026-12-17 the first run
    reaches the noise itself (the surface is kinked, and rounding picks the path). Either way the
    fit must end at the noise with every judged parameter within tolerance and covered, and a
    misfit run must not be the one kept."""
    rng = np.random.default_rng(2026)
    for _ in range(16):
        case = draw_case(rng, duration=3.0)
    assert case.kind == "prismatic"
    log = idn.Log.from_arrays(case.t, case.y, case.u, source=case.describe())
    settings = idn.FitSettings(window=0.5, substeps=max(1, int(round(case.dt / 2.5e-4))), gn_iter=40, rtol=1e-8)
    r = idn.fit(log, idn.JointModel(), ("sigma0", "fc", "fv", "inertia", "offset"), settings=settings, progress=print)
    runs = r.start.get("restarts")
    if runs is not None:  # the first run was a misfit: it is not the one kept
        assert runs[0]["loss"] > idn.MISFIT_LOSS and not runs[0]["kept"] and "restarts(" in r.stopped
    assert r.loss < 3.0 and not any("times the reading error" in w for w in r.warnings)
    v = judge(case, r.values, r.std, r.identifiable)
    assert all(v["within"][k] for k in v["checked"]), (v["errors"], r.warnings)
    assert all(v["covered"].values()), (v["covered"], r.values, r.std)


def test_identify_cli_records_noise_objective_and_free_run(tmp_path, capsys):
    rng = np.random.default_rng(5)
    truth = Truth(inertia=0.05, sigma0=5000.0, fc=0.4, fv=0.1, offset=0.0)
    for name, seed_dur in (("fit.csv", 2.0), ("val.csv", 1.5)):
        t, y, u = _sine_log(rng, truth, 1e-3, seed_dur, 2 * np.pi / 2**18, 1e-5)
        idn.save_log_csv(tmp_path / name, t, y[:, None], u)
    out = tmp_path / "o"
    argv = ["identify", str(tmp_path / "fit.csv"), "--fit", "fc,fv,inertia", "--max-iter", "5", "--gn-iter", "5"]
    argv += ["--oe-iter", "7", "--restarts", "1"]
    argv += ["--noise", "2e-5", "--objective", "both", "--validate", str(tmp_path / "val.csv"), "--out", str(out)]
    assert main(argv) == 0, capsys.readouterr().err
    r = json.loads((out / "result.json").read_text())
    assert r["noise"] == [{"kind": "given", "step": 0.0, "sigma": 2e-5, "std": 2e-5}]
    assert r["objective"] == "both" and set(r["stages"]) == {"windows", "simulation"}
    assert r["settings"]["gn_iter"] == 5 and r["settings"]["oe_iter"] == 7 and r["settings"]["restarts"] == 1
    assert r["stages"]["simulation"]["iterations"] <= 7 and r["units"]["loss"].startswith("squared")
    fr = r["validation"]["free_run"]
    assert fr["state_samples"] == 20 and fr["samples"] == 1499 and fr["fit_percent"] > 90
    assert r["start"]["sigma0_from"] in ("presliding", "bounded guess")
    assert (out / "free_run.png").stat().st_size > 1000
    printed = capsys.readouterr().out
    assert "free run of" in printed and "simulation stage" in printed
    assert main([*argv[:-2], "--objective", "nope", "--out", str(out)]) == 2
    assert main([*argv[:-2], "--restarts", "-1", "--out", str(out)]) == 2
    assert "--restarts" in capsys.readouterr().err
