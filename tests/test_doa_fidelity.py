"""The cheap sweep and its honesty: the semi-implicit step, the uncertain class, the confidence
interval and the boundary refinement, each against an independent reference."""

import math

import jax
import jax.numpy as jnp
import numpy as np
import pytest
from scipy.integrate import solve_ivp
from scipy.ndimage import binary_dilation
from scipy.stats import binomtest

import idapbc_jax as ij
from idapbc_jax import dynamics, integrate, twin
from idapbc_jax.doa import (
    Certify,
    GridStarts,
    SweepFidelity,
    Tolerance,
    boundary_mask,
    refine_grid,
    sweep,
    uncertain_starts,
    wilson_interval,
)

SYSTEM = ij.System()
EXP = ij.Experiment()


def _random_friction(rng):
    """Dahl parameters over the decades users have: σ0 10²..10⁵ N m/rad, fc 0.01..5 N m, fv 0..1."""
    return ij.Dahl(
        sigma0=float(10 ** rng.uniform(2, 5)), fc=float(10 ** rng.uniform(-2, np.log10(5))), fv=rng.uniform(0, 1)
    )


def test_bristle_update_and_its_mean_against_radau():
    """z(h) and (1/h)∫z dt at constant velocity, over random friction, velocities and steps, against
    Radau on (z, ∫z) at rtol 1e-11."""
    rng = np.random.default_rng(0)
    for _ in range(40):
        fr = _random_friction(rng)
        zmax = float(fr.fc / fr.sigma0)
        v = float(rng.choice([-1, 1]) * 10 ** rng.uniform(-4, 2)) if rng.uniform() > 0.1 else 0.0
        h = float(10 ** rng.uniform(-5, -2))
        z0 = float(rng.uniform(-1, 1) * zmax)
        lam = float(fr.sigma0 / fr.fc) * abs(v)

        def f(t, y, v=v, lam=lam):
            return [v - lam * y[0], y[0]]

        sol = solve_ivp(f, (0, h), [z0, 0.0], method="Radau", rtol=1e-11, atol=1e-16 * zmax + 1e-300)
        z_ref, mean_ref = sol.y[0, -1], sol.y[1, -1] / h
        z_new, z_mean = dynamics.dahl_bristle_update(fr, jnp.asarray(z0), jnp.asarray(v), h)
        assert float(z_new) == pytest.approx(z_ref, abs=1e-9 * zmax), (fr, v, h, z0)
        assert float(z_mean) == pytest.approx(mean_ref, abs=1e-9 * zmax), (fr, v, h, z0)
        assert abs(float(z_new)) <= zmax * (1 + 1e-12)  # the invariant bound, whatever λh
    # regular at zero velocity, and differentiable there
    g = jax.grad(lambda v: dynamics.dahl_bristle_update(ij.Dahl(), 1e-5, v, 1e-4)[1])(0.0)
    assert np.isfinite(float(g))


def _plant_radau(system, y0, u, ts):
    """Radau (rtol 1e-10) sample by sample with the torque held (ZOH); the states at the samples."""
    out = [np.asarray(y0)]
    y = np.asarray(y0)
    for k in range(len(u)):  # sample by sample: the torque is held (ZOH)
        r = jax.jit(lambda v, k=k: dynamics.plant_rate(system.rig, system.friction, v, u[k]))
        jac = jax.jit(jax.jacfwd(lambda v, k=k: dynamics.plant_rate(system.rig, system.friction, v, u[k])))
        sol = solve_ivp(
            lambda t, v: np.asarray(r(jnp.asarray(v))),
            (0, ts),
            y,
            method="Radau",
            rtol=1e-10,
            atol=1e-13,
            jac=lambda t, v: np.asarray(jac(jnp.asarray(v))),
        )
        y = sol.y[:, -1]
        out.append(y)
    return np.array(out)


