"""Domain of attraction: classification, the Lyapunov estimate, scale (chunks, shards, processes)."""

import json
import math
import os
import socket
import subprocess
import sys
import textwrap

import jax
import jax.numpy as jnp
import numpy as np
import pytest
from conftest import REPO

import idapbc_jax as ij
from idapbc_jax import design
from idapbc_jax.certificate import lyapunov_estimate, min_potential_over_arm, starts_in_lyapunov_estimate
from idapbc_jax.doa import DoaReport, GridStarts, RandomStarts, SweepFidelity, Tolerance, classify_start, sweep

SYSTEM = ij.System()
EXP = ij.Experiment()
TS = EXP.sample_period


def _verdict_reference(states, qd1, tol: Tolerance, ts):
    """The sweep's rule applied in numpy to a stored trajectory (states at t = ts, 2ts, ...).

    Returns (converged, settling time, time of the verdict): converged at the first check where the
    state has been inside for a whole window, failed at the first check beyond the divergence
    bound, failed at the end if neither happened.
    """
    q, p = states[:, :2], states[:, 2:4]
    dq = np.asarray(jax.vmap(lambda a, b: ij.velocities(SYSTEM.rig, a, b))(jnp.asarray(q), jnp.asarray(p)))
    e2 = np.remainder(q[:, 1], 2 * np.pi) - np.pi
    e1 = q[:, 0] - qd1
    inside = (np.abs(e1) <= tol.angle) & (np.abs(e2) <= tol.angle)
    inside &= (np.abs(dq[:, 0]) <= tol.velocity) & (np.abs(dq[:, 1]) <= tol.velocity)
    beyond = (np.abs(e2) > tol.fail_angle) | (np.abs(e1) > tol.fail_arm)
    beyond |= (np.abs(dq[:, 0]) > tol.fail_velocity) | (np.abs(dq[:, 1]) > tol.fail_velocity)
    w = int(math.ceil(tol.window / ts - 1e-9))
    last_out = 0
    for k in range(states.shape[0]):
        if beyond[k] or not np.all(np.isfinite(states[k])):
            return False, math.nan, (k + 1) * ts
        if not inside[k]:
            last_out = k + 1
        elif k + 1 - last_out >= w:
            return True, last_out * ts, (k + 1) * ts
    return False, math.nan, states.shape[0] * ts


def test_classification_matches_the_stored_trajectory():
    """Verdicts, settling times and verdict times equal the rule applied to rollout_sampled's trajectory.

    Ideal encoders: the sweep's unrolled ETDRK4 and the rollout's scanned one agree to rounding,
    and rounding differences must not be amplified by an encoder count flipping."""
    exp = EXP.replace(counts_arm=None, counts_pendulum=None)
    starts = np.array(
        [
            [EXP.qd1, math.radians(170), 0.0, 0.0, 0.0],  # recovers
            [EXP.qd1 + 0.3, math.radians(186), 0.5, -1.0, 1e-4],  # recovers
            [EXP.qd1, math.radians(150), 0.0, 0.0, 0.0],  # falls: beyond the bound
            [EXP.qd1, math.radians(180), 0.0, 2.9, 0.0],  # near the edge
            [EXP.qd1 + 1.0, math.radians(180), 4.0, 0.0, 0.0],  # the arm far off: slow
        ]
    )
    n, tol = 1600, Tolerance(angle=math.radians(3), velocity=0.5, window=0.5, fail_arm=1.5)
    res = sweep(SYSTEM, exp, starts, n * TS, tol)
    verdicts = []
    for i, s in enumerate(starts):
        x0 = ij.initial_state(SYSTEM.rig, *s, 0.0)
        roll = ij.rollout_sampled(SYSTEM, exp, x0, n)
        states = np.concatenate([np.asarray(roll.x[1:]), np.asarray(roll.x_final)[None]])
        conv, settle, decided = _verdict_reference(states, EXP.qd1, tol, TS)
        verdicts.append(conv)
        assert res.converged[i] == conv, i
        assert abs(res.decided_at[i] - decided) <= TS + 1e-12, (i, res.decided_at[i], decided)
        if conv:
            assert abs(res.settling_time[i] - settle) <= TS + 1e-12, (i, res.settling_time[i], settle)
        else:
            assert np.isnan(res.settling_time[i])
    assert verdicts[:3] == [True, True, False]
    assert res.decided_at[2] < 1.0 and res.simulated < 1.0  # the fall is decided early, and the chunk stops


