"""Closed-loop identification (``--loop closed``): a Furuta log recorded under IDA-PBC, with a
friction that is not the paper's, fitted by simulating the sampled loop.

The logs come from the twin run sample by sample here: the paper's controller (its gains, its
belief of the paper's Dahl friction, backward differences, the exact observer) on a plant whose
friction is TRUTH, 25 ETDRK4 sub-steps per sample, quantising encoders with Gaussian noise, and the
compensation switched on half-way, as in the paper's experiment. The fit simulates the loop
another way (4 sub-steps, the controller's feedback on the deviation from the readings, no
rounding), so it does not reproduce the log's arithmetic.
"""

import json

import jax
import jax.numpy as jnp
import numpy as np
import pytest

import idapbc_jax as ij
import identification as idn
from idapbc_jax.cli import main
from idapbc_jax.twin import ControllerState, controller_update, encoder_model, plant_sample_step

TRUTH = ij.Dahl(sigma0=1800.0, fc=0.55, fv=0.21)  # the plant; the controller believes the paper's


def closed_loop_log(duration: float, compensation_from: float, seed: int = 0, noise: bool = True) -> idn.Log:
    """The rig under the paper's controller from the paper's start, compensation on from
    ``compensation_from`` [s]."""
    return closed_loop_run(duration, compensation_from, seed, noise)[0]


def closed_loop_run(
    duration: float, compensation_from: float, seed: int = 0, noise: bool = True
) -> tuple[idn.Log, np.ndarray]:
    """(the log of :func:`closed_loop_log`, the plant's true state (q1, q2, p1, p2, z) at every
    sample (N, 5), before the reading of that sample)."""
    exp = ij.Experiment(noise_arm=2e-6 if noise else 0.0, noise_pendulum=3e-4 if noise else 0.0)
    plant = ij.System(friction=TRUTH, model_friction=ij.Dahl())
    n = int(round(duration / exp.sample_period))
    comp = jnp.asarray((np.arange(n) * exp.sample_period >= compensation_from).astype(float))
    measure = encoder_model(exp, jax.random.PRNGKey(seed) if noise else None, n, jnp.float64)
    x0 = jnp.asarray(ij.PAPER_START)
    y0 = jnp.concatenate([x0[:2], ij.momenta(plant.rig, x0[:2], x0[2:]), jnp.zeros(1)])

    def step(carry, inp):
        y, st = carry
        k, c = inp
        qm = measure(y[:2], k)
        u, new, _ = controller_update(plant, exp, st, qm, k, compensate=c)
        return (plant_sample_step(plant, exp, y, u), new), (qm, u, y)

    st0 = ControllerState(jnp.zeros(2), jnp.zeros(2), jnp.asarray(0.0))
    _, (qm, u, ys) = jax.jit(lambda: jax.lax.scan(step, (y0, st0), (jnp.arange(n), comp)))()
    t = np.arange(n) * exp.sample_period
    return idn.Log.from_arrays(t, np.asarray(qm), np.asarray(u), "closed-loop twin"), np.asarray(ys)


def test_the_replay_reads_the_compensation_switch_and_checks_the_controller():
    """The controller replayed on the log's readings gives its torque to rounding, and the switch
    from off to on where it happened; a controller with other gains or another qd1 is refused."""
    log = closed_loop_log(2.0, 0.8)
    data = idn.ClosedLoop(ij.System(), ij.Experiment()).prepare(log)
    assert data.mismatch < 1e-9, data.mismatch
    truth = (log.t >= 0.8).astype(float)
    # where u_fric is zero on a sample the two readings agree: the switch is read everywhere else
    assert np.mean(data.compensate == truth) > 0.99
    assert abs(data.summary(log)["compensation_on_fraction"] - 0.6) < 0.01
    for wrong in (
        (ij.System(gains=ij.Gains(kv=10.0)), ij.Experiment()),
        (ij.System(), ij.Experiment(qd1=-1.4)),
    ):
        with pytest.raises(ValueError, match="does not reproduce the logged torque"):
            idn.ClosedLoop(*wrong).prepare(log)


