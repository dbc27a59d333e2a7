"""The sampled-data twin: encoders, velocity estimate, ZOH, saturation, observer."""

import math
import os
import subprocess
import sys

import jax
import jax.numpy as jnp
import numpy as np
import pytest
from reference import radau
from scipy.integrate import solve_ivp

import idapbc_jax as ij
from idapbc_jax import Dahl, Experiment, System, dynamics, twin

SYS = System()
X0 = ij.initial_state(SYS.rig, 0.0, math.pi - 0.2)


def run(exp, n=400, x0=X0, key=None, system=SYS):
    return jax.jit(ij.rollout_sampled, static_argnums=(3,))(system, exp, x0, n, key)


def test_quantize():
    step = 2 * math.pi / 4096
    assert float(twin.quantize(jnp.asarray(0.4 * step), 4096)) == 0.0
    assert float(twin.quantize(jnp.asarray(0.6 * step), 4096)) == pytest.approx(step)
    assert float(twin.quantize(jnp.asarray(0.123), None)) == 0.123


def test_measurements_are_quantised_and_velocities_are_backward_differences():
    exp = Experiment()
    r = run(exp, n=200)
    qm = np.asarray(r.q_meas)
    steps = (2 * math.pi / exp.counts_arm, 2 * math.pi / exp.counts_pendulum)
    for j in range(2):
        k = qm[:, j] / steps[j]
        np.testing.assert_allclose(k, np.round(k), atol=1e-6)
        assert np.abs(qm[:, j] - np.asarray(r.x[:, j])).max() <= steps[j] / 2 + 1e-12
    dq = np.asarray(r.dq_est)
    np.testing.assert_allclose(dq[1:], np.diff(qm, axis=0) / exp.sample_period, rtol=1e-12, atol=1e-9)
    assert np.all(dq[0] == 0.0)


def test_torque_saturated_and_held():
    r = run(Experiment(), n=200)
    u = np.asarray(r.u)
    assert np.abs(u).max() <= 4.0 + 1e-12
    assert np.isclose(np.abs(u).max(), 4.0)  # the start does saturate


def test_zoh_plant_matches_radau_over_the_samples():
    """Between samples the plant sees the held torque: compare with Radau sample by sample."""
    exp = Experiment()
    r = run(exp, n=16)
    rig, fr = SYS.rig, SYS.friction

    def augmented(v):
        return jnp.concatenate([dynamics.plant_rate(rig, fr, v[:5], v[5]), jnp.zeros(1)])

    xs, us = np.asarray(r.x), np.asarray(r.u)
    for k in range(15):
        ref = radau(augmented, np.append(xs[k, :5], us[k]), np.array([0.0, exp.sample_period]))[-1, :5]
        np.testing.assert_allclose(xs[k + 1, :4], ref[:4], atol=1e-9)


def test_sampled_twin_approaches_continuous_loop_as_ts_shrinks():
    """Ideal sensors, exact velocity: the sampled loop converges to the continuous one (first order in Ts)."""
    T = 0.5
    cont = ij.simulate(SYS, Experiment(saturate=False), [0.0, math.pi - 0.1, 0, 0], T, mode="continuous")
    errs = []
    for ts in (1e-3, 5e-4, 2.5e-4):
        exp = Experiment(
            sample_period=ts,
            substeps=max(1, int(round(ts / 1e-4))),
            counts_arm=None,
            counts_pendulum=None,
            velocity_estimator="exact",
            saturate=False,
        )
        tab = ij.simulate(SYS, exp, [0.0, math.pi - 0.1, 0, 0], T, mode="sampled")
        idx = np.searchsorted(cont["t"], tab["t"][-1] - 1e-12)
        errs.append(abs(tab["q2"][-1] - cont["q2"][idx]))
    assert errs[2] < errs[1] < errs[0]
    assert errs[0] / errs[2] > 2.5  # ~4 for first order