def test_early_exit_gives_the_verdicts_of_the_whole_duration():
    """Random starts over the issue's box at the sweep's default fidelity: with early exit (a queue of
    32 starts per device through 4 lanes, so lanes are handed on many times; two chunks, the last
    one padded) the verdicts, settling times and verdict times are those without it, and at most
    60 % of the work was done."""
    exp = SweepFidelity().apply(EXP)
    box = {"q1": (-0.6, 0.6), "q2": (-0.5, 0.5), "dq1": (-2, 2), "dq2": (-4, 4)}
    starts = RandomStarts(box, n=100, seed=7, relative=True).points(exp)
    fast = sweep(SYSTEM, exp, starts, 10.0, chunk_size=64, lanes=4)
    full = sweep(SYSTEM, exp, starts, 10.0, chunk_size=64, early_exit=False)
    assert 0.1 < fast.fraction_converged < 0.9  # both verdicts occur
    for name in ("converged", "finite", "settling_time", "decided_at"):
        np.testing.assert_array_equal(getattr(fast, name), getattr(full, name), err_msg=name)
    # The states at the verdict: XLA vectorises a queue of lanes differently from a full chunk (in
    # some compilations), and the quantised loop amplifies the rounding; most starts agree to 1e-9.
    same = np.all(np.abs(fast.final_error - full.final_error) <= 1e-9, axis=1)
    assert same.mean() >= 0.8, same.mean()
    assert full.simulated == 1.0 and fast.simulated < 0.6, fast.simulated


def test_a_sweep_shorter_than_an_early_exit_block_runs_only_its_own_samples():
    """12 samples, under the 40 of an early-exit block, with a 4-sample window and a 5 rad/s
    velocity bound, so that all three fates occur (converged, failed, undecided at the end): the
    verdicts are classify_start's for those 12 samples, with and without early exit, and the
    queue simulates no more than 12 samples per start (it ran a whole block before)."""
    exp = SweepFidelity().apply(EXP)
    near = {"q1": (-0.02, 0.02), "q2": (-0.02, 0.02), "dq1": (-0.2, 0.2), "dq2": (-0.2, 0.2)}
    wide = {"q1": (-0.08, 0.08), "q2": (-0.08, 0.08), "dq1": (-0.8, 0.8), "dq2": (-8, 8)}
    starts = np.concatenate([RandomStarts(b, n=12, seed=3, relative=True).points(exp) for b in (near, wide)])
    tol = Tolerance(window=4 * TS, fail_velocity=5.0)
    fast = sweep(SYSTEM, exp, starts, 12 * TS, tol, chunk_size=16, lanes=4)
    full = sweep(SYSTEM, exp, starts, 12 * TS, tol, chunk_size=16, early_exit=False)
    ref = jax.jit(jax.vmap(lambda a: classify_start(SYSTEM, exp, a, 12, tol)))(jnp.asarray(starts))
    conv, settle, finite = (np.asarray(a) for a in ref[:3])
    failed = ~conv & (full.decided_at < 12 * TS)
    assert conv.any() and failed.any() and (~conv & ~failed).any(), (conv.sum(), failed.sum())
    for res in (fast, full):
        np.testing.assert_array_equal(res.converged, conv)
        np.testing.assert_array_equal(res.finite, finite)
        np.testing.assert_allclose(res.settling_time, settle, rtol=0, atol=1e-12)
    assert full.simulated == 1.0 and fast.simulated <= 1.0 + 1e-12, fast.simulated


def test_continuous_mode_matches_rollout_continuous():
    s = np.array([EXP.qd1 + 0.2, math.radians(172), 0.0, 0.5, 0.0])
    n_checks = 1600
    exp = EXP.replace(saturate=False)
    tol = Tolerance(angle=0.05, velocity=0.5, window=0.5)
    conv, settle, finite, err = jax.jit(lambda a: classify_start(SYSTEM, exp, a, n_checks, tol, "continuous"))(
        jnp.asarray(s)
    )
    x0 = ij.initial_state(SYSTEM.rig, *s, 0.0)
    roll = ij.rollout_continuous(SYSTEM, exp, x0, n_checks * 5, output_dt=TS / 5, steps_per_output=5)
    states = np.asarray(roll.x[5::5])
    ref_conv, ref_settle, ref_decided = _verdict_reference(states, EXP.qd1, tol, TS)
    assert bool(conv) and ref_conv and bool(finite)
    assert abs(float(settle) - ref_settle) <= TS + 1e-12
    k = int(round(ref_decided / TS)) - 1  # the error is that of the state at the verdict
    np.testing.assert_allclose(float(err[0]), states[k, 0] - EXP.qd1, atol=1e-9)


def test_diverging_rollouts_are_failed_not_errors():
    exp = EXP.replace(saturate=False)
    starts = np.array([[EXP.qd1, math.pi, 1e7, -1e7, 0.0], [EXP.qd1, math.radians(178), 0.0, 0.0, 0.0]])
    res = sweep(SYSTEM, exp, starts, 1.5, Tolerance(window=0.2), mode="continuous")
    assert not res.finite[0] and not res.converged[0] and np.isnan(res.settling_time[0])
    assert res.finite[1] and res.converged[1]