def test_closed_loop_is_refused_where_it_cannot_apply(tmp_path, capsys):
    """--loop closed on the joint model, or with a controller that does not match the log: one line,
    exit 2, before any fit."""
    log = closed_loop_log(1.0, 0.5)
    path = tmp_path / "cl.csv"
    idn.save_log_csv(path, log.t, log.q, log.u)
    assert main(["identify", str(path), "--loop", "closed", "--out", str(tmp_path / "o")]) == 2
    err = capsys.readouterr().err
    assert "--loop closed is for --model furuta" in err and "Traceback" not in err
    cfg = tmp_path / "wrong.toml"
    cfg.write_text("[gains]\nkv = 10.0\n")
    argv = ["identify", str(path), "--model", "furuta", "--loop", "closed", "--config", str(cfg)]
    assert main([*argv, "--out", str(tmp_path / "o2")]) == 2
    err = capsys.readouterr().err
    assert "does not reproduce the logged torque" in err and len(err.strip().splitlines()) == 1, err
    assert not (tmp_path / "o2" / "result.json").exists()


def test_the_true_plant_in_the_closed_loop_follows_an_unseen_log():
    """The validation of a closed-loop fit: the true plant's windows, closed by the controller,
    follow another log (another seed) to R² > 0.999, and those driven by the logged torque
    alone, from the same start states, stray more than twice as far (the upright pendulum runs
    away; the default loop feeds back a tenth of the controller's answer to the positions' deviation
    alone, so from measured start states it strays further than a stiffer loop would: 13 mrad RMS
    against 2.7 with α = 0.3 on the velocity too, BENCHMARKS.md)."""
    log = closed_loop_log(2.0, 1.0, seed=5)
    model = idn.FurutaModel().with_parameters(sigma0=TRUTH.sigma0, fc=TRUTH.fc, fv=TRUTH.fv)
    res = idn.FitResult(model, (), {}, {}, np.zeros((0, 0)), {}, 0.0, 0.0, 0.0)
    settings = idn.FitSettings(window=0.5, substeps=4)
    closed = idn.evaluate_free_run(res, log, settings, loop=idn.ClosedLoop(ij.System(), ij.Experiment()))
    opened = idn.evaluate_free_run(res, log, settings)
    assert closed["r2"] > 0.999 and closed["windows"] == 3, closed  # 799 steps of 200 samples
    assert closed["rms"] < opened["rms"] / 2, (closed, opened)  # measured 13.1 mrad against 33.9 mrad


def test_the_closed_loop_jacobian_is_the_dense_one_and_matches_central_differences():
    """The fit's Jacobian of the closed-loop residuals (the plant's ETDRK4 stages in a scan, one
    tangent per window-state component) against the dense forward-mode Jacobian of the stages
    written out, and its parameter columns against central differences of the residuals."""
    from identification._problem import WindowedLog as _Problem

    log = closed_loop_log(1.0, 0.5, seed=1)
    model = idn.FurutaModel()
    names = ("sigma0", "fc", "fv")
    prob = _Problem(
        log,
        model,
        names,
        model.start_values(log),
        idn.FitSettings(window=0.25, substeps=4),
        loop=idn.ClosedLoop(ij.System(), ij.Experiment()),
    )
    assert prob.nwin == 3 and not idn.FurutaModel.tangent_unroll
    th = prob.theta0() + 0.01
    J = np.asarray(prob.jacobian(th))
    np.testing.assert_allclose(J, jax.jacfwd(prob.residuals)(th), rtol=1e-9, atol=1e-9 * np.abs(J).max())
    res = jax.jit(prob.residuals)
    for i in range(len(names)):
        h = 1e-6
        fd = (np.asarray(res(th.at[i].add(h))) - np.asarray(res(th.at[i].add(-h)))) / (2 * h)
        np.testing.assert_allclose(J[:, i], fd, rtol=1e-4, atol=1e-5 * np.abs(J[:, i]).max())


