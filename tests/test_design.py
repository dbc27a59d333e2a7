"""The IDA-PBC design: generic law vs closed form, matching equations, gains."""

import math

import jax
import jax.numpy as jnp
import numpy as np
import pytest

import idapbc_jax as ij
from idapbc_jax import Gains, Rig, dynamics
from idapbc_jax import design as ida_design

RIG, GAINS, QD1 = Rig(), Gains(), -math.pi / 2


def admissible_states(n, seed=0, gains=GAINS):
    rng = np.random.default_rng(seed)
    half = ij.admissibility(RIG, gains, 0.15).interval[1] - math.pi
    q = np.stack([rng.uniform(-3, 3, n), math.pi + rng.uniform(-half, half, n)], axis=1)
    p = rng.normal(scale=0.05, size=(n, 2))
    return jnp.asarray(q), jnp.asarray(p)


@pytest.mark.parametrize("gains", [GAINS, Gains(k1=0.5, k2=1.2, k3=0.6, kp=0.5, kv=3.0)])
def test_generic_law_matches_closed_form(gains):
    q, p = admissible_states(200, gains=gains)
    design = ij.furuta_design(RIG, gains, QD1)
    generic = jax.vmap(lambda qq, pp: ida_design.ida_pbc_law(design, gains.kv, qq, pp)[0])(q, p)
    closed = jax.vmap(lambda qq, pp: ij.furuta_ida_pbc(RIG, gains, QD1, qq, pp))(q, p)
    rel = np.abs(np.asarray(generic - closed)) / np.maximum(np.abs(np.asarray(closed)), 1e-3)
    assert rel.max() < 1e-10


def test_matching_residuals_vanish_for_the_papers_design():
    q, p = admissible_states(200, seed=1)
    design = ij.furuta_design(RIG, GAINS, QD1)
    kin, pot = jax.vmap(lambda qq, pp: ida_design.matching_residuals(design, qq, pp))(q, p)
    # scale: the size of the individual terms of each equation
    assert np.abs(np.asarray(kin)).max() < 1e-12
    assert np.abs(np.asarray(pot)).max() < 1e-13


def test_matching_residuals_detect_a_wrong_design():
    """The printed eq. (27), V = +a4 cos q2, violates the potential matching equation."""
    q, p = admissible_states(50, seed=2)
    good = ij.furuta_design(RIG, GAINS, QD1)
    printed = good._replace(potential=lambda qq: RIG.a4 * jnp.cos(qq[1]))
    _, pot = jax.vmap(lambda qq, pp: ida_design.matching_residuals(printed, qq, pp))(q, p)
    assert np.abs(np.asarray(pot)).max() > 1e-2
    wrong_j2 = good._replace(interconnection=lambda qq, pp: jnp.zeros((2, 2)))
    kin, _ = jax.vmap(lambda qq, pp: ida_design.matching_residuals(wrong_j2, qq, pp))(q, p)
    assert np.abs(np.asarray(kin)).max() > 1e-4


def test_gammas_are_rows_of_md_minv():
    q, _ = admissible_states(20, seed=3)
    for qq in q:
        md_minv = np.asarray(ij.desired_inertia(RIG, GAINS, qq)) @ np.linalg.inv(
            np.asarray(dynamics.inertia_matrix(RIG, qq))
        )
        g = np.array([float(v) for v in ida_design.md_rows_of_md_minv(RIG, GAINS, qq)])
        np.testing.assert_allclose(g, md_minv.ravel(), rtol=1e-12, atol=1e-14)


def test_annihilator():
    gp = ida_design.annihilator(jnp.array([[1.0], [0.0]]))
    np.testing.assert_allclose(np.asarray(gp), [[0.0, 1.0]], atol=1e-15)
    G = jnp.array([[1.0, 0.0], [0.0, 1.0], [1.0, 1.0]])
    gp = ida_design.annihilator(G)
    assert gp.shape == (1, 3)
    np.testing.assert_allclose(np.asarray(gp @ G), 0.0, atol=1e-14)


def test_epsilon_and_k3_bound_against_independent_numbers():
    a1, a2, a3 = RIG.a1, RIG.a2, RIG.a3
    k1, k2 = 0.7, 0.7
    r1 = k1 * a2**2 + k1**2 * k2 * a2 * a3
    r2 = k1 * a2**2 + k1 * a3**2
    r3 = k1 * a1 * a3 - k1**2 * k2 * a3**2
    eps = math.acos(math.sqrt(r1 / r2))
    assert float(ij.epsilon(RIG, GAINS)) == pytest.approx(eps, rel=1e-14)
    # SPEC: 0.547 rad (31.35 deg), not the printed 0.45 rad
    assert eps == pytest.approx(0.547, abs=5e-4)
    th = eps - 0.15
    bound = r3**2 * math.cos(th) ** 2 / ((k1 * k2 * a3 + a2 * math.sin(th) ** 2) * (-r1 + r2 * math.cos(th) ** 2))
    assert float(ij.k3_lower_bound(RIG, GAINS, 0.15)) == pytest.approx(bound, rel=1e-13)
    # the printed bound k3 > 0.1288 (SPEC: formula gives 0.1299)
    assert bound == pytest.approx(0.1288, rel=0.01)
    adm = ij.admissibility(RIG, GAINS, 0.15)
    assert adm.ok and adm.a1_holds and adm.a3_holds
    assert not ij.admissibility(RIG, GAINS.replace(k1=1.1, k2=1.0), 0.15).a1_holds
    assert not ij.admissibility(RIG, GAINS.replace(k3=0.12), 0.15).a3_holds
    assert not ij.admissibility(RIG, GAINS, 0.6).delta_valid