def test_start_generation_and_bad_input():
    g = GridStarts({"q2": (3.0, 3.2, 3), "dq2": (-1.0, 1.0, 2)}, fixed={"q1": 0.0}).points(EXP)
    assert g.shape == (6, 5)
    np.testing.assert_array_equal(g[:, 0], 0.0)
    np.testing.assert_allclose(g[:, 1], [3.0, 3.0, 3.1, 3.1, 3.2, 3.2])
    np.testing.assert_allclose(g[:, 3], [-1, 1, -1, 1, -1, 1])
    np.testing.assert_array_equal(g[:, 4], 0.0)
    r = RandomStarts({"z": (-1e-4, 1e-4)}, n=100, seed=3).points(EXP)
    assert np.all(np.abs(r[:, 4]) <= 1e-4) and np.all(r[:, 1] == math.pi) and np.all(r[:, 0] == EXP.qd1)
    np.testing.assert_array_equal(r, RandomStarts({"z": (-1e-4, 1e-4)}, n=100, seed=3).points(EXP))
    with pytest.raises(ValueError, match="unknown start component 'p1'"):
        GridStarts({"p1": (0, 1, 2)})
    with pytest.raises(ValueError, match="lo <= hi"):
        RandomStarts({"q2": (3.2, 3.0)}, n=10)
    with pytest.raises(ValueError, match="not finite"):
        sweep(SYSTEM, EXP, np.array([[0.0, np.nan, 0, 0, 0]]), 2.0)
    with pytest.raises(ValueError, match="must exceed the window"):
        sweep(SYSTEM, EXP, g, 0.5, Tolerance(window=1.0))
    with pytest.raises(ij.ParameterError, match="Tolerance.angle"):
        Tolerance(angle=-1.0)


def test_same_shapes_do_not_recompile():
    starts = GridStarts({"q2": (3.0, 3.3, 4)}).points(EXP)
    sweep(SYSTEM, EXP, starts, 0.1, Tolerance(window=0.05), chunk_size=2)
    from idapbc_jax.doa import _sweep

    before = _sweep._classify_batch._cache_size()
    res = sweep(SYSTEM, EXP, starts + 0.01, 0.1, Tolerance(angle=0.1, window=0.05), chunk_size=2)
    assert _sweep._classify_batch._cache_size() == before
    assert res.converged.shape == (4,)


# ---------------------------------------------------------------------------
# the Lyapunov estimate


def test_lyapunov_level_against_the_closed_form():
    """For this Vd, min over q1 of Vd is (a4/k1)(1 + cos q2), increasing away from π, so
    c* = (a4/k1)(1 − cos θ*) with θ* the half-width of the Md ≻ 0 strip."""
    est = lyapunov_estimate(SYSTEM, EXP)
    theta = ij.admissible_q2_halfwidth(SYSTEM.rig, SYSTEM.gains)
    a4, k1 = SYSTEM.rig.a4, SYSTEM.gains.k1
    assert est.level == pytest.approx(a4 / k1 * (1 - math.cos(theta)), rel=1e-12)
    assert est.limited_by == "md_boundary"
    np.testing.assert_allclose(est.q2_interval, (math.pi - theta, math.pi + theta), atol=1e-9)
    q2 = jnp.linspace(2.5, 3.8, 7)
    np.testing.assert_allclose(min_potential_over_arm(SYSTEM, EXP, q2), a4 / k1 * (1 + np.cos(q2)), atol=1e-14)
    # with other gains the strip moves and c* with it, still from the parameters
    other = SYSTEM.replace(gains=ij.Gains(k1=0.6, k2=0.6, k3=0.3, kp=0.3, kv=10.0))
    est2 = lyapunov_estimate(other, EXP)
    theta2 = ij.admissible_q2_halfwidth(other.rig, other.gains)
    assert theta2 != pytest.approx(theta)
    assert est2.level == pytest.approx(a4 / 0.6 * (1 - math.cos(theta2)), rel=1e-12)


@pytest.mark.parametrize("seed", range(4))
def test_lyapunov_level_over_random_admissible_gains(seed):
    """k1 ≠ k2 over a decade (tests/test_design.py's draw): the strip's half-width agrees with an
    eigenvalue scan of Md, c* with (a4/k1)(1 − cos θ*), every sampled state of L_V(c*) has Md ≻ 0 and
    Hd_total < c*, and the state at rest just past the strip's end lies barely above c*."""
    from test_design import random_admissible_gains

    gains = random_admissible_gains(np.random.default_rng(200 + seed))
    system = SYSTEM.replace(gains=gains)
    est = lyapunov_estimate(system, EXP)
    assert est.limited_by == "md_boundary"
    th = np.linspace(0.0, np.pi / 2, 8001)
    md = jax.vmap(lambda t: ij.desired_inertia(system.rig, gains, jnp.array([0.0, np.pi + t])))(jnp.asarray(th))
    ok = np.linalg.eigvalsh(np.asarray(md)).min(axis=1) > 0
    theta = th[np.argmin(ok)] if not ok.all() else np.pi / 2
    lo, hi = est.md_interval
    assert abs(hi - np.pi - theta) <= th[1] and abs(np.pi - lo - theta) <= th[1]
    a4, k1 = system.rig.a4, gains.k1
    assert est.level == pytest.approx(a4 / k1 * (1 - math.cos(hi - np.pi)), rel=1e-9)
    box = {"q1": (EXP.qd1 - 3, EXP.qd1 + 3), "q2": (lo, hi), "dq1": (-6, 6), "dq2": (-8, 8), "z": (-3e-4, 3e-4)}
    cand = RandomStarts(box, n=20000, seed=seed).points(EXP)
    inside = starts_in_lyapunov_estimate(system, EXP, est, cand)
    assert 20 < inside.sum() < len(cand)
    x = jax.vmap(lambda v: ij.initial_state(system.rig, *v, 0.0))(jnp.asarray(cand[inside]))
    md_in = jax.vmap(lambda v: ij.desired_inertia(system.rig, gains, v[:2]))(x)
    assert np.all(np.linalg.eigvalsh(np.asarray(md_in)) > 0)
    assert np.all(np.asarray(jax.vmap(lambda v: ij.hd_total(system, EXP, v))(x)) < est.level)
    r4 = float(design.design_constants(system.rig, gains).r4)
    q2 = hi + 1e-5
    q1 = EXP.qd1 - system.rig.a3 / r4 * math.atan(system.rig.a2 * math.sin(q2) / r4)
    hd = float(ij.hd_total(system, EXP, jnp.array([q1, q2, 0.0, 0.0, 0.0, 0.0])))
    assert est.level < hd < est.level * (1 + 1e-3)