def test_exact_observer_step_matches_ode():
    fr = Dahl()
    for zhat, v, w in [(0.0, 0.5, 0.2), (1e-4, -3.0, 0.0), (-2e-4, 0.0, 0.1), (5e-5, 40.0, -1.0)]:
        got = float(dynamics.observer_step_exact(fr, jnp.asarray(zhat), jnp.asarray(v), jnp.asarray(w), 2.5e-3))
        ref = radau(
            lambda z, v=v, w=w: jnp.atleast_1d(dynamics.observer_rate(fr, z[0], v, w)), [zhat], np.array([0.0, 2.5e-3])
        )
        assert got == pytest.approx(ref[-1, 0], abs=1e-12)


def test_euler_observer_diverges_exact_does_not():
    """SPEC: λ Ts > 2 once |q̇1| > 2 fc/(σ0 Ts) ≈ 0.22 rad/s, so Euler blows up on this rig."""
    fr = SYS.friction
    assert 2 * fr.fc / (fr.sigma0 * 2.5e-3) == pytest.approx(0.2156, abs=1e-3)
    exact = run(Experiment(observer="exact"), n=400)
    euler = run(Experiment(observer="euler"), n=400)
    zh_exact = np.abs(np.asarray(exact.x[:, 5])).max()
    zh_euler = np.abs(np.asarray(euler.x[:, 5]))
    assert zh_exact < 10 * fr.fc / fr.sigma0
    assert not np.all(np.isfinite(zh_euler)) or zh_euler.max() > 1e3 * zh_exact


def test_noise_from_key():
    exp = Experiment(noise_arm=1e-3, noise_pendulum=2e-3, counts_arm=None, counts_pendulum=None)
    clean = run(exp, n=300)
    noisy = run(exp, n=300, key=jax.random.PRNGKey(1))
    again = run(exp, n=300, key=jax.random.PRNGKey(1))
    np.testing.assert_array_equal(np.asarray(noisy.q_meas), np.asarray(again.q_meas))
    # first sample: measurement minus truth is the noise itself
    d = np.asarray(noisy.q_meas[0]) - np.asarray(noisy.x[0, :2])
    assert np.all(d != 0)
    assert np.abs(np.asarray(clean.q_meas[0]) - np.asarray(clean.x[0, :2])).max() == 0.0
    # the noise has the requested size (over the trajectory; truth is known)
    res = np.asarray(noisy.q_meas) - np.asarray(noisy.x[:, :2])
    assert res[:, 0].std() == pytest.approx(1e-3, rel=0.15)
    assert res[:, 1].std() == pytest.approx(2e-3, rel=0.15)


@pytest.mark.parametrize("est", ["backward", "filtered", "exact"])
def test_velocity_estimators_stabilise(est):
    r = run(Experiment(velocity_estimator=est), n=2400)
    x = np.asarray(r.x)
    assert abs(x[-1, 1] - math.pi) < 0.05 and abs(x[-1, 0] + math.pi / 2) < 0.1


def test_vmap_equals_loop():
    starts = jnp.stack([ij.initial_state(SYS.rig, a, math.pi + b) for a, b in [(0, -0.2), (0.5, 0.1), (-1, 0.05)]])
    exp = Experiment()
    f = jax.jit(jax.vmap(lambda x: ij.rollout_sampled(SYS, exp, x, 100).x))
    batched = np.asarray(f(starts))
    for i in range(3):
        np.testing.assert_allclose(batched[i], np.asarray(run(exp, 100, starts[i]).x), rtol=1e-12, atol=1e-14)


def test_model_friction_mismatch_changes_compensation_only():
    wrong = System(model_friction=Dahl(fc=0.6))
    a = run(Experiment(), n=50)
    b = run(Experiment(), n=50, system=wrong)
    assert np.abs(np.asarray(a.u) - np.asarray(b.u)).max() > 1e-3
    c = run(Experiment(compensation=False), n=50)
    d = run(Experiment(compensation=False), n=50, system=wrong)
    np.testing.assert_allclose(np.asarray(c.u), np.asarray(d.u), rtol=0, atol=0)