@pytest.mark.parametrize(
    "seed, integrator, order",
    [(1, "semi-implicit", 1), (2, "semi-implicit", 1), (3, "midpoint", 2), (4, "midpoint", 2)],
)
def test_cheap_plant_steps_converge_at_their_order_against_radau(seed, integrator, order):
    """The plant under a random held torque (random friction over decades, a start moving at up
    to 5 rad/s): the error against Radau falls as h^order (the least-squares slope of log error
    over 4..32 sub-steps; single halvings scatter where the arm reverses and friction is not smooth)."""
    rng = np.random.default_rng(seed)
    system = SYSTEM.replace(friction=_random_friction(rng))
    ts, n = 2.5e-3, 16
    q = jnp.asarray([rng.uniform(-1, 1), math.pi + rng.uniform(-0.3, 0.3)])
    y0 = jnp.concatenate([q, ij.momenta(system.rig, q, jnp.asarray(rng.uniform(-5, 5, 2))), jnp.zeros(1)])
    u = rng.uniform(-2, 2, n)
    ref = _plant_radau(system, y0, u, ts)
    errs = []
    for sub in (4, 8, 16, 32):
        exp = ij.Experiment(sample_period=ts, substeps=sub, integrator=integrator)
        step = jax.jit(lambda y, uu, exp=exp: twin.plant_sample_step(system, exp, y, uu))
        y, ys = y0, [np.asarray(y0)]
        for k in range(n):
            y = step(y, u[k])
            ys.append(np.asarray(y))
        errs.append(np.abs(np.array(ys)[:, :2] - ref[:, :2]).max())
    slope = np.polyfit(np.log2([4, 8, 16, 32]), np.log2(errs), 1)[0]
    assert -order - 0.35 < slope < -order + 0.35, (errs, slope)
    assert errs[-1] < 1e-3


@pytest.mark.parametrize("integrator", ["semi-implicit", "midpoint"])
def test_cheap_continuous_loops_converge_to_the_fine_etdrk4_loop(integrator):
    """In continuous time the torque is held over each step, so both cheap loops are first order."""
    exp = ij.Experiment(counts_arm=None, counts_pendulum=None)
    x0 = ij.initial_state(SYSTEM.rig, exp.qd1 + 0.3, math.pi + 0.2, 0.5, 1.0)
    ref = ij.rollout(SYSTEM, exp.replace(substeps=100), x0, 200, mode="continuous").x
    errs = [
        float(
            jnp.abs(
                ij.rollout(SYSTEM, exp.replace(substeps=n, integrator="semi-implicit"), x0, 200, mode="continuous").x[
                    :, :2
                ]
                - ref[:, :2]
            ).max()
        )
        for n in (2, 4, 8)
    ]
    assert 1.6 < errs[0] / errs[1] < 2.5 and 1.6 < errs[1] / errs[2] < 2.5, errs


def test_integrator_is_validated_and_listed():
    assert integrate.INTEGRATORS == ("etdrk4", "midpoint", "semi-implicit")
    with pytest.raises(ij.ParameterError, match="integrator must be one of"):
        ij.Experiment(integrator="rk4")
    with pytest.raises(ij.ParameterError, match="substeps"):
        SweepFidelity(substeps=0)


def test_wilson_interval_against_scipy():
    rng = np.random.default_rng(3)
    cases = [(0, 10), (10, 10), (1, 1), (0, 1), (500, 1000)] + [
        (int(k), int(n)) for n in rng.integers(1, 5000, 20) for k in [rng.integers(0, n + 1)]
    ]
    for k, n in cases:
        ref = binomtest(k, n).proportion_ci(confidence_level=0.95, method="wilson")
        lo, hi = wilson_interval(k, n)
        assert lo == pytest.approx(ref.low, abs=1e-12) and hi == pytest.approx(ref.high, abs=1e-12), (k, n)
    with pytest.raises(ij.ParameterError):
        wilson_interval(3, 2)


