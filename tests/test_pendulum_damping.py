"""The pendulum joint's viscous friction b2, identified from a log of an independent simulation:
the Furuta pendulum's Euler–Lagrange equations written out here (from its kinetic energy
T = ½(a1 + a2 sin²q2)q̇1² + a3 cos q2 q̇1q̇2 + ½a2q̇2² and V = −a4 cos q2, eq. 28's constants
from Table I's dimensions), integrated by scipy's DOP853, not the package's plant."""

import math

import numpy as np
import pytest
from scipy.integrate import solve_ivp

import idapbc_jax as ij
import identification as idn

ZETA = 0.04  # a desktop rig's pendulum: free swings decay with ζ ≈ 0.04


def damped_rig(zeta: float = ZETA) -> ij.Rig:
    rig = ij.Rig()
    a2, a4 = rig.I2 + rig.m2 * rig.lc2**2, rig.m2 * rig.g * rig.lc2  # eq. 28, written out
    return rig.replace(b2=2 * zeta * math.sqrt(a2 * a4))


def lagrange_rate(p: dict, y, u: float):
    """(q̇1, q̇2, q̈1, q̈2, ż) of the Furuta pendulum with Dahl friction at the arm and viscous
    friction b2 at the pendulum: M(q) q̈ = (u − f − 2a2 s c q̇1q̇2 + a3 s q̇2², a2 s c q̇1² − a4 s − b2 q̇2)."""
    q2, d1, d2, z = y[1], y[2], y[3], y[4]
    s, c = math.sin(q2), math.cos(q2)
    m11, m12, m22 = p["a1"] + p["a2"] * s * s, p["a3"] * c, p["a2"]
    f = p["sigma0"] * z + p["fv"] * d1
    r1 = u - f - 2 * p["a2"] * s * c * d1 * d2 + p["a3"] * s * d2 * d2
    r2 = p["a2"] * s * c * d1 * d1 - p["a4"] * s - p["b2"] * d2
    det = m11 * m22 - m12 * m12
    dd1, dd2 = (m22 * r1 - m12 * r2) / det, (m11 * r2 - m12 * r1) / det
    return [d1, d2, dd1, dd2, d1 - p["sigma0"] / p["fc"] * abs(d1) * z]


def constants(rig, friction) -> dict:
    """eq. 28 from Table I's dimensions, written out, and the friction."""
    return {
        "a1": rig.I1 + rig.m1 * rig.lc1**2 + rig.m2 * rig.l1**2,
        "a2": rig.I2 + rig.m2 * rig.lc2**2,
        "a3": rig.m2 * rig.l1 * rig.lc2,
        "a4": rig.m2 * rig.g * rig.lc2,
        "b2": rig.b2,
        "sigma0": friction.sigma0,
        "fc": friction.fc,
        "fv": friction.fv,
    }


def swinging_log(rig, friction, duration, dt, counts, seed):
    """The pendulum hanging and swung by a multisine-plus-square arm torque, each sample's torque
    held; the readings quantised to ``counts`` per revolution after a third of a count of
    Gaussian noise."""
    rng = np.random.default_rng(seed)
    p = constants(rig, friction)
    n = int(round(duration / dt))
    t = np.arange(n + 1) * dt
    f = np.array([0.7, 1.9, 3.1])
    ph = rng.uniform(0, 2 * np.pi, 3)
    u = 0.3 * np.sum(np.sin(2 * np.pi * f[:, None] * t[None, :] + ph[:, None]), axis=0)
    u = u + 0.6 * np.sign(np.sin(2 * np.pi * 0.45 * t))
    y = np.array([0.0, 0.3, 0.0, 0.0, 0.0])
    q = [y[:2].copy()]
    for k in range(n):
        sol = solve_ivp(
            lambda _, v, uk=u[k]: lagrange_rate(p, v, uk), (0, dt), y, method="DOP853", rtol=1e-8, atol=1e-11
        )
        y = sol.y[:, -1]
        q.append(y[:2].copy())
    step = 2 * np.pi / counts
    q = np.array(q)
    read = np.round((q + rng.normal(scale=step / 3, size=q.shape)) / step) * step
    return idn.Log.from_arrays(t, read, u, source=f"swinging pendulum, seed {seed}")