def test_md_positive_interval_against_eigenvalues():
    half = ij.admissible_q2_halfwidth(RIG, GAINS)
    # (A3) guarantees Md > 0 on pi -+ (eps - delta): the exact interval is wider
    assert half > float(ij.epsilon(RIG, GAINS)) - 0.15
    for theta, expect in [(half - 1e-6, True), (half + 1e-6, False)]:
        md = np.asarray(ij.desired_inertia(RIG, GAINS, jnp.array([0.0, math.pi + theta])))
        assert (np.linalg.eigvalsh(md).min() > 0) == expect
    lo, hi = ij.admissibility(RIG, GAINS, 0.15).interval
    assert ida_design.md_positive_on(RIG, GAINS, lo, hi)
    assert not ida_design.md_positive_on(RIG, GAINS, math.pi, math.pi + half + 0.01)


def test_desired_energy_gradient_closed_form_vs_autodiff():
    """The Appendix's ∇2Hd (inside furuta_ida_pbc) equals autodiff of Hd: checked via
    u_es with J2 = 0 and kv = 0 against -γ·∇Hd computed by jax.grad."""
    q, p = admissible_states(50, seed=4)
    g0 = GAINS.replace(kv=1e-300)
    for qq, pp in zip(q, p):
        grad = jax.grad(lambda x: ij.desired_hamiltonian(RIG, g0, QD1, x, pp))(qq)
        gam = ida_design.md_rows_of_md_minv(RIG, g0, qq)
        md_inv_p = jnp.linalg.solve(ij.desired_inertia(RIG, g0, qq), pp)
        j2 = ida_design.interconnection_j2(RIG, g0, qq, pp)
        ref = -(gam[0] * grad[0] + gam[1] * grad[1]) + j2 * md_inv_p[1]
        got = ij.furuta_ida_pbc(RIG, g0, QD1, qq, pp)
        assert abs(float(got - ref)) <= 1e-11 * max(1.0, abs(float(ref)))


def test_vd_minimum_at_equilibrium():
    q0 = jnp.array([QD1, math.pi])
    assert abs(float(ij.desired_potential(RIG, GAINS, QD1, q0))) < 1e-15
    g = jax.grad(lambda q: ij.desired_potential(RIG, GAINS, QD1, q))(q0)
    np.testing.assert_allclose(np.asarray(g), 0.0, atol=1e-14)
    h = np.asarray(jax.hessian(lambda q: ij.desired_potential(RIG, GAINS, QD1, q))(q0))
    assert np.linalg.eigvalsh(h).min() > 0


def random_admissible_gains(rng):
    """Gains with k1 != k2 over a decade each, inside (A1) and (A3) for delta = 0.15."""
    while True:
        k1, k2 = 10 ** rng.uniform(-1, 0.3, 2)
        if not k1 * k2 < 0.9 * RIG.a3 / RIG.a2 or abs(k1 / k2 - 1) < 0.2:
            continue
        g = Gains(
            k1=float(k1),
            k2=float(k2),
            k3=1.0,
            kp=float(10 ** rng.uniform(-1.5, 0)),
            kv=float(10 ** rng.uniform(0, 1.5)),
        )
        adm = ij.admissibility(RIG, g, 0.15)
        if adm.delta_valid:
            return g.replace(k3=float(adm.k3_bound * 10 ** rng.uniform(0.02, 0.5)))


@pytest.mark.parametrize("seed", range(5))
def test_design_holds_for_random_gains_with_k1_not_k2(seed):
    """Matching equations, closed form = generic law, Md > 0 on the (A3) interval and not beyond ε."""
    rng = np.random.default_rng(100 + seed)
    gains = random_admissible_gains(rng)
    adm = ij.admissibility(RIG, gains, 0.15)
    assert adm.ok
    q, p = admissible_states(100, seed=seed, gains=gains)
    design = ij.furuta_design(RIG, gains, QD1)
    kin, pot = jax.vmap(lambda qq, pp: ida_design.matching_residuals(design, qq, pp))(q, p)
    assert np.abs(np.asarray(kin)).max() < 1e-10 and np.abs(np.asarray(pot)).max() < 1e-11
    generic = jax.vmap(lambda qq, pp: ida_design.ida_pbc_law(design, gains.kv, qq, pp)[0])(q, p)
    closed = jax.vmap(lambda qq, pp: ij.furuta_ida_pbc(RIG, gains, QD1, qq, pp))(q, p)
    np.testing.assert_allclose(np.asarray(generic), np.asarray(closed), rtol=1e-9, atol=1e-9)
    lo, hi = adm.interval
    assert ida_design.md_positive_on(RIG, gains, lo, hi)
    eps = float(ij.epsilon(RIG, gains))
    # d3 of Md changes sign at |q2 - pi| = epsilon: just inside it is positive, just outside it is not
    d3 = [float(ij.desired_inertia(RIG, gains, jnp.array([0.0, math.pi + s * eps]))[1, 1]) for s in (0.999, 1.001)]
    assert d3[0] > 0 > d3[1]
    # the certificate: Hd_total never increases along the continuous loop (no saturation)
    system = ij.System(gains=gains)
    exp = ij.Experiment(saturate=False)
    from idapbc_jax import certificate

    xs = jnp.concatenate([q, p, jnp.zeros((q.shape[0], 2))], axis=1)
    rate = jax.vmap(lambda x: certificate.hd_total_rate(system, exp, x))(xs)
    assert float(jnp.max(rate)) <= 1e-12