def test_lyapunov_level_set_by_an_inner_pass(monkeypatch):
    """Where m(q2) = min over q1 of Vd has a maximum inside the strip, that pass sets c*. No admissible
    gain gives this Vd one (m = (a4/k1)(1 + cos q2) rises to the strip's end), so Vd gets a quartic
    dip, −c (q2 − π)⁴, that puts the pass at |q2 − π| = s = θ*/2: then c* = m(s) in closed form and
    I(c*) = (π − s, π + s)."""
    from idapbc_jax import _lyapunov

    theta = ij.admissible_q2_halfwidth(SYSTEM.rig, SYSTEM.gains)
    a = SYSTEM.rig.a4 / SYSTEM.gains.k1
    s = theta / 2
    c = (a / s**2 - a / 6) / 4  # d/ds [a (1 - cos s) - c s^4] = 0 at s, to fourth order in cos
    plain = _lyapunov.desired_potential

    def dipped(rig, gains, qd1, q):
        return plain(rig, gains, qd1, q) - c * (q[1] - jnp.pi) ** 4

    monkeypatch.setattr(_lyapunov, "desired_potential", dipped)
    # the compiled m(q2) traced the plain potential: a program of its own traces the dipped one
    monkeypatch.setattr(_lyapunov, "_min_potential", jax.jit(_lyapunov.min_potential_over_arm))
    est = lyapunov_estimate(SYSTEM, EXP)
    m = lambda d: a * (1 - np.cos(d)) - c * d**4  # noqa: E731
    grid = np.linspace(0, theta, 200001)
    peak = grid[np.argmax(m(grid))]
    assert est.limited_by == "pass"
    assert est.level == pytest.approx(m(peak), rel=1e-8) and est.level > m(theta)
    np.testing.assert_allclose(est.q2_interval, (np.pi - peak, np.pi + peak), atol=2e-3)


@pytest.mark.parametrize("seed", [None, 7])
def test_certified_reach_against_the_estimate_monte_carlo_and_finite_differences(seed):
    """certified_reach (traceable, differentiable) against the host-side lyapunov_estimate: the same
    c* and θ*; its (q2, q̇2) area against a Monte-Carlo count of starts_in_lyapunov_estimate; the
    gradients of c* against central differences of lyapunov_estimate, those of the area against
    central differences of itself. Table I and a random admissible gain set with k1 ≠ k2."""
    from test_design import random_admissible_gains

    from idapbc_jax.certificate import certified_reach

    gains = SYSTEM.gains if seed is None else random_admissible_gains(np.random.default_rng(seed))
    system = SYSTEM.replace(gains=gains)
    est = lyapunov_estimate(system, EXP)
    f = jax.jit(lambda g: certified_reach(system.replace(gains=g), EXP))
    g0 = jax.tree_util.tree_map(jnp.asarray, gains)
    r = f(g0)
    assert float(r.level) == pytest.approx(est.level, rel=1e-9)
    assert float(r.halfwidth) == pytest.approx(ij.admissible_q2_halfwidth(system.rig, gains), abs=1e-9)
    # Monte Carlo over a box holding the slice: q̇1 = 0, z = ẑ = 0, q1 in the valley of Vd (φ = 0)
    rng = np.random.default_rng(1)
    lo, hi = est.q2_interval
    r4 = float(design.design_constants(system.rig, gains).r4)
    vmax = 8.0
    q2 = rng.uniform(lo, hi, 40000)
    dq2 = rng.uniform(-vmax, vmax, q2.size)
    q1 = EXP.qd1 - system.rig.a3 / r4 * np.arctan(system.rig.a2 * np.sin(q2) / r4)
    starts = np.stack([q1, q2, np.zeros_like(q2), dq2, np.zeros_like(q2)], axis=1)
    inside = starts_in_lyapunov_estimate(system, EXP, est, starts)
    assert not inside[np.abs(dq2) > 0.98 * vmax].any()  # the box holds the slice
    mc = inside.mean() * (hi - lo) * 2 * vmax
    se = math.sqrt(inside.mean() * (1 - inside.mean()) / q2.size) * (hi - lo) * 2 * vmax
    assert abs(float(r.area) - mc) < 4 * se + 1e-3 * mc, (float(r.area), mc, se)
    grad_level = jax.jit(jax.grad(lambda g: certified_reach(system.replace(gains=g), EXP).level))(g0)
    grad_area = jax.jit(jax.grad(lambda g: certified_reach(system.replace(gains=g), EXP).area))(g0)
    for k in ("k1", "k2", "k3"):
        v = float(getattr(gains, k))
        h = 1e-6 * v
        levels = [lyapunov_estimate(system.replace(gains=gains.replace(**{k: v + e})), EXP).level for e in (h, -h)]
        areas = [float(f(g0.replace(**{k: jnp.asarray(v + e)})).area) for e in (h, -h)]
        assert float(getattr(grad_level, k)) == pytest.approx((levels[0] - levels[1]) / (2 * h), rel=1e-5), k
        assert float(getattr(grad_area, k)) == pytest.approx((areas[0] - areas[1]) / (2 * h), rel=1e-5), k
        assert abs(float(getattr(grad_level, k))) > 1e-3  # every one of them moves the certificate
    for k in ("kp", "kv"):  # c* and the slice do not depend on them
        assert abs(float(getattr(grad_level, k))) < 1e-12


