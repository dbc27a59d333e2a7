"""The fixed-step exponential integrator against scipy Radau (rtol 1e-10)."""

import math
from functools import partial

import jax
import jax.numpy as jnp
import numpy as np
import pytest
from reference import radau
from scipy.integrate import solve_ivp

import idapbc_jax as ij
from idapbc_jax import Experiment, System, dynamics, integrate, twin

SYS = System()
EXP = Experiment(saturate=False)
STARTS = [
    (0.0, math.pi - 0.2, 0.0, 0.0),
    (-1.0, math.pi - 0.1, -2.0, 0.5),
    (0.3, math.pi + 0.15, 0.5, -0.5),
]


def test_phi_functions_against_definitions():
    z = jnp.array([-60.0, -3.0, -0.7, -0.5000001, -0.4999999, -0.1, -1e-6, 0.0, 1e-6, 0.3, 2.0])
    e, p1, p2, p3, _ = integrate.phi_functions(z)
    for zi, ei, a, b, c in zip(np.asarray(z), e, p1, p2, p3):
        # mpmath-free reference: long series in exact rational steps for small |z|, closed forms otherwise
        if abs(zi) < 1.0:
            terms = [zi**j for j in range(40)]
            r1 = sum(t / math.factorial(j + 1) for j, t in enumerate(terms))
            r2 = sum(t / math.factorial(j + 2) for j, t in enumerate(terms))
            r3 = sum(t / math.factorial(j + 3) for j, t in enumerate(terms))
        else:
            r1 = math.expm1(zi) / zi
            r2 = (math.expm1(zi) - zi) / zi**2
            r3 = (math.expm1(zi) - zi - zi**2 / 2) / zi**3
        assert float(ei) == pytest.approx(math.exp(zi), rel=1e-15)
        assert float(a) == pytest.approx(r1, rel=1e-13)
        assert float(b) == pytest.approx(r2, rel=1e-12)
        assert float(c) == pytest.approx(r3, rel=1e-11)
    # differentiable at the branch point and at 0
    d = jax.grad(lambda x: integrate.phi_functions(x)[3])(0.0)
    assert float(d) == pytest.approx(1 / 24, rel=1e-12)


@pytest.mark.slow
@pytest.mark.parametrize("start", STARTS)
def test_continuous_default_step_matches_radau(start):
    x0 = ij.initial_state(SYS.rig, *start)
    n = 5000
    ro = jax.jit(ij.rollout_continuous, static_argnums=(3,))(SYS, EXP, x0, n)
    ref = radau(lambda x: dynamics.closed_loop_rate(SYS, EXP, x), x0, np.asarray(ro.t))
    err = np.abs(np.asarray(ro.x)[:, :2] - ref[:, :2]).max()
    assert err <= 1e-6, err
    # it really goes somewhere: settles at the target
    assert abs(float(ro.x[-1, 0]) - EXP.qd1) < 0.2 and abs(float(ro.x[-1, 1]) - math.pi) < 0.05


def test_plant_at_50_rad_per_s_with_zoh_torque_matches_radau():
    """The sampled twin's plant step (default sub-steps) at arm speeds up to 50 rad/s,
    through a velocity reversal, against Radau sample by sample. (Over longer open-loop
    runs the whirling pendulum is chaotic and any two integrators drift apart.)"""
    rig, fr = SYS.rig, SYS.friction
    exp = Experiment()
    y0 = jnp.concatenate(
        [jnp.array([0.0, 0.3]), ij.momenta(rig, jnp.array([0.0, 0.3]), jnp.array([50.0, 0.0])), jnp.zeros(1)]
    )
    n = 100  # 0.25 s: full braking torque takes the arm from 50 rad/s through a reversal
    u = np.full(n, -4.0)
    step = jax.jit(lambda y, uu: twin.plant_sample_step(SYS, exp, y, uu))
    ys, yr = [np.asarray(y0)], [np.asarray(y0)]
    y, r = y0, np.asarray(y0)

    def augmented(v):  # the held torque rides along as a constant state
        return jnp.concatenate([dynamics.plant_rate(rig, fr, v[:5], v[5]), jnp.zeros(1)])

    f = jax.jit(augmented)
    jac = jax.jit(jax.jacfwd(augmented))
    for k in range(n):
        y = step(y, u[k])
        sol = solve_ivp(
            lambda _, v: np.asarray(f(jnp.asarray(v))),
            (0.0, exp.sample_period),
            np.append(r, u[k]),
            method="Radau",
            rtol=1e-10,
            atol=1e-13,
            jac=lambda _, v: np.asarray(jac(jnp.asarray(v))),
        )
        r = sol.y[:5, -1]
        ys.append(np.asarray(y))
        yr.append(r)
    ys, yr = np.array(ys), np.array(yr)
    dq1 = np.array([float(ij.velocities(rig, jnp.asarray(v[:2]), jnp.asarray(v[2:4]))[0]) for v in ys])
    assert dq1.max() > 45 and (np.diff(np.sign(dq1)) != 0).sum() >= 1  # fast and through a reversal
    assert np.abs(ys[:, :2] - yr[:, :2]).max() <= 1e-6
    # the bristle state stays inside its invariant bound
    assert np.abs(ys[:, 4]).max() <= fr.fc / fr.sigma0 * (1 + 1e-9)