def test_model_rig_is_what_the_controller_computes_with_and_the_plant_ignores():
    """A controller that believes m2 10 % and I1 20 % heavier: its torque is the law of its rig at
    the momenta it computes, p̂ = M̂(q) q̇ with the true q̇; the plant moves by the true rig; the
    observer takes the model's passive output. In the twin, the first sample (v̂ = 0) gets the model's
    potential-shaping torque. A model equal to the rig changes nothing (in continuous time up to the
    rounding of p̂ = M M⁻¹ p)."""
    model = SYS.rig.replace(m2=SYS.rig.m2 * 1.1, I1=SYS.rig.I1 * 1.2)
    wrong = SYS.replace(model_rig=model)
    exp = Experiment(saturate=False)
    rng = np.random.default_rng(3)
    for _ in range(5):
        q = jnp.array([rng.uniform(-1, 1), math.pi + rng.uniform(-0.3, 0.3)])
        dq, (z, zhat) = jnp.asarray(rng.normal(size=2)), 1e-4 * rng.normal(size=2)
        x = ij.initial_state(SYS.rig, q[0], q[1], dq[0], dq[1], z, zhat)
        p_hat = dynamics.inertia_matrix(model, q) @ dq
        fr = SYS.friction
        expect = ij.furuta_ida_pbc(model, SYS.gains, exp.qd1, q, p_hat) + fr.fv * dq[0] + fr.sigma0 * zhat
        got = ij.closed_loop_torque(wrong, exp, x)
        assert float(got) == pytest.approx(float(expect), rel=1e-11, abs=1e-12)
        assert abs(float(got - ij.closed_loop_torque(SYS, exp, x))) > 1e-3
        rate = np.asarray(dynamics.closed_loop_rate(wrong, exp, x))
        np.testing.assert_allclose(rate[:5], np.asarray(dynamics.plant_rate(SYS.rig, fr, x[:5], got)), rtol=1e-12)
        w = ij.passive_output(model, SYS.gains, q, p_hat)
        assert rate[5] == pytest.approx(float(dynamics.observer_rate(fr, zhat, dq[0], w)), rel=1e-11, abs=1e-12)
    r = run(Experiment(), n=50, system=wrong)
    q_m0 = r.q_meas[0]
    assert float(r.u[0]) == pytest.approx(float(ij.furuta_ida_pbc(model, SYS.gains, -math.pi / 2, q_m0, jnp.zeros(2))))
    assert abs(float(r.u[0] - run(Experiment(), n=50).u[0])) > 1e-3
    # every later sample: the law of the model at its momenta from the measured q and estimated q̇
    for k in range(1, 50):
        q_m, v = r.q_meas[k], r.dq_est[k]
        p_hat = dynamics.inertia_matrix(model, q_m) @ v
        zhat = r.x[k, 5]
        expect = ij.furuta_ida_pbc(model, SYS.gains, -math.pi / 2, q_m, p_hat) + fr.fv * v[0] + fr.sigma0 * zhat
        expect = jnp.clip(expect, -4.0, 4.0)
        assert float(r.u[k]) == pytest.approx(float(expect), rel=1e-10, abs=1e-12), k
    same = SYS.replace(model_rig=SYS.rig)
    np.testing.assert_array_equal(np.asarray(run(Experiment(), 50, system=same).x), np.asarray(run(Experiment(), 50).x))
    for integ in ("etdrk4", "semi-implicit"):
        e = Experiment(integrator=integ)
        a, b = (np.asarray(ij.rollout(s, e, X0, 50, "continuous").x) for s in (same, SYS))
        np.testing.assert_allclose(a, b, rtol=1e-12, atol=1e-15)  # p̂ = M M⁻¹ p: rounding only


