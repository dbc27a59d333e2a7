"""A voltage-driven rig: the [motor] table (kt, km, R, gear, voltage limit) in the plant, the twin,
the configuration and identification, against an independent simulation of the rig.

The independent rig is the Euler–Lagrange one of ``test_pendulum_damping`` (its equations written
out there, integrated by scipy's DOP853), driven here through a DC motor written out from its
circuit, τ = n kt (V − n km q̇1) / R (the armature's inductance neglected), the voltage held
over each sample and clipped at the driver's limit: nothing of the package's plant or of its
motor's folding of the back-EMF into the arm's viscous friction is used."""

import json
import math

import jax
import jax.numpy as jnp
import numpy as np
import pytest
from scipy.integrate import solve_ivp
from test_any_rig import DESKTOP
from test_pendulum_damping import constants, lagrange_rate

import idapbc_jax as ij
import identification as idn
from idapbc_jax.cli import main

# the common desktop rig (arm 85 mm / 95 g, pendulum 129 mm / 24 g), its pendulum damped (ζ ≈ 0.04)
RIG = ij.Rig(l1=0.085, m1=0.095, lc1=0.0425, I1=5.72e-5, l2=0.129, m2=0.024, lc2=0.0645, I2=3.33e-5, b2=3.6e-5)
FRICTION = ij.Dahl(sigma0=7.4, fc=0.002, fv=0.0015)
MOTOR = {"kt": 0.042, "km": 0.042, "R": 8.4, "gear": 1.0, "voltage_limit": 10.0}
DESKTOP_TOML = (
    DESKTOP.replace("I2 = 3.33e-5\n", "I2 = 3.33e-5\nb2 = 3.6e-5\n").replace("torque_limit = 0.1\n", "")
    + "[motor]\nkt = 0.042\nkm = 0.042\nR = 8.4\nvoltage_limit = 10.0\n"
)  # test_any_rig's desktop rig, its pendulum damped and driven by its motor (the torque limit is the motor's)


def voltage_rig(rig, friction, motor: dict, volts, dt, y0, saturate=True):
    """The rig's states (q1, q2, q̇1, q̇2, z) at each sample under the voltages ``volts`` (N,),
    each held over a sample (clipped at the limit where ``saturate``), from y0: N + 1 rows."""
    p = constants(rig, friction)
    n, kt, km, r = motor["gear"], motor["kt"], motor["km"], motor["R"]
    y = np.asarray(y0, dtype=float)
    out = [y.copy()]
    for v in volts:
        v = float(np.clip(v, -motor["voltage_limit"], motor["voltage_limit"])) if saturate else float(v)

        def rate(_, s, v=v):
            return lagrange_rate(p, s, n * kt * (v - n * km * s[2]) / r)  # the armature circuit, at q̇1

        y = solve_ivp(rate, (0.0, dt), y, method="DOP853", rtol=1e-10, atol=1e-13).y[:, -1]
        out.append(y.copy())
    return np.array(out)