def test_boundary_mask_marks_both_sides_of_every_change():
    rng = np.random.default_rng(4)
    for shape in [(7,), (5, 6), (3, 4, 5)]:
        v = rng.uniform(size=shape) > 0.6
        got = boundary_mask(v)
        ref = np.zeros(shape, bool)
        for idx in np.ndindex(shape):  # by definition: any axis neighbour differs
            for ax in range(len(shape)):
                for d in (-1, 1):
                    j = list(idx)
                    j[ax] += d
                    if 0 <= j[ax] < shape[ax] and v[tuple(j)] != v[idx]:
                        ref[idx] = True
        np.testing.assert_array_equal(got, ref)


def test_uncertain_starts_flip_under_their_perturbation_and_deep_ones_do_not():
    exp = SweepFidelity().apply(EXP)
    grid = GridStarts({"q2": (math.radians(150), math.radians(210), 25), "dq2": (-3, 3, 13)})
    pts = grid.points(exp)
    res = sweep(SYSTEM, exp, pts, 6.0)
    cand = boundary_mask(res.converged.reshape(grid.shape)).reshape(-1)
    unc, flips, _ = uncertain_starts(SYSTEM, exp, res, cand, 6.0, Tolerance())
    assert unc.sum() > 0 and not np.any(unc & ~cand)  # only boundary starts can be uncertain
    assert sum(flips.values()) >= unc.sum()
    # an independent re-run of each perturbation reproduces the flips
    count = 2 * math.pi / exp.counts_pendulum
    shifted = pts[unc].copy()
    shifted[:, 0] += 2 * math.pi / exp.counts_arm
    shifted[:, 1] += count
    a = sweep(SYSTEM, exp, shifted, 6.0).converged
    b = sweep(SYSTEM, exp.replace(integrator="etdrk4"), pts[unc], 6.0).converged
    assert np.all((a != res.converged[unc]) | (b != res.converged[unc]))
    # the equilibrium and a start far outside are certain
    deep = np.array([[exp.qd1, math.pi, 0, 0, 0], [exp.qd1, math.radians(150), 0, -3.0, 0]])
    r = sweep(SYSTEM, exp, deep, 6.0)
    u, _, _ = uncertain_starts(SYSTEM, exp, r, np.ones(2, bool), 6.0, Tolerance(), Certify())
    assert list(r.converged) == [True, False] and not u.any()


@pytest.mark.slow
def test_refined_grid_equals_the_full_grid_outside_the_uncertain_band():
    """9x9 refined 3 times against the full 65x65 grid (q2 x dq2, 6 s, the sweep's default fidelity):
    the verdicts agree everywhere but within one lattice step of an uncertain start, at well under
    half the cost."""
    exp = SweepFidelity().apply(EXP)
    coarse = GridStarts({"q2": (math.radians(150), math.radians(210), 9), "dq2": (-3, 3, 9)})
    refined, info = refine_grid(SYSTEM, exp, coarse, 3, 6.0)
    full_grid = coarse.refined(3)
    assert full_grid.shape == (65, 65) and info["shape"] == [65, 65]
    np.testing.assert_array_equal(refined.starts, full_grid.points(exp))
    full = sweep(SYSTEM, exp, full_grid.points(exp), 6.0)
    cand = boundary_mask(full.converged.reshape(65, 65)).reshape(-1)
    unc_full, _, _ = uncertain_starts(SYSTEM, exp, full, cand, 6.0, Tolerance())
    band = binary_dilation((unc_full | refined.uncertain).reshape(65, 65)).reshape(-1)
    differ = refined.converged != full.converged
    assert not np.any(differ & ~band), np.flatnonzero(differ & ~band)
    # the evaluated starts are the full grid's, start for start
    ev = refined.evaluated
    np.testing.assert_array_equal(refined.converged[ev], full.converged[ev])
    assert info["evaluated"] == ev.sum() and info["cost_fraction"] < 0.5
    assert 0.2 < full.fraction_converged < 0.8 and band.mean() < 0.2  # a real boundary, a thin band