def test_quantize_gradient_is_straight_through_and_dither_is_one_count():
    step = 2 * np.pi / 4096
    with pytest.warns(twin.RoundingGradientWarning):  # traced once, warned once, values unchanged
        g = jax.vmap(jax.grad(lambda a: twin.quantize(a, 4096)))(jnp.linspace(-1.0, 1.0, 7))
    np.testing.assert_array_equal(np.asarray(g), 1.0)  # the identity, not rounding's zero
    a = jnp.linspace(-1.0, 1.0, 101)
    np.testing.assert_array_equal(twin.quantize(a, 4096), jnp.round(a / step) * step)  # exact rounding
    exp = Experiment(quantization="dither", counts_arm=None, counts_pendulum=4096)
    measure = twin.encoder_model(exp, jax.random.PRNGKey(0), 20000, jnp.float64)
    q = jnp.array([0.3, 3.0])
    reads = np.asarray(jax.vmap(lambda k: measure(q, k))(jnp.arange(20000)))
    np.testing.assert_array_equal(reads[:, 0], 0.3)  # an ideal arm encoder: no dither
    err = reads[:, 1] - 3.0
    assert np.abs(err).max() <= 0.5 * step + 1e-15  # uniform over one count ...
    assert abs(np.std(err) / (step / np.sqrt(12)) - 1) < 0.03  # ... with its standard deviation
    with pytest.raises(ValueError, match="needs a PRNG key"):
        twin.encoder_model(exp, None, 10, jnp.float64)


def test_float32_with_x64_off_is_the_users_default_and_stays_close(tmp_path):
    """Without jax_enable_x64 (the user's default) and with IDAPBC_FLOAT32 on the command line."""
    code = (
        "import math, numpy as np, idapbc_jax as ij\n"
        "t = ij.simulate(ij.System(), ij.Experiment(), [0.0, math.pi - 0.1, 0, 0], 2.0)\n"
        "assert t['q2'].dtype == np.float32, t['q2'].dtype\n"
        "np.save(r'%s', np.stack([t['q1'], t['q2'], t['u']]))\n" % (tmp_path / "f32.npy")
    )
    env = {k: v for k, v in os.environ.items() if not k.startswith("JAX_")}
    r = subprocess.run([sys.executable, "-c", code], env=env, capture_output=True, text=True)
    assert r.returncode == 0, r.stderr[-2000:]
    f32 = np.load(tmp_path / "f32.npy")
    ref = ij.simulate(SYS, Experiment(), [0.0, math.pi - 0.1, 0, 0], 2.0)
    assert np.abs(f32[1] - ref["q2"]).max() < 1e-2  # measured 3.7e-3 rad: float32 rounding through the encoders
    out = tmp_path / "cli.csv"
    env["IDAPBC_FLOAT32"] = "1"
    cmd = [sys.executable, "-m", "idapbc_jax", "simulate", "--x0", "0,3.0416,0,0", "--duration", "2", "--out", str(out)]
    r = subprocess.run(cmd, env=env, capture_output=True, text=True)
    assert r.returncode == 0, r.stderr[-2000:]
    cli = np.loadtxt(out, delimiter=",", skiprows=1)
    ref = ij.simulate(SYS, Experiment(), [0.0, 3.0416, 0, 0], 2.0)
    assert np.abs(cli[:, 2] - ref["q2"]).max() < 1e-2 and np.abs(cli[:, 2] - ref["q2"]).max() > 0


def test_sample_jitter_holds_for_the_drawn_periods_while_the_controller_uses_ts():
    """With ``sample_jitter`` and a key each hold lasts its own Ts·(1 + j·ε_k): Radau over that
    length from the recorded state and torque reproduces the next state; the velocity estimate is
    still the difference over the nominal Ts; the encoder noise is that of the jitter-free run; no
    key, or a jitter of 0, is the nominal twin."""
    j, n = 0.3, 24
    exp = Experiment(sample_jitter=j, noise_pendulum=1e-3)
    key = jax.random.PRNGKey(4)
    periods = np.asarray(twin.sample_periods(exp, key, n, jnp.float64))
    ts = exp.sample_period
    assert periods.shape == (n,) and np.all(np.abs(periods / ts - 1) <= j) and np.ptp(periods) > 0.2 * ts
    assert twin.sample_periods(exp, None, n, jnp.float64) is None
    r = run(exp, n=n, key=key)
    rig, fr = SYS.rig, SYS.friction

    def augmented(v):
        return jnp.concatenate([dynamics.plant_rate(rig, fr, v[:5], v[5]), jnp.zeros(1)])

    xs, us = np.asarray(r.x), np.asarray(r.u)
    for k in range(n - 1):
        ref = radau(augmented, np.append(xs[k, :5], us[k]), np.array([0.0, periods[k]]))[-1, :5]
        np.testing.assert_allclose(xs[k + 1, :4], ref[:4], atol=1e-9)
    qm, v = np.asarray(r.q_meas), np.asarray(r.dq_est)
    np.testing.assert_allclose(v[1:], (qm[1:] - qm[:-1]) / ts, rtol=1e-12, atol=1e-9)
    steady = run(exp.replace(sample_jitter=0.0), n=n, key=key)
    np.testing.assert_array_equal(np.asarray(steady.q_meas[0]), qm[0])  # same noise draws
    assert np.abs(np.asarray(steady.x) - xs).max() > 1e-6
    np.testing.assert_array_equal(np.asarray(run(exp, n=n).x), np.asarray(run(Experiment(), n=n).x))
    with pytest.raises(ij.ParameterError, match="sample_jitter"):
        Experiment(sample_jitter=1.0)