def test_dahl_exact_step_against_radau():
    fr = ij.Dahl()
    for v, z0 in [(0.3, 0.0), (-2.0, 1e-4), (50.0, -2.69e-4), (0.0, 1e-4)]:
        got = float(dynamics.dahl_bristle_step(fr, jnp.asarray(z0), jnp.asarray(v), 1e-3))
        ref = radau(lambda z, v=v: jnp.atleast_1d(ij.dahl_rate(fr, z[0], v)), [z0], np.array([0.0, 1e-3]))[-1, 0]
        assert got == pytest.approx(ref, abs=1e-13)


def test_jit_vmap_and_plain_agree():
    starts = jnp.stack([ij.initial_state(SYS.rig, *s) for s in STARTS])
    f = partial(ij.rollout_continuous, SYS, EXP, n_outputs=50)
    plain = [f(x) for x in starts]
    jitted = jax.jit(f)
    batched = jax.jit(jax.vmap(f))(starts)
    for i, x in enumerate(starts):
        np.testing.assert_allclose(np.asarray(jitted(x).x), np.asarray(plain[i].x), rtol=1e-12, atol=1e-14)
        np.testing.assert_allclose(np.asarray(batched.x[i]), np.asarray(plain[i].x), rtol=1e-12, atol=1e-14)


def test_second_call_same_shapes_does_not_recompile():
    f = jax.jit(jax.vmap(lambda s, x: ij.rollout_sampled(s, Experiment(), x, 40).x_final, in_axes=(None, 0)))
    x = jnp.stack([ij.initial_state(SYS.rig, *s) for s in STARTS])
    f(SYS, x)
    before = f._cache_size()
    other = System(gains=ij.Gains(kv=10.0), friction=ij.Dahl(fc=0.6))  # new leaf values, same shapes
    f(other, x + 0.01)
    assert f._cache_size() == before


def test_phi_doubling_identity():
    y = jnp.array([-400.0, -20.0, -2.0, -0.6, -0.26, -0.24, -0.1, -1e-8, 0.0, 0.2])
    got = integrate.phi_doubling(*integrate.phi_functions(y))
    for k, (g, ref) in enumerate(zip(got, integrate.phi_functions(2.0 * y))):
        np.testing.assert_allclose(np.asarray(g), np.asarray(ref), rtol=5e-14, atol=1e-300, err_msg=f"k={k}")


def test_unrolled_step_and_sparse_linear_part_match_the_scanned_dense_step():
    """The forward-sweep form (stages written out, sparse decay and coupling) is the same method."""
    x = ij.initial_state(SYS.rig, 0.2, math.pi - 0.1, 1.5, -0.7, 1e-4, -5e-5)
    lam, lam_hat = 3700.0 * 1.3, 3500.0 * 1.3
    dense_decay = jnp.array([0.0, 0.0, 0.0, 0.0, lam, lam_hat])
    dense_c = jnp.zeros((6, 6)).at[2, 4].set(-2764.0).at[2, 5].set(2764.0)
    sparse_c = ((2, 4, jnp.asarray(-2764.0)), (2, 5, jnp.asarray(2764.0)))
    rate = partial(dynamics.closed_loop_rate, SYS, Experiment(saturate=False))
    ref = integrate.etdrk4_step(rate, x, dense_decay, 1e-4, dense_c)
    for decay, c in ((dense_decay, dense_c), (((4, lam), (5, lam_hat)), sparse_c), (((4, lam), (5, lam_hat)), dense_c)):
        for unroll in (False, True):
            got = integrate.etdrk4_step(rate, x, decay, 1e-4, c, unroll)
            np.testing.assert_allclose(np.asarray(got), np.asarray(ref), rtol=1e-13, atol=1e-17)


def test_plant_rate_momentum_equation_is_the_gradient_of_the_hamiltonian():
    rng = np.random.default_rng(0)
    for _ in range(5):
        y = jnp.asarray(rng.normal(size=5) * [1.0, 1.0, 0.05, 0.02, 1e-4])
        r = dynamics.plant_rate(SYS.rig, SYS.friction, y, 0.3)
        grad_h = jax.grad(dynamics.hamiltonian, argnums=1)(SYS.rig, y[:2], y[2:4])
        dq = ij.velocities(SYS.rig, y[:2], y[2:4])
        f = ij.dahl_force(SYS.friction, y[4], dq[0])
        np.testing.assert_allclose(
            np.asarray(r[2:4]), np.asarray(-grad_h + jnp.stack([0.3 - f, 0.0])), rtol=1e-12, atol=1e-15
        )