def test_lyapunov_set_is_bounded_inside_md_and_maximal():
    est = lyapunov_estimate(SYSTEM, EXP)
    lo, hi = est.md_interval
    box = {"q1": (EXP.qd1 - 3, EXP.qd1 + 3), "q2": (2.4, 3.9), "dq1": (-6, 6), "dq2": (-8, 8), "z": (-3e-4, 3e-4)}
    cand = RandomStarts(box, n=40000, seed=5).points(EXP)
    inside = starts_in_lyapunov_estimate(SYSTEM, EXP, est, cand)
    assert 100 < inside.sum() < len(cand)
    assert np.all((cand[inside, 1] > lo) & (cand[inside, 1] < hi))
    x = jax.vmap(lambda s: ij.initial_state(SYSTEM.rig, *s, 0.0))(jnp.asarray(cand[inside]))
    md = jax.vmap(lambda v: ij.desired_inertia(SYSTEM.rig, SYSTEM.gains, v[:2]))(x)
    assert np.all(np.linalg.eigvalsh(np.asarray(md)) > 0)
    # any larger level reaches past the strip: at rest with φ = 0 just outside it, Hd_total < c*(1 + 1e-3)
    q2 = hi + 1e-4
    r4 = float(design.design_constants(SYSTEM.rig, SYSTEM.gains).r4)
    q1 = EXP.qd1 - SYSTEM.rig.a3 / r4 * math.atan(SYSTEM.rig.a2 * math.sin(q2) / r4)
    hd = ij.hd_total(SYSTEM, EXP, jnp.array([q1, q2, 0.0, 0.0, 0.0, 0.0]))
    assert est.level < float(hd) < est.level * (1 + 1e-3)


def test_every_start_inside_the_lyapunov_estimate_converges_in_continuous_time():
    """Random starts in L_V(c*), half of them near its boundary (Hd_total > 0.8 c*): continuous
    time, exact compensation, no saturation, 15 s: all converge (to 1° and 0.1 rad/s; the slowest
    near the boundary take ~9 s)."""
    exp = EXP.replace(saturate=False)
    est = lyapunov_estimate(SYSTEM, exp)
    box = {
        "q1": (exp.qd1 - 1.5, exp.qd1 + 1.5),
        "q2": est.q2_interval,
        "dq1": (-3, 3),
        "dq2": (-4, 4),
        "z": (-2.7e-4, 2.7e-4),
    }
    cand = RandomStarts(box, n=30000, seed=11).points(exp)
    inside = starts_in_lyapunov_estimate(SYSTEM, exp, est, cand)
    x = jax.vmap(lambda s: ij.initial_state(SYSTEM.rig, *s, 0.0))(jnp.asarray(cand))
    hd = np.asarray(jax.vmap(lambda v: ij.hd_total(SYSTEM, exp, v))(x))
    near = cand[inside & (hd > 0.8 * est.level)][:16]
    deep = cand[inside & (hd <= 0.8 * est.level)][:16]
    assert len(near) == 16 and len(deep) == 16
    starts = np.concatenate([near, deep])
    res = sweep(
        SYSTEM, exp, starts, 15.0, Tolerance(angle=math.radians(1), velocity=0.1, window=1.0), mode="continuous"
    )
    assert res.finite.all()
    assert res.converged.all(), starts[~res.converged]


# ---------------------------------------------------------------------------
# scale: shards, processes, memory, float32