@pytest.mark.parametrize("estimator", ["backward", "filtered"])
def test_controller_replayed_on_the_readings_gives_the_twin_torque(estimator):
    """The controller is a function of its readings: run on a noisy twin rollout's readings it
    gives the rollout's torque and ẑ at every sample, and its state before each update is what the
    rollout held (the previous reading, the estimate of the sample before)."""
    exp = Experiment(velocity_estimator=estimator, noise_arm=1e-5, noise_pendulum=3e-4)
    x0 = X0.at[5].set(0.01)
    r = run(exp, n=300, x0=x0, key=jax.random.PRNGKey(3))
    rep = jax.jit(twin.replay_controller)(SYS, exp, r.q_meas, 0.01)
    np.testing.assert_allclose(np.asarray(rep.u), np.asarray(r.u), rtol=0, atol=1e-12)
    np.testing.assert_allclose(np.asarray(rep.v_est), np.asarray(r.dq_est), rtol=0, atol=1e-9)
    np.testing.assert_allclose(np.asarray(rep.state.zhat), np.asarray(r.x[:, 5]), rtol=0, atol=1e-14)
    np.testing.assert_array_equal(np.asarray(rep.state.q_prev[1:]), np.asarray(r.q_meas[:-1]))
    np.testing.assert_allclose(np.asarray(rep.state.v_filt[1:]), np.asarray(r.dq_est[:-1]), atol=1e-9)
    # a switch held at 1 is the compensation on, at 0 the compensation off
    on = jax.jit(twin.replay_controller)(SYS, exp, r.q_meas, 0.01, jnp.ones(300))
    np.testing.assert_array_equal(np.asarray(on.u), np.asarray(rep.u))
    off_exp = exp.replace(compensation=False)
    off = run(off_exp, n=300, x0=x0, key=jax.random.PRNGKey(3))
    rep_off = jax.jit(twin.replay_controller)(SYS, exp, off.q_meas, 0.01, jnp.zeros(300))
    np.testing.assert_allclose(np.asarray(rep_off.u), np.asarray(off.u), rtol=0, atol=1e-12)
    with pytest.raises(ValueError, match="exact"):
        twin.replay_controller(SYS, exp.replace(velocity_estimator="exact"), r.q_meas)


def test_a_trajectory_gives_simulates_table_and_its_figure():
    """rollout's Trajectory turns into the same table as simulate (every column, bitwise, sampled
    mode, the motor's voltage included) and draws it; a batch of trajectories is refused."""
    system = SYS.replace(motor=ij.Motor(kt=0.5, km=0.5, R=2.0, gear=1.0, voltage_limit=12.0))
    exp = Experiment()
    traj = jax.jit(lambda s: ij.rollout(s, exp, X0, 400))(system)
    table = traj.to_table(system, exp)
    ref = ij.simulate(system, exp, (0.0, math.pi - 0.2, 0.0, 0.0), 400 * exp.sample_period, check=False)
    assert set(table) == set(ref) and "V" in ref
    for k in ref:
        np.testing.assert_array_equal(table[k], ref[k], err_msg=k)
    fig = traj.plot(system, exp, title="a motor-driven rig")
    assert len(fig.axes) == 4 and fig.axes[2].get_ylabel().startswith("u")
    levels = [abs(float(line.get_ydata()[0])) for line in fig.axes[2].get_lines()]
    assert float(system.torque_limit(exp)) in levels  # the motor's limit, not the experiment's 4 N m
    assert float(system.torque_limit(exp)) != float(exp.torque_limit)
    batch = jax.vmap(lambda x: ij.rollout(SYS, Experiment(), x, 10))(jnp.stack([X0, X0]))
    with pytest.raises(ij.ParameterError, match="one trajectory"):
        batch.to_table(SYS, Experiment())