@pytest.mark.slow
def test_closed_loop_fit_recovers_a_friction_that_is_not_the_papers(tmp_path, capsys):
    """The issue's case through the command line: a noisy, quantised log under IDA-PBC,
    compensation off and then on, and a friction the controller does not know. σ0, fc and fv land
    within the issue's 5 % and their 3-std intervals cover the truth (measured on this 6 s log:
    see BENCHMARKS.md, "Closed-loop identification", which runs it with the default two restarts;
    here ``--restarts 0`` keeps the suite's time, 164 s alone); fc and fv were fitted first with σ0
    held, the report says the loop was closed and where the compensation was switched on."""
    log = closed_loop_log(6.0, 3.0, seed=3)
    path = tmp_path / "cl.csv"
    idn.save_log_csv(path, log.t, log.q, log.u)
    argv = ["identify", str(path), "--model", "furuta", "--loop", "closed", "--fit", "sigma0,fc,fv"]
    argv += ["--substeps", "4", "--max-iter", "20", "--restarts", "0"]  # windows only, by default
    assert main([*argv, "--out", str(tmp_path / "o")]) == 0, capsys.readouterr().err
    out = capsys.readouterr().out
    assert "closed loop: controller replayed" in out
    r = json.loads((tmp_path / "o" / "result.json").read_text())
    assert list(r["stages"]) == ["windows"]
    # three global parameters and three start-state components per window: L-BFGS on the Jacobian
    assert r["stages"]["windows"]["solvers"][0] == {
        "solver": "L-BFGS",
        "gradient": "jacobian",
        "result": "max_steps",
        "steps": 20,
    }
    assert r["loop"]["loop"] == "closed" and r["loop"]["gains"] == ij.Gains().as_dict()
    assert r["loop"]["feedback"] == idn.FEEDBACK and r["loop"]["velocity_feedback"] is False
    assert r["loop"]["compensation_switches_s"][-1] == pytest.approx(3.0, abs=0.05)
    assert r["start"]["prefit"]["fitted"] == ["fc", "fv"] and r["settings"]["reprofile"] == idn.REPROFILE_CLOSED_LOOP
    p = r["params"]
    for k in ("sigma0", "fc", "fv"):
        assert abs(p[k]["value"] / getattr(TRUTH, k) - 1) < 0.05, p
        assert abs(p[k]["value"] - getattr(TRUTH, k)) <= 3 * p[k]["std"], p


def test_the_deviation_feedback_on_positions_alone_keeps_the_true_plant_on_its_log():
    """Why the simulated loop feeds back the positions' deviation alone: from the true plant's true
    state at each window's start, with the true friction, the default loop follows the log nearly
    as closely as the logged torque alone does (the integrator's own error at 4 sub-steps), while
    the readings' velocity as reference feeds their noise into the plant and strays tens of times
    further (measured 185 against 10 463 squared reading errors on the arm, open loop 131)."""
    from identification._problem import WindowedLog as _Problem

    log, states = closed_loop_run(8.0, 4.0, seed=0)
    model = idn.FurutaModel().with_parameters(sigma0=TRUTH.sigma0, fc=TRUTH.fc, fv=TRUTH.fv)
    names = ("sigma0", "fc", "fv")
    start = {**model.start_values(log), "sigma0": TRUTH.sigma0, "fc": TRUTH.fc, "fv": TRUTH.fv}
    arm = {}
    for label, loop in (
        ("positions", idn.ClosedLoop(ij.System(), ij.Experiment())),
        ("velocity", idn.ClosedLoop(ij.System(), ij.Experiment(), velocity_feedback=True)),
        ("open", None),
    ):
        prob = _Problem(log, model, names, start, idn.FitSettings(window=0.5, substeps=4), loop=loop)
        y0 = jnp.asarray(states[prob.starts])
        if loop is None:
            q, _ = jax.vmap(lambda y, u: model.simulate_window(y, u, log.dt, 4))(y0, prob.u)
        else:
            lp = prob.loop
            plant = lp.plant_system(model.system.rig, model.friction)
            q = jax.vmap(lambda y, ref, u: lp.simulate_window(plant, model.offset, y, (*ref, u), 4)[0])(
                y0, prob.reference, prob.u
            )
        r = (np.asarray(q) - np.asarray(prob.q_meas)) / np.asarray(prob.q_scale)
        arm[label] = float(np.mean(r[..., 0] ** 2))
    assert idn.ClosedLoop(ij.System(), ij.Experiment()).feedback == idn.FEEDBACK == 0.1
    assert arm["positions"] < 2 * arm["open"], arm
    assert arm["velocity"] > 20 * arm["positions"], arm