_SCRIPT = textwrap.dedent(
    """
    import json, sys
    import jax
    jax.config.update("jax_enable_x64", True)
    import numpy as np
    import idapbc_jax as ij
    from idapbc_jax.doa import GridStarts, Tolerance, sweep
    args = json.loads(sys.argv[1])
    if args.get("coordinator"):
        jax.distributed.initialize(args["coordinator"], args["nproc"], args["pid"])
    exp = ij.Experiment()
    starts = GridStarts({"q2": (2.7, 3.5, 5), "dq2": (-1.5, 1.5, 3)}).points(exp)
    res = sweep(ij.System(), exp, starts, 1.5, Tolerance(angle=0.15, velocity=1.5, window=0.2), chunk_size=4)
    if jax.process_index() == 0:
        np.savez(args["out"], converged=res.converged, settling_time=res.settling_time, final_error=res.final_error,
                 devices=jax.device_count(), processes=jax.process_count())
    """
)


def _reference_small_sweep():
    """15 starts, a mix: some converge (with settling times up to about 1 s), others fail."""
    starts = GridStarts({"q2": (2.7, 3.5, 5), "dq2": (-1.5, 1.5, 3)}).points(EXP)
    ref = sweep(SYSTEM, EXP, starts, 1.5, Tolerance(angle=0.15, velocity=1.5, window=0.2), chunk_size=4)
    assert 3 <= ref.converged.sum() <= 12 and np.nanmax(ref.settling_time) > 0.3  # the comparison can fail
    return ref


def _run_script(args, env_extra=None):
    env = {k: v for k, v in os.environ.items() if k != "XLA_FLAGS"}
    env["JAX_PLATFORMS"] = "cpu"  # host devices, also where a GPU build of jax is installed
    env.update(env_extra or {})
    return subprocess.Popen(
        [sys.executable, "-c", _SCRIPT, json.dumps(args)],
        cwd=REPO,
        env=env,
        stdout=subprocess.PIPE,
        stderr=subprocess.PIPE,
        text=True,
    )


def _check_same(got, ref):
    np.testing.assert_array_equal(got["converged"], ref.converged)
    np.testing.assert_allclose(got["settling_time"], ref.settling_time, atol=TS + 1e-12, equal_nan=True)
    np.testing.assert_allclose(got["final_error"], ref.final_error, atol=1e-9)


def test_sweep_sharded_over_four_host_devices(tmp_path):
    out = tmp_path / "sharded.npz"
    proc = _run_script({"out": str(out)}, {"XLA_FLAGS": "--xla_force_host_platform_device_count=4"})
    _, err = proc.communicate(timeout=300)
    assert proc.returncode == 0, err[-2000:]
    got = np.load(out)
    assert int(got["devices"]) == 4
    _check_same(got, _reference_small_sweep())


def test_two_processes_give_the_result_of_one(tmp_path):
    """The coordinator's port is held for the whole run: the test keeps a bound (not listening)
    SO_REUSEPORT socket on it, which the coordinator's gRPC server (also SO_REUSEPORT) can share but
    no other program can take between the choice of the port and the coordinator's start."""
    out = tmp_path / "dist.npz"
    with socket.socket() as hold:
        hold.setsockopt(socket.SOL_SOCKET, socket.SO_REUSEPORT, 1)
        hold.bind(("127.0.0.1", 0))
        port = hold.getsockname()[1]
        procs = [
            _run_script({"out": str(out), "coordinator": f"127.0.0.1:{port}", "nproc": 2, "pid": pid}) for pid in (0, 1)
        ]
        for p in procs:
            _, err = p.communicate(timeout=300)
            assert p.returncode == 0, err[-2000:]
    got = np.load(out)
    assert int(got["processes"]) == 2 and int(got["devices"]) == 2
    _check_same(got, _reference_small_sweep())


def test_a_million_starts_run_in_bounded_memory():
    """10⁶ starts stay under 4 GB of resident memory. Two samples of one plant step each, so
    that it is quick: memory does not grow with the duration or the sub-steps, since the scan
    keeps only a trajectory-free carry per start."""
    code = textwrap.dedent(
        """
        import jax
        jax.config.update("jax_enable_x64", True)
        import idapbc_jax as ij
        from idapbc_jax.doa import RandomStarts, Tolerance, sweep
        exp = ij.Experiment(substeps=1)
        starts = RandomStarts({"q2": (2.8, 3.5), "dq2": (-1, 1)}, n=1_000_000).points(exp)
        res = sweep(ij.System(), exp, starts, 2 * exp.sample_period, Tolerance(window=exp.sample_period))
        assert res.converged.shape == (1_000_000,) and res.finite.all()
        # this process's own peak (VmHWM, kB): ru_maxrss keeps the forking pytest worker's across exec
        print(next(line.split()[1] for line in open("/proc/self/status") if line.startswith("VmHWM:")))
        """
    )
    env = {k: v for k, v in os.environ.items() if k != "XLA_FLAGS"}
    env["JAX_PLATFORMS"] = "cpu"  # host devices, also where a GPU build of jax is installed
    proc = subprocess.run([sys.executable, "-c", code], cwd=REPO, env=env, capture_output=True, text=True, timeout=600)
    assert proc.returncode == 0, proc.stderr[-2000:]
    rss_gb = int(proc.stdout.strip().splitlines()[-1]) / 1024**2  # kB
    assert rss_gb < 4.0, rss_gb