def binary_volts(n, level, seed, hold=8):
    """A random binary voltage ±level, each value held for ``hold`` samples."""
    rng = np.random.default_rng(seed)
    return np.repeat(level * np.sign(rng.uniform(-1, 1, n // hold + 1)), hold)[:n]


def _twin_states(system, experiment, y_lagrange0, torque):
    y0 = np.concatenate([y_lagrange0[:2], np.asarray(ij.momenta(system.rig, y_lagrange0[:2], y_lagrange0[2:4])), [0.0]])
    ys, _ = ij.rollout_open_loop(system, experiment, jnp.asarray(y0), jnp.asarray(torque))
    dq = np.array([np.asarray(ij.velocities(system.rig, y[:2], y[2:4])) for y in np.asarray(ys)])
    return np.asarray(ys), dq


def test_the_twin_of_a_voltage_driven_rig_moves_as_its_independent_equations():
    """Open loop, 2 s at 5 ms of a binary ±12 V drive (over the 10 V limit): the package's plant with
    a :class:`Motor`, fed the torque command g·V, follows the independent rig to 1e-7 rad (at 320 sub-steps:
    the arm's reversals converge slowly, 5e-5 rad at 20), saturated
    or not; without the back-EMF (no motor, the same torque) it does not."""
    motor = ij.Motor(**MOTOR)
    g = float(motor.torque_per_volt)
    assert g == pytest.approx(MOTOR["kt"] / MOTOR["R"]) and float(motor.torque_limit) == pytest.approx(0.05)
    assert float(motor.back_emf_damping) == pytest.approx(MOTOR["kt"] * MOTOR["km"] / MOTOR["R"])
    dt, n = 0.005, 400
    volts = binary_volts(n, 12.0, seed=3)
    y0 = np.array([0.0, 0.4, 0.0, 0.0, 0.0])
    system = ij.System(rig=RIG, friction=FRICTION, motor=motor)
    base = ij.Experiment(sample_period=dt, substeps=320, counts_arm=None, counts_pendulum=None)
    for saturate in (True, False):
        ref = voltage_rig(RIG, FRICTION, MOTOR, volts, dt, y0, saturate=saturate)
        ys, dq = _twin_states(system, base.replace(saturate=saturate), y0, g * volts)
        np.testing.assert_allclose(ys[:, :2], ref[:-1, :2], atol=1e-7, rtol=0)
        np.testing.assert_allclose(dq, ref[:-1, 2:4], atol=1e-5, rtol=0)
    # the back-EMF matters here: the torque-driven rig (no motor) leaves the voltage-driven one
    ys, _ = _twin_states(ij.System(rig=RIG, friction=FRICTION), base.replace(saturate=False), y0, g * volts)
    assert np.abs(ys[:, 0] - ref[:-1, 0]).max() > 1e-2


def test_a_motor_in_the_config_runs_in_volts_and_bad_motor_input_is_refused(tmp_path, capsys, monkeypatch):
    """simulate on the desktop rig with its motor: the CSV has the driver's voltage within ±10 V
    and u = g·V; the result's config has the [motor] table and reruns to the same run. Bad
    [motor] values, a torque limit beside a motor, and --input voltage without one: one line, exit
    2, no output."""
    monkeypatch.chdir(tmp_path)
    (tmp_path / "rig.toml").write_text(DESKTOP_TOML)
    (tmp_path / "gains.toml").write_text("[gains]\nk1 = 0.685\nk2 = 0.685\nk3 = 0.00529\nkp = 0.0052\nkv = 0.2317\n")
    argv = ["simulate", "--config", "rig.toml", "--gains", "gains.toml", "--x0", "0,3.0,0,0", "--duration", "4"]
    assert main([*argv, "--out", "run.csv"]) == 0
    run = ij.io.read_table_csv("run.csv")
    meta = json.loads((tmp_path / "run.meta.json").read_text())
    g = MOTOR["gear"] * MOTOR["kt"] / MOTOR["R"]
    assert np.abs(run["V"]).max() == pytest.approx(10.0)  # it saturates at the start
    np.testing.assert_allclose(run["u"], g * run["V"], rtol=1e-9)
    assert meta["columns"]["V"] == "V" and meta["config"]["motor"]["R"] == MOTOR["R"]
    assert meta["config"]["experiment"]["torque_limit"] == pytest.approx(g * 10.0)
    assert meta["verdict"]["ok"] and abs(run["q2"][-1] - math.pi) < 0.05
    # the run's own file reruns it
    assert (
        main(["simulate", "--config", "run.meta.json", "--x0", "0,3.0,0,0", "--duration", "4", "--out", "b.csv"]) == 0
    )
    np.testing.assert_array_equal(ij.io.read_table_csv("b.csv")["q2"], run["q2"])
    # the same rig driven by a torque (no [motor]) is another run
    (tmp_path / "torque.toml").write_text(DESKTOP_TOML.split("[motor]")[0] + "torque_limit = 0.05\n")
    argv_t = ["simulate", "--config", "torque.toml", "--gains", "gains.toml", "--x0", "0,3.0,0,0", "--duration", "4"]
    assert main([*argv_t, "--out", "t.csv"]) == 0
    assert "V" not in ij.io.read_table_csv("t.csv")
    assert not np.array_equal(ij.io.read_table_csv("t.csv")["q1"], run["q1"])
    capsys.readouterr()
    bad = {
        "R = -8.4": ("R = 8.4", "R = -8.4", "Motor.R must be > 0"),
        "a string": ("kt = 0.042", 'kt = "0.042"', "[motor] kt must be a number"),
        "a torque limit beside": ("[motor]", "torque_limit = 3.0\n[motor]", "conflicts with [motor]"),
        "unknown key": ("R = 8.4", "R = 8.4\nL = 0.001", "unknown key 'L' in [motor]"),
    }
    for name, (old, new, words) in bad.items():
        (tmp_path / "bad.toml").write_text(DESKTOP_TOML.replace(old, new, 1))
        assert main(["simulate", "--config", "bad.toml", "--x0", "0,3,0,0", "--out", "bad.csv"]) == 2, name
        err = capsys.readouterr().err.strip()
        assert words in err and len(err.splitlines()) == 1, (name, err)
        assert not (tmp_path / "bad.csv").exists()
    assert main(["simulate", "--config", "rig.toml", "--torque-limit", "1", "--x0", "0,3,0,0", "--out", "bad.csv"]) == 2
    assert "conflicts with [motor]" in capsys.readouterr().err
    idn.save_log_csv(tmp_path / "log.csv", np.arange(400) * 5e-3, np.zeros((400, 2)), np.ones(400))
    argv = ["identify", "log.csv", "--model", "furuta", "--input", "voltage", "--out", "o"]
    assert main(argv) == 2
    err = capsys.readouterr().err.strip()
    assert "[motor]" in err and len(err.splitlines()) == 1 and not (tmp_path / "o").exists()


def volt_logs(tmp_path, seeds, duration=3.0, dt=0.005, counts=2048, level=7.0):
    """Short open-loop experiments of the independent rig: the pendulum hanging, a binary ±level V
    drive; readings quantised to ``counts`` after a third of a count of Gaussian noise; u in volts."""
    paths = []
    n = int(round(duration / dt))
    step = 2 * np.pi / counts
    for seed in seeds:
        rng = np.random.default_rng(100 + seed)
        volts = np.append(binary_volts(n, level, seed), 0.0)  # n + 1 samples: whole windows
        ys = voltage_rig(RIG, FRICTION, MOTOR, volts[:-1], dt, [0.0, rng.uniform(-0.3, 0.3), 0.0, 0.0, 0.0])
        q = np.round((ys[:, :2] + rng.normal(scale=step / 3, size=(n + 1, 2))) / step) * step
        path = tmp_path / f"exp{seed}.csv"
        idn.save_log_csv(path, np.arange(n + 1) * dt, q, volts)
        paths.append(path)
    return paths


@pytest.mark.slow
def test_the_rig_friction_and_pendulum_damping_from_voltage_logs_of_several_experiments(tmp_path, capsys):
    """identify on three 3 s voltage logs of the independent rig (2048 counts, 5 ms), --input
    voltage with the config's motor: the friction and damping started 40 % off, the arm's and the
    pendulum's inertia and the pendulum's centre of mass 20 % off; fc, fv (the joint's own, the
    back-EMF apart), b2, I1, I2 and lc2 within 10 %, each covered by 3 standard errors."""
    logs = volt_logs(tmp_path, seeds=(1, 2, 3))
    start = DESKTOP_TOML.replace("fc = 0.002", "fc = 0.0028").replace("fv = 0.0015", "fv = 0.0009")
    start = start.replace("b2 = 3.6e-5", "b2 = 2e-5").replace("I1 = 5.72e-5", "I1 = 4.6e-5")
    (tmp_path / "start.toml").write_text(
        start.replace("I2 = 3.33e-5", "I2 = 4.0e-5").replace("lc2 = 0.0645", "lc2 = 0.058")
    )
    argv = ["identify", *map(str, logs), "--model", "furuta", "--input", "voltage"]
    argv += ["--config", str(tmp_path / "start.toml"), "--fit", "sigma0,fc,fv,b2,inertia,I2,lc2"]
    # 200 L-BFGS steps, then Levenberg-Marquardt, which crawls here: 30 of its steps land as close as
    # 100 did, in about half the time (BENCHMARKS.md, "A voltage-driven rig")
    argv += ["--max-iter", "200", "--gn-iter", "30", "--out", str(tmp_path / "fit")]
    assert main(argv) == 0
    capsys.readouterr()
    r = json.loads((tmp_path / "fit" / "result.json").read_text())
    truth = {"fc": FRICTION.fc, "fv": FRICTION.fv, "b2": RIG.b2, "inertia": RIG.I1, "I2": RIG.I2, "lc2": RIG.lc2}
    values = {k: v["value"] for k, v in r["params"].items()}
    std = {k: v["std"] for k, v in r["params"].items()}
    for k, v in truth.items():
        assert values[k] == pytest.approx(v, rel=0.10), (k, values, std)
        assert abs(values[k] - v) <= 3 * std[k], (k, values[k], v, std[k])
        assert r["params"][k]["identifiable"], k
    assert r["units"]["I2"] == "kg m^2" and r["units"]["lc2"] == "m"
    assert r["config"]["motor"]["kt"] == MOTOR["kt"]
    assert r["windows"]["dropped_tail_samples"] == 0
    assert not any("torque_limit" in w for w in r["warnings"])  # the motor's, not the user's key


def test_a_closed_loop_voltage_log_of_the_independent_rig_is_replayed_and_followed():
    """Closed-loop identification with a motor. The independent rig runs 3 s under the package's
    controller (the desktop rig's gains, the driver's back-EMF compensation, 2048-count readings
    after a third of a count of noise), which commands the voltage u/g; the log keeps the volts.
    Converted by ``torque_from_voltage``, the log's input is the controller's replayed torque to
    rounding (with the motor's back-EMF command in it: without the motor the replay misses it),
    and the fit's closed-loop simulation at the true rig, friction and motor, started from the
    rig's true states, follows the readings and the logged torque."""
    from idapbc_jax.twin import ControllerState, controller_update

    motor = ij.Motor(**MOTOR)
    g = float(motor.torque_per_volt)
    gains = ij.Gains(k1=0.685, k2=0.685, k3=0.00529, kp=0.0052, kv=0.2317)
    system = ij.System(rig=RIG, friction=FRICTION, gains=gains, motor=motor)
    dt, n, step = 0.005, 600, 2 * np.pi / 2048
    exp = ij.Experiment(sample_period=dt, counts_arm=2048, counts_pendulum=2048)
    update = jax.jit(lambda st, qm, k: controller_update(system, exp, st, qm, k)[:2])
    rng = np.random.default_rng(5)
    st = ControllerState(jnp.zeros(2), jnp.zeros(2), jnp.asarray(0.0))
    y = np.array([0.0, 3.0, 0.0, 0.0, 0.0])
    readings, volts, states = [], [], []
    for k in range(n):
        qm = np.round((y[:2] + rng.normal(scale=step / 3, size=2)) / step) * step
        u, st = update(st, jnp.asarray(qm), jnp.asarray(k))
        readings.append(qm)
        states.append(y)
        volts.append(float(u) / g)
        y = voltage_rig(RIG, FRICTION, MOTOR, [volts[-1]], dt, y)[-1]
    volts_arr, states = np.array(volts), np.array(states)
    assert np.abs(volts_arr).max() <= 10.0 + 1e-9 and np.abs(volts_arr).max() > 1.0
    assert abs(y[1] - math.pi) < 0.05  # the loop held the pendulum up
    log = idn.torque_from_voltage(idn.Log.from_arrays(np.arange(n) * dt, np.array(readings), volts_arr), motor)
    np.testing.assert_allclose(log.u, g * volts_arr, rtol=1e-12)
    loop = idn.ClosedLoop(system, exp)
    data = loop.prepare(log)
    assert data.mismatch < 1e-9 and data.compensate.mean() > 0.99, data.mismatch
    bare = idn.ClosedLoop(system.replace(motor=None), exp.replace(torque_limit=float(motor.torque_limit)))
    try:
        missed = bare.prepare(log).mismatch
    except ij.ParameterError:
        missed = math.inf
    assert missed > 1e-4, missed
    # from the rig's true state at each window's start, the simulated loop (the plant with the
    # motor's back-EMF, the controller's answer to its deviation) follows the readings to under
    # one count, and its torque the logged one to under 1 % of its RMS
    from identification._problem import WindowedLog

    model = idn.FurutaModel.of(system)
    prob = WindowedLog(
        log, model, ("fc", "fv"), model.start_values(log), idn.FitSettings(window=0.5, substeps=8), loop=loop
    )
    plant = prob.loop.plant_system(model.system.rig, model.friction)
    assert plant.motor == motor and float(plant.plant_friction.fv) == pytest.approx(
        FRICTION.fv + motor.back_emf_damping
    )
    true = np.array(
        [[*y[:2], *np.asarray(ij.momenta(RIG, y[:2], y[2:4])), y[4]] for y in states[np.asarray(prob.starts)]]
    )
    q, _, u = jax.vmap(lambda y0, ref, uw: prob.loop.simulate_window(plant, model.offset, y0, (*ref, uw), 8))(
        jnp.asarray(true), prob.reference, prob.u
    )
    assert np.sqrt(np.mean((np.asarray(q) - np.asarray(prob.q_meas)) ** 2)) < step
    u_rms = np.sqrt(np.mean(np.asarray(prob.u) ** 2))
    assert np.sqrt(np.mean((np.asarray(u) - np.asarray(prob.u)) ** 2)) < 0.01 * u_rms