def test_the_independent_equations_are_the_packages_plant():
    """The vector field above against the package's (its momenta converted to velocities), at
    random states of a damped rig: the same equations, written twice."""
    import jax.numpy as jnp

    from idapbc_jax import dynamics

    rng = np.random.default_rng(0)
    rig, fr = damped_rig(), ij.Dahl()
    p = constants(rig, fr)
    for _ in range(10):
        q = rng.uniform(-math.pi, math.pi, 2)
        dq = rng.normal(size=2)
        z = rng.uniform(-1, 1) * fr.fc / fr.sigma0
        u = rng.uniform(-2, 2)
        ref = np.array(lagrange_rate(p, [q[0], q[1], dq[0], dq[1], z], u))
        x = jnp.concatenate([jnp.asarray(q), ij.momenta(rig, jnp.asarray(q), jnp.asarray(dq)), jnp.asarray([z])])
        h = 1e-6  # q̈ of the package from its momenta's rate: d/dt (M⁻¹p)
        dx = np.asarray(dynamics.plant_rate(rig, fr, x, jnp.asarray(u)))
        x2 = np.asarray(x) + h * dx
        dq2 = np.asarray(ij.velocities(rig, jnp.asarray(x2[:2]), jnp.asarray(x2[2:4])))
        ddq = (dq2 - dq) / h
        np.testing.assert_allclose(dx[:2], ref[:2], rtol=1e-9, atol=1e-12)
        np.testing.assert_allclose(ddq, ref[2:4], rtol=1e-4, atol=1e-4)
        assert dx[4] == pytest.approx(ref[4], rel=1e-9, abs=1e-12)


@pytest.mark.slow
def test_the_pendulums_damping_is_identified_beside_the_arms_friction():
    """σ0, fc, fv and b2 from a 3 s log of a 2048-count rig at 2.5 ms, started from b2 = 0: fc,
    fv and b2 within 10 %, each covered by 3 standard errors."""
    rig, friction = damped_rig(), ij.Dahl()
    log = swinging_log(rig, friction, 3.0, 2.5e-3, 2048, seed=1)
    model = idn.FurutaModel.of(
        ij.System(rig=rig.replace(b2=0.0), friction=friction.replace(sigma0=2000.0, fc=0.6, fv=0.2))
    )
    settings = idn.FitSettings(window=0.5, substeps=4, max_iter=30, gn_iter=20, rtol=1e-8, restarts=0)
    r = idn.fit(log, model, ("sigma0", "fc", "fv", "b2"), settings=settings, progress=print)
    truth = {"sigma0": friction.sigma0, "fc": friction.fc, "fv": friction.fv, "b2": rig.b2}
    for k in ("fc", "fv", "b2"):
        assert r.values[k] == pytest.approx(truth[k], rel=0.10), (k, r.values, r.std)
    for k in truth:
        assert abs(r.values[k] - truth[k]) <= 3 * r.std[k], (k, r.values[k], truth[k], r.std[k])
    assert r.units["b2"] == "N m s/rad"


def test_a_negative_b2_start_is_refused_before_work_and_a_fitted_one_is_carried(tmp_path, capsys):
    """--set b2=-1: one line, exit 2, no output; a fitted b2 just below 0 (an estimate whose
    error covers 0) still gives the model's plant."""
    from idapbc_jax.cli import main

    t = np.arange(400) * 2.5e-3
    path = tmp_path / "f.csv"
    idn.save_log_csv(path, t, np.column_stack([0.1 * np.sin(3 * t), 0.05 * np.cos(5 * t)]), 0.5 * np.sin(7 * t))
    out = tmp_path / "o"
    argv = ["identify", str(path), "--model", "furuta", "--fit", "fc,b2", "--set", "b2=-1", "--out", str(out)]
    assert main(argv) == 2
    err = capsys.readouterr().err.strip()
    assert "b2" in err and ">= 0" in err and len(err.splitlines()) == 1, err
    assert not out.exists()
    assert float(idn.FurutaModel(b2=-1e-5).system.rig.b2) == -1e-5