def test_float32_classification_agrees_with_float64():
    starts = RandomStarts({"q2": (2.7, 3.6), "dq2": (-3, 3)}, n=96, seed=2).points(EXP)
    tol = Tolerance(window=0.5)
    r64 = sweep(SYSTEM, EXP, starts, 4.0, tol)
    r32 = sweep(SYSTEM, EXP, starts, 4.0, tol, dtype=jnp.float32)
    assert r32.final_error.dtype == np.float64  # stored as float64, computed in float32
    agree = np.mean(r32.converged == r64.converged)
    assert agree >= 0.9, agree
    both = r32.converged & r64.converged
    assert np.median(np.abs(r32.settling_time[both] - r64.settling_time[both])) <= 0.2


# ---------------------------------------------------------------------------
# the command line


def test_cli_doa_writes_result_summary_and_plots(tmp_path, capsys):
    from idapbc_jax.cli import main

    out = tmp_path / "doa"
    rc = main(
        [
            "doa",
            "--grid",
            "q2=165deg:195deg:3",
            "dq2=-1:1:2",
            "--duration",
            "2.5",
            "--window",
            "0.5",
            "--angle-tol",
            "5deg",
            "--out",
            str(out),
        ]
    )
    cap = capsys.readouterr()
    assert rc == 0, cap.err
    res = np.load(out / "result.npz")
    assert res["starts"].shape == (6, 5) and list(res["names"]) == ["q1", "q2", "dq1", "dq2", "z"]
    np.testing.assert_allclose(np.degrees(res["starts"][::2, 1]), [165, 180, 195])
    summary = json.loads((out / "summary.json").read_text())
    est = lyapunov_estimate(SYSTEM, EXP)
    assert summary["lyapunov_level"] == pytest.approx(est.level, rel=1e-12)
    # the verdicts are those of the library's sweep at the measured default fidelity, not echoes
    ref = sweep(SYSTEM, SweepFidelity().apply(EXP), res["starts"], 2.5, Tolerance(angle=math.radians(5), window=0.5))
    np.testing.assert_array_equal(res["converged"], ref.converged)
    assert 0 < ref.converged.sum() < 6  # a mixed set: the comparison can fail either way
    assert summary["fraction_converged"] == pytest.approx(ref.converged.mean())
    lo, hi = summary["fraction_converged_ci95"]
    assert lo <= summary["fraction_converged"] <= hi and hi - lo > 0.2  # six starts: a wide interval
    assert summary["settings"]["integrator"] == "midpoint" and summary["settings"]["substeps"] == 3
    assert summary["settings"]["certify"] is not None
    assert summary["uncertain"] == int(res["uncertain"].sum()) and res["evaluated"].all()
    assert summary["starts_in_lyapunov_estimate"] == int(res["in_lyapunov"].sum()) > 0
    assert summary["starts_per_second"] > 0
    np.testing.assert_allclose(summary["admissible_q2_interval_rad"], est.md_interval)
    assert (out / "doa_q2_dq2.png").stat().st_size > 20_000
    assert "converged" in cap.out and "Lyapunov level" in cap.out and "starts (100 %)" in cap.err
    # the files are a DoaReport's own: it reads them back, arrays and summary alike
    report = DoaReport.load(out)
    assert report.to_json() == summary and report.provenance is not None and report.result is not None
    np.testing.assert_array_equal(report.result.converged, res["converged"])
    assert (report.result.uncertain is None) == (summary["uncertain"] is None)


def test_cli_doa_random_samples_continuous_float32(tmp_path, capsys):
    from idapbc_jax.cli import main

    out = tmp_path / "r"
    rc = main(
        [
            "doa",
            "--samples",
            "6",
            "--box",
            "q2=170deg:190deg",
            "dq1=-0.5:0.5",
            "--fixed",
            "q1=-80deg",
            "--mode",
            "continuous",
            "--no-saturation",
            "--float32",
            "--duration",
            "1.5",
            "--window",
            "0.5",
            "--out",
            str(out),
        ]
    )
    assert rc == 0, capsys.readouterr().err
    res = np.load(out / "result.npz")
    np.testing.assert_allclose(res["starts"][:, 0], math.radians(-80))
    summary = json.loads((out / "summary.json").read_text())
    assert summary["settings"]["dtype"] == "float32" and summary["settings"]["mode"] == "continuous"
    assert summary["settings"]["saturate"] is False
    assert summary["settings"]["certify"] is None and summary["uncertain"] is None  # random starts: off by default
    # the measured sweep default is the sampled twin's; continuous time keeps ETDRK4 x 25
    assert (summary["settings"]["integrator"], summary["settings"]["substeps"]) == ("etdrk4", 25)
    assert (out / "doa_q2_dq1.png").exists()