def test_one_rollout_runs_the_sampled_loop_the_open_loop_and_continuous_time():
    """rollout_sampled and rollout_open_loop are rollout's options: the same arrays, bit for bit.
    The open loop under a recorded torque: scipy's Radau on the plant's field over each hold (the torque
    clipped at the limit by hand) within 1e-6,
    the readings quantised, u the torque the plant felt; a wrong-length profile or a torque in
    continuous time is refused."""
    exp = Experiment()
    key = jax.random.PRNGKey(5)
    a, b = ij.rollout(SYS, exp, X0, 120, key=key), ij.rollout_sampled(SYS, exp, X0, 120, key=key)
    for name in ("x", "u", "q_meas", "dq_est", "x_final"):
        np.testing.assert_array_equal(getattr(a, name), getattr(b, name), err_msg=name)
    assert ij.rollout(SYS, exp, X0, 10, "continuous").q_meas is None

    n, ts = 120, exp.sample_period
    torque = 6.0 * np.sin(np.arange(n) * ts * 2 * np.pi * 4.0)  # beyond the 4 N m limit at its peaks
    tr = jax.jit(lambda u: ij.rollout(SYS, exp, X0, n, torque=u))(jnp.asarray(torque))
    ys, qm = ij.rollout_open_loop(SYS, exp, X0[:5], jnp.asarray(torque))
    np.testing.assert_array_equal(np.asarray(tr.x[:, :5]), np.asarray(ys))
    np.testing.assert_array_equal(np.asarray(tr.q_meas), np.asarray(qm))
    applied = np.clip(torque, -exp.torque_limit, exp.torque_limit)
    np.testing.assert_array_equal(np.asarray(tr.u), applied)
    assert np.all(np.asarray(tr.x[:, 5]) == float(X0[5]))  # no observer runs open loop

    field = jax.jit(lambda y, u: dynamics.plant_rate(SYS.rig, SYS.friction, y, u))  # eq. (5)
    jac = jax.jit(jax.jacfwd(lambda y, u: dynamics.plant_rate(SYS.rig, SYS.friction, y, u)))
    y, ref = np.asarray(X0[:5]), []
    for k in range(n):  # scipy's Radau over each hold, the torque clipped by hand
        ref.append(y)
        u = applied[k]
        sol = solve_ivp(
            lambda t, v, u=u: np.asarray(field(jnp.asarray(v), u)), (0.0, ts), y, method="Radau",
            rtol=1e-10, atol=1e-13, jac=lambda t, v, u=u: np.asarray(jac(jnp.asarray(v), u)),
        )  # fmt: skip
        y = sol.y[:, -1]
    np.testing.assert_allclose(np.asarray(tr.x[:, :4]), np.array(ref)[:, :4], rtol=0, atol=1e-6)
    step = 2 * np.pi / exp.counts_arm
    assert np.abs(np.asarray(tr.q_meas[:, 0]) / step - np.round(np.asarray(tr.q_meas[:, 0]) / step)).max() < 1e-6
    with pytest.raises(ij.ParameterError, match="one value per sample"):
        ij.rollout(SYS, exp, X0, n + 1, torque=jnp.asarray(torque))
    with pytest.raises(ij.ParameterError, match="sampled mode only"):
        ij.rollout(SYS, exp, X0, n, "continuous", torque=jnp.asarray(torque))