def test_cli_doa_refined_grid(tmp_path, capsys):
    """--refine 2 on 9 points of q2 at rest: the result is on the 33-point lattice, with fewer starts run."""
    from idapbc_jax.cli import main

    out = tmp_path / "ref"
    args = ["doa", "--grid", "q2=140deg:220deg:9", "--duration", "3", "--window", "0.5"]
    rc = main([*args, "--refine", "2", "--integrator", "etdrk4", "--substeps", "3", "--out", str(out)])
    cap = capsys.readouterr()
    assert rc == 0, cap.err
    res = np.load(out / "result.npz")
    assert res["starts"].shape == (33, 5)
    summary = json.loads((out / "summary.json").read_text())
    r = summary["refinement"]
    assert r["shape"] == [33] and r["evaluated"] == int(res["evaluated"].sum()) < 33
    assert summary["settings"]["integrator"] == "etdrk4" and summary["settings"]["substeps"] == 3
    assert "refined to 33" in cap.out
    conv = res["converged"]
    assert conv[16] and not conv[0] and not conv[-1]  # upright at rest recovers, 40 deg off does not
    # a refinement of random starts is refused before any work
    rc = main(["doa", "--samples", "4", "--box", "q2=3:3.2", "--refine", "1", "--out", str(tmp_path / "x")])
    assert rc == 2 and "--refine refines a --grid" in capsys.readouterr().err


@pytest.mark.parametrize(
    "argv, message",
    [
        (["--grid", "q9=1:2:3"], "unknown start component 'q9'"),
        (["--grid", "q2=170:190"], "needs 3 values"),
        (["--grid", "q2=190:170:3"], "LO <= HI"),
        (["--samples", "10"], "--samples needs a --box"),
        (["--grid", "q2=170deg:190deg:3", "--fixed", "q2=180deg"], "both varied and --fixed"),
        (["--duration", "0.5"], "must exceed --window"),
        (["--coordinator", "localhost:1234"], "go together"),
        (["--grid", "q2=3:3.2:300", "dq2=-1:1:300", "--refine", "6"], "refinement levels make a lattice"),
        (["--grid", "q2=3:3.2:3", "--noise-arm", "1e-4"], "sweeps are noise-free"),
        (["--grid", "q2=3:3.2:3", "--jitter", "0.1"], "sample at the nominal period"),
    ],
)
def test_cli_doa_bad_input_is_one_line(tmp_path, capsys, argv, message):
    from idapbc_jax.cli import main

    rc = main(["doa", *argv, "--out", str(tmp_path / "x")])
    err = capsys.readouterr().err
    assert rc == 2
    assert message in err and len(err.strip().splitlines()) == 1 and "Traceback" not in err


def test_importing_the_library_leaves_matplotlib_alone():
    """Notebooks keep their inline backend: no pyplot, no backend switch on import."""
    code = "import sys, idapbc_jax; assert 'matplotlib.pyplot' not in sys.modules, 'pyplot imported'"
    proc = subprocess.run([sys.executable, "-c", code], cwd=REPO, capture_output=True, text=True, timeout=120)
    assert proc.returncode == 0, proc.stderr[-1000:]


def test_cli_angles_are_radians_and_a_bare_degree_value_is_warned_of(tmp_path, capsys):
    from idapbc_jax.cli import main

    rc = main(["doa", "--grid", "q2=170:190:2", "--duration", "1.5", "--window", "0.5", "--out", str(tmp_path)])
    err = capsys.readouterr().err
    assert rc == 0
    assert "looks like degrees" in err and "170deg" in err
    res = np.load(tmp_path / "result.npz")
    np.testing.assert_allclose(res["starts"][:, 1], [170.0, 190.0])  # read as rad, as the warning says
    meta = json.loads(str(res["metadata"]))
    assert meta["units"]["starts"].startswith("q1, q2 [rad]") and meta["config"]["experiment"]["qd1"] == EXP.qd1


def test_cli_doa_one_and_three_varied_components_make_their_figures(tmp_path, capsys):
    from idapbc_jax.cli import main

    common = ["--duration", "1.5", "--window", "0.3"]
    assert main(["doa", "--grid", "q2=170deg:190deg:5", *common, "--out", str(tmp_path / "one")]) == 0
    assert (tmp_path / "one" / "doa_q2.png").stat().st_size > 10_000
    grid = ["q1=-100deg:-80deg:3", "q2=175deg:185deg:3", "dq2=-0.5:0.5:2"]
    assert main(["doa", "--grid", *grid, *common, "--out", str(tmp_path / "three")]) == 0
    capsys.readouterr()
    for pair in ("q1_q2", "q1_dq2", "q2_dq2"):
        assert (tmp_path / "three" / f"doa_{pair}.png").stat().st_size > 10_000
    res = np.load(tmp_path / "three" / "result.npz")
    assert res["starts"].shape == (18, 5)
    np.testing.assert_allclose(np.degrees(np.unique(res["starts"][:, 0])), [-100, -90, -80])
    # the two starts at qd1, upright, with a rate of 0.5 rad/s converge
    mid = np.nonzero(np.all(np.isclose(res["starts"][:, :2], [EXP.qd1, math.pi]), axis=1))[0]
    assert mid.size == 2 and res["converged"][mid].all()
