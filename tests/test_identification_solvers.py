"""The fast tier of identification: each solver on small problems with known minima, the stage
plan, and the uncertainty on linear problems with closed-form covariances. Seconds in all."""

from __future__ import annotations

import math
from collections.abc import Callable
from dataclasses import dataclass

import jax
import jax.numpy as jnp
import numpy as np
import pytest

import identification as idn
from idapbc_jax import ParameterError


# --- small problems with known minima (args carry the data, as the fit's do) -------------------
@jax.jit
def rosenbrock(y, args):
    """Residuals of Rosenbrock's function (a·(y1 − y0²), 1 − y0): minimum 0 at (1, 1)."""
    return jnp.stack([args["a"] * (y[1] - y[0] ** 2), 1.0 - y[0]])


@jax.jit
def rosenbrock_jacobian(y, args):
    return jax.jacfwd(rosenbrock)(y, args)


@jax.jit
def decay(y, args):
    """Residuals of an exponential decay c·exp(−k t) against data: minimum at the data's (c, k)."""
    return y[0] * jnp.exp(-y[1] * args["t"]) - args["data"]


@jax.jit
def decay_jacobian(y, args):
    return jax.jacfwd(decay)(y, args)


ARGS = {"a": jnp.asarray(10.0)}


def test_levenberg_marquardt_finds_rosenbrocks_minimum_and_says_it_converged():
    lm = idn.LevenbergMarquardt(rosenbrock, rosenbrock_jacobian, rtol=1e-14)
    sol = idn.iterate(lm, jnp.asarray([-1.2, 1.0]), ARGS, 200)
    np.testing.assert_allclose(np.asarray(sol.value), [1.0, 1.0], atol=1e-6)
    assert sol.result.converged and sol.result in (idn.RESULTS.predicted, idn.RESULTS.rtol, idn.RESULTS.no_decrease)
    assert sol.loss < 1e-12 and 0 < sol.steps < 200 and len(sol.history) == sol.steps
    assert all(b <= a for a, b in zip(sol.history, sol.history[1:]))  # a step is taken only when it lowers the loss


def test_levenberg_marquardt_recovers_a_decay_from_exact_data():
    t = jnp.linspace(0.0, 3.0, 40)
    args = {"t": t, "data": 2.5 * jnp.exp(-1.7 * t)}
    sol = idn.iterate(idn.LevenbergMarquardt(decay, decay_jacobian), jnp.asarray([1.0, 0.5]), args, 100)
    np.testing.assert_allclose(np.asarray(sol.value), [2.5, 1.7], rtol=1e-6)
    assert sol.result.converged


def test_a_step_cap_is_reported_as_not_converged():
    lm = idn.LevenbergMarquardt(rosenbrock, rosenbrock_jacobian, rtol=1e-14)
    sol = idn.iterate(lm, jnp.asarray([-1.2, 1.0]), ARGS, 2)
    assert sol.result is idn.RESULTS.max_steps and not sol.result.converged and sol.steps == 2


def test_a_capped_stage_says_how_far_its_loss_fell_and_whether_a_higher_cap_would_help():
    """The cap warning reports the loss's fall over the last 10 steps of the stage's history; below
    1 % (a crawl, as the desktop rig's fit measured) it says a higher cap is unlikely to help."""
    from identification._fit import STALL_FALL, STALL_STEPS, _cap_warning

    flag = "--max-iter (FitSettings.max_iter, gn_iter)"
    rng = np.random.default_rng(0)
    for rate, crawls in ((0.9999, True), (0.97, False)):  # the excess over a floor of 2 shrinks by rate per step
        history = list(2.0 + 3.0 * rate ** np.arange(40) + 1e-9 * rng.random(40))
        fall = (history[-1 - STALL_STEPS] - history[-1]) / history[-1 - STALL_STEPS]
        assert (fall < STALL_FALL) == crawls, fall
        w = _cap_warning("multiple-shooting stage", "max_iter+gauss-newton(40)", history, flag)
        assert w.startswith("the multiple-shooting stage stopped on its iteration cap (max_iter+gauss-newton(40))")
        assert f"fell {100 * fall:.2g} % over its last {STALL_STEPS} steps" in w
        assert ("unlikely to change it much" in w) == crawls and w.endswith(f"raise {flag}") != crawls
    short = _cap_warning("output-error stage", "1 Levenberg-Marquardt steps", [5.0], "--oe-iter")
    assert short.endswith("before converging; raise --oe-iter")  # one loss: no fall to report
    two = _cap_warning("output-error stage", "1 Levenberg-Marquardt steps", [5.0, 4.0], "--oe-iter")
    assert "fell 20 % over its last 1 steps" in two and two.endswith("raise --oe-iter")


def test_a_start_where_the_residuals_are_not_finite_is_reported_as_such():
    args = {"t": jnp.linspace(0.0, 1.0, 5), "data": jnp.full(5, jnp.nan)}
    sol = idn.iterate(idn.LevenbergMarquardt(decay, decay_jacobian), jnp.asarray([1.0, 1.0]), args, 10)
    assert sol.result is idn.RESULTS.nonfinite and not sol.result.converged


@jax.jit
def rosenbrock_loss(y, args):
    return jnp.mean(rosenbrock(y, args) ** 2)


@pytest.mark.parametrize("kind", ["LBFGS", "JacobianLBFGS"])
def test_lbfgs_finds_rosenbrocks_minimum(kind):
    if kind == "LBFGS":
        solver = idn.LBFGS(rosenbrock_loss, rosenbrock, rosenbrock_jacobian, rtol=1e-16, gtol=1e-10)
    else:
        solver = idn.JacobianLBFGS(rosenbrock, rosenbrock_jacobian, rtol=1e-16, gtol=1e-10)
    sol = idn.iterate(solver, jnp.asarray([-1.2, 1.0]), ARGS, 300)
    np.testing.assert_allclose(np.asarray(sol.value), [1.0, 1.0], atol=1e-4)
    assert sol.result in (idn.RESULTS.gtol, idn.RESULTS.rtol, idn.RESULTS.no_decrease) and sol.steps < 300


def test_lbfgs_stops_on_rtol_after_patience_calm_steps():
    solver = idn.LBFGS(rosenbrock_loss, rosenbrock, rosenbrock_jacobian, rtol=1e-2, gtol=0.0, patience=3)
    sol = idn.iterate(solver, jnp.asarray([1.0, 1.0 + 1e-9]), ARGS, 50)  # at the minimum: every step is calm
    assert sol.result is idn.RESULTS.rtol and 3 <= sol.steps < 50


def test_jacobian_lbfgs_stops_on_rtol_after_patience_calm_steps():
    t = jnp.linspace(0.0, 3.0, 31)
    args = {"t": t, "data": 2.0 * jnp.exp(-0.7 * t) + 0.05 * jnp.sin(7.0 * t)}  # a minimum above 0
    solver = idn.JacobianLBFGS(decay, decay_jacobian, rtol=1e-2, gtol=0.0, patience=3)
    sol = idn.iterate(solver, jnp.asarray([2.0, 0.7]), args, 50)  # near the minimum: the steps are calm
    assert sol.result is idn.RESULTS.rtol and 3 <= sol.steps < 50


def test_jacobian_lbfgs_steps_satisfy_the_strong_wolfe_conditions_and_reach_scipys_minimum():
    """Every accepted step of JacobianLBFGS on the decay fit lowers the loss by the sufficient-decrease
    condition and flattens the slope by the curvature condition, and the end is the minimum
    scipy's own L-BFGS-B finds on the same loss."""
    import scipy.optimize

    t = jnp.linspace(0.0, 3.0, 31)
    args = {"t": t, "data": 2.0 * jnp.exp(-0.7 * t) + 0.05 * jnp.sin(7.0 * t)}
    solver = idn.JacobianLBFGS(decay, decay_jacobian, rtol=1e-15, gtol=1e-12)
    y, state = jnp.asarray([0.5, 3.0]), solver.init(jnp.asarray([0.5, 3.0]), args)
    for _ in range(60):
        if solver.terminate(y, args, state)[0]:
            break
        y_new, new = solver.step(y, args, state)
        s = np.asarray(y_new - y)
        g0, g1 = np.asarray(state.grad), np.asarray(new.grad)
        assert new.value <= state.value + solver.c1 * (g0 @ s)
        assert abs(g1 @ s) <= solver.c2 * abs(g0 @ s) + 1e-15
        y, state = y_new, new

    def loss(v):
        return float(np.mean(np.asarray(decay(jnp.asarray(v), args)) ** 2))

    ref = scipy.optimize.minimize(loss, [0.5, 3.0], method="L-BFGS-B", options={"ftol": 1e-15, "gtol": 1e-12})
    np.testing.assert_allclose(np.asarray(y), ref.x, rtol=1e-5)
    assert state.value <= ref.fun * (1 + 1e-9)


def _only_at(start, f):
    """``f``, NaN everywhere but at ``start``."""

    @jax.jit
    def g(y, a):
        return jnp.where(jnp.all(y == jnp.asarray(start)), f(y, a), jnp.nan)

    return g


@pytest.mark.parametrize("broken", ["residuals", "jacobian"])
def test_jacobian_lbfgs_that_cannot_lower_the_loss_says_so(broken):
    """A direction along which every trial is worse (residuals NaN off the start), or where no
    trial has a finite gradient (residuals finite, the Jacobian NaN off the start): no trial is
    taken, and the run ends with ``no_decrease`` at the start rather than carrying a NaN on."""
    args = {"t": jnp.linspace(0.0, 1.0, 5), "data": jnp.ones(5)}
    start = [1.0, 0.5]
    if broken == "residuals":
        solver = idn.JacobianLBFGS(_only_at(start, decay), decay_jacobian)
    else:
        solver = idn.JacobianLBFGS(decay, _only_at(start, decay_jacobian))
    sol = idn.iterate(solver, jnp.asarray(start), args, 10)
    assert sol.result is idn.RESULTS.no_decrease and sol.steps == 1
    np.testing.assert_array_equal(np.asarray(sol.value), start)


def test_solvers_compile_once_for_the_same_shapes(caplog):
    """A second run of a solver on other data of the same shapes compiles nothing."""
    import logging
    import re

    solvers = (idn.LevenbergMarquardt(decay, decay_jacobian), idn.JacobianLBFGS(decay, decay_jacobian))
    t = jnp.linspace(0.0, 2.0, 17)
    for solver in solvers:
        idn.iterate(solver, jnp.asarray([1.0, 0.5]), {"t": t, "data": 2.0 * jnp.exp(-1.0 * t)}, 20)
    with jax.log_compiles(True), caplog.at_level(logging.WARNING):
        for solver in solvers:
            idn.iterate(solver, jnp.asarray([1.5, 0.2]), {"t": t + 1.0, "data": 3.0 * jnp.exp(-0.3 * t)}, 20)
    pattern = (
        r"Compiling jit\((?:_normal|_damped|_accept|_gradient|mean_square|_direction|_remember|decay|decay_jacobian)\)"
    )
    compiled = [r.getMessage() for r in caplog.records if re.match(pattern, r.getMessage())]
    assert compiled == []


# --- several starts raced: successive halving ---------------------------------------------------
@jax.jit
def double_well(y, args):
    """Residuals (y² − 4, w (y − c)): two local minima near y = ±2; with c = −3 the one near −2
    is the lower (Σr² ≈ w² against ≈ 25 w²)."""
    return jnp.stack([y[0] ** 2 - 4.0, args["w"] * (y[0] - args["c"])]) * args["s"]


@jax.jit
def double_well_jacobian(y, args):
    return jax.jacfwd(double_well)(y, args)


@pytest.mark.parametrize("threads", [1, 2])
def test_a_race_of_starts_keeps_the_lowest_minimum_and_stops_the_others_early(monkeypatch, threads):
    """Alone, or each rung's starts side by side on two threads: the same race, to the bit."""
    monkeypatch.setattr("identification._programs.THREADS", threads)
    lm = idn.LevenbergMarquardt(
        double_well, double_well_jacobian, rtol=1e-14, predicted_fraction=0.0, mu0=30.0
    )  # slow: the race acts
    args = {"w": jnp.asarray(0.3), "c": jnp.asarray(-3.0), "s": jnp.asarray(1.0)}
    y0s = [3.0, 1.2, -0.8, -3.5, 2.5]
    alone = [idn.iterate(lm, jnp.asarray([y]), args, 200) for y in y0s]
    raced = idn.race(lm, [(jnp.asarray([y]), args) for y in y0s], 200, rung=2)
    assert len(raced) == len(y0s)
    finished = [s for s in raced if s.result is not idn.RESULTS.raced]
    stopped = [s for s in raced if s.result is idn.RESULTS.raced]
    assert len(finished) >= 1 and len(stopped) >= 2 and not any(s.result.converged for s in stopped)
    best = min(finished, key=lambda s: s.loss)
    assert best.loss == pytest.approx(min(s.loss for s in alone), rel=1e-9)
    assert float(best.value[0]) < 0  # the lower of the two wells
    assert sum(s.steps for s in raced) < sum(s.steps for s in alone)
    # the winner ran as it would have alone: the same steps, the same end
    k = raced.index(best)
    assert best.steps == alone[k].steps and best.result is alone[k].result
    np.testing.assert_allclose(np.asarray(best.value), np.asarray(alone[k].value), rtol=1e-12)
    for s, a in zip(raced, alone, strict=True):  # every start's steps are those it makes alone
        assert s.history == a.history[: len(s.history)]


def test_a_race_of_one_is_iterate_and_a_diverged_start_never_wins():
    lm = idn.LevenbergMarquardt(double_well, double_well_jacobian, rtol=1e-14, predicted_fraction=0.0, mu0=30.0)
    args = {"w": jnp.asarray(0.3), "c": jnp.asarray(-3.0), "s": jnp.asarray(1.0)}
    (one,) = idn.race(lm, [(jnp.asarray([2.5]), args)], 50)
    ref = idn.iterate(lm, jnp.asarray([2.5]), args, 50)
    assert one.steps == ref.steps and one.result is ref.result and one.loss == ref.loss
    bad = {**args, "s": jnp.asarray(jnp.nan)}
    sols = idn.race(lm, [(jnp.asarray([2.5]), bad), (jnp.asarray([2.5]), args)], 50, rung=1)
    assert sols[0].result is idn.RESULTS.nonfinite and sols[1].result is ref.result and sols[1].steps == ref.steps


# --- the window-state profile on a real (small) problem -----------------------------------------
def _joint_log(seed=0, n=401, dt=1e-3):
    rng = np.random.default_rng(seed)
    t = np.arange(n) * dt
    u = 0.9 * np.sin(2 * np.pi * 2 * t) + 0.3 * np.sin(2 * np.pi * 7 * t + rng.uniform(0, 6))
    model = idn.JointModel(sigma0=3000.0, fc=0.4, fv=0.1, inertia=0.02)
    x = model.initial_state(jnp.zeros(1), jnp.zeros(1), jnp.asarray(0.0))
    qs = [0.0]
    step = jax.jit(lambda x, u: model.sample_step(x, u, dt, 4))
    for k in range(n - 1):
        x = step(x, u[k])
        qs.append(float(x[0]))
    return idn.Log.from_arrays(t, np.asarray(qs), u), model


def test_the_window_state_profile_brings_the_states_to_the_data_at_the_true_parameters():
    log, model = _joint_log()
    settings = idn.FitSettings(window=0.1)
    prob = idn.WindowedLog(log, model, ("fc",), model.parameters(), settings, idn.noise_of(log, 1e-6))
    theta = prob.theta0()
    before = float(idn._problem.loss(theta, prob.args))
    after_theta = idn._problem.profile_states(theta, prob.args, steps=8)
    after = float(idn._problem.loss(after_theta, prob.args))
    assert after < 0.05 * before, (before, after)  # measured 0.018
    np.testing.assert_array_equal(np.asarray(after_theta[:1]), np.asarray(theta[:1]))  # the parameters held
    # the solver object makes the same steps one at a time
    sol = idn.iterate(idn.WindowStates(steps=8), theta, prob.args, 100)
    assert sol.result is idn.RESULTS.steps and sol.steps == 8
    np.testing.assert_allclose(np.asarray(sol.value), np.asarray(after_theta), rtol=1e-9, atol=1e-12)


def test_the_free_run_problem_is_the_protocols_criterion_and_its_jacobian_goes_through_the_state_fit():
    """At the true parameters the whole log's free run from the state fitted on 20 samples is the
    log (a noise-free log of the same model); the Jacobian in the global parameters matches central
    differences of the residuals, the state fit included."""
    from identification._problem import free_run_jacobian, free_run_problem, free_run_residuals

    log, model = _joint_log(n=301)
    names = ("fc", "fv", "offset")
    start = {**{k: float(v) for k, v in model.parameters().items()}}
    problem, whole = free_run_problem(log, model, names, start, idn.FitSettings(), idn.noise_of(log, 1e-6))
    g = whole.theta0()[:3]
    r = np.asarray(free_run_residuals(g, problem))
    assert np.sqrt(np.mean(r**2)) < 50, np.sqrt(np.mean(r**2))  # residuals in units of 1e-6 rad
    J = np.asarray(free_run_jacobian(g, problem))
    h = 1e-6
    for i in range(3):
        e = jnp.zeros(3).at[i].set(h)
        fd = (np.asarray(free_run_residuals(g + e, problem)) - np.asarray(free_run_residuals(g - e, problem))) / (2 * h)
        np.testing.assert_allclose(J[:, i], fd, rtol=1e-4, atol=1e-4 * np.abs(fd).max())


# --- the stage plan -------------------------------------------------------------------------------
class _M:
    def __init__(self, stable: bool, name: str = "joint"):
        self.open_loop_stable, self.name = stable, name


def _kinds(p):
    return tuple(type(s).__name__ for s in p.stages)


@pytest.mark.parametrize(
    "stable, closed, objective, sigma0_from, given, expected",
    [
        (True, False, "both", "presliding", (), ("CompareSigma0", "MultipleShooting", "OutputError")),
        (True, False, "both", "model", (), ("MultipleShooting", "OutputError")),
        (True, False, "windows", "bounded guess", (), ("CompareSigma0", "MultipleShooting")),
        (True, False, "both", "presliding", ("sigma0",), ("MultipleShooting", "OutputError")),
        (True, False, "simulation", "presliding", (), ("OutputError",)),
        (False, False, "both", "model", (), ("MultipleShooting",)),
        (False, False, "simulation", "model", (), ("MultipleShooting",)),
        (False, True, "both", "model", (), ("Prefit", "CompareSigma0", "MultipleShooting")),
        (False, True, "windows", "model", ("sigma0",), ("MultipleShooting",)),
        (False, True, "simulation", "model", (), ("OutputError",)),
    ],
)
def test_the_plan_of_each_kind_of_fit(stable, closed, objective, sigma0_from, given, expected):
    settings = idn.FitSettings(objective=objective)
    p = idn.plan(_M(stable), closed, settings, ("sigma0", "fc", "fv"), frozenset(given), sigma0_from)
    assert _kinds(p) == expected
    assert p.objective == ("windows" if "OutputError" not in expected else objective)
    oe = p.first(idn.OutputError)
    if oe is not None:  # σ0 is also started a decade either side, unless the user gave it
        assert oe.sigma0_decades == (() if given else (-1.0, 1.0))
    if not stable and not closed and objective == "simulation":
        assert p.warnings and "unstable in open loop" in p.warnings[0]  # asked for by name: said in the result
    if not stable and not closed and objective == "both":
        assert p.notes and not p.warnings  # the default: said in the progress only


def test_the_plan_carries_the_settings():
    s = idn.FitSettings(max_iter=7, gn_iter=3, oe_iter=11, state_samples=30, multistart=False)
    p = idn.plan(_M(True), False, s, ("fc",), frozenset(), "presliding")
    ms, oe = p.stages
    assert (ms.max_iter, ms.gn_iter, ms.reprofile) == (7, 3, 0)
    assert oe == idn.OutputError(11, 30, ())  # no multistart: one start
    assert p.labels == ("windows", "simulation")
    closed = idn.plan(_M(False), True, idn.FitSettings(), ("sigma0", "fc"), frozenset(), "model")
    assert closed.stages[0] == idn.Prefit(("fc",)) and closed.stages[2].reprofile == idn.REPROFILE_CLOSED_LOOP


# --- the uncertainty against closed forms ---------------------------------------------------------
def test_the_plain_covariance_is_the_least_squares_closed_form():
    rng = np.random.default_rng(3)
    X = rng.normal(size=(200, 3))
    y = X @ np.array([1.0, -2.0, 0.5]) + 0.1 * rng.normal(size=200)
    beta = np.linalg.lstsq(X, y, rcond=None)[0]
    r = X @ beta - y
    # one residual a cluster: the sandwich is White's HC0 times B/(B − 1), which is not larger
    # than s²(XᵀX)⁻¹ for homoscedastic data by more than sampling noise; both are computed here
    unc = idn.covariance(X, r, np.arange(200), 3)
    s2 = r @ r / (200 - 3)
    plain = np.sqrt(np.diag(s2 * np.linalg.inv(X.T @ X)))
    inv = np.linalg.inv(X.T @ X)
    hc0 = np.sqrt(np.diag(inv @ (X.T * r**2) @ X @ inv * 200 / 199))
    np.testing.assert_allclose(unc.std, np.maximum(plain, hc0), rtol=1e-10)
    assert unc.method == tuple("plain" if a > b else "sandwich" for a, b in zip(plain, hc0))
    assert math.isclose(unc.s2, s2, rel_tol=1e-12) and unc.clusters == 200


def test_correlated_residuals_within_clusters_make_the_sandwich_the_larger():
    """Residuals that share a shift within each of 20 clusters: the plain formula claims about
    √(cluster size) too much precision on the mean; the sandwich is the cluster closed form."""
    rng = np.random.default_rng(4)
    B, n = 20, 50
    ids = np.repeat(np.arange(B), n)
    e = rng.normal(size=B)[ids] + 0.1 * rng.normal(size=B * n)
    X = np.ones((B * n, 1))
    r = e - e.mean()
    unc = idn.covariance(X, r, ids, 1)
    sums = np.array([r[ids == b].sum() for b in range(B)])
    closed = math.sqrt((sums @ sums) / (B * n) ** 2 * B / (B - 1))
    assert unc.method == ("sandwich",)
    np.testing.assert_allclose(unc.std[0], closed, rtol=1e-10)
    assert unc.std[0] > 3 * math.sqrt(r @ r / (B * n - 1) / (B * n))


def test_identifiability_flags_a_loose_parameter_and_an_invisible_presliding():
    ident, why = idn.identifiability(
        ("sigma0", "fc", "offset"),
        {"sigma0": 1e4, "fc": 0.5, "offset": 0.01},
        {"sigma0": 10.0, "fc": 0.4, "offset": 1.0},
        0.3,
        resolution=1e-4,
        presliding=0.5 / 1e4,
    )
    assert ident == {"sigma0": False, "fc": False, "offset": True}
    assert any("fc is practically unidentifiable" in w for w in why)
    assert any("presliding displacement" in w for w in why)


def test_the_integrators_shift_is_the_gauss_newton_step_to_the_finer_optimum_and_widens_the_errors():
    """Residuals that at twice the sub-steps move by X·d (a linear problem): the finer optimum lies
    −d away, the shift reports it, and each standard error grows to √(var + d²)."""
    rng = np.random.default_rng(5)
    X = rng.normal(size=(300, 2))
    y = X @ np.array([0.3, 1.2]) + 0.05 * rng.normal(size=300)
    r = X @ np.linalg.lstsq(X, y, rcond=None)[0] - y
    d = np.array([0.02, -0.01])
    base = idn.covariance(X, r, np.arange(300), 2)
    unc = idn.covariance(X, r, np.arange(300), 2, r_fine=r + X @ d)
    np.testing.assert_allclose(unc.shift, -d, rtol=1e-10)
    np.testing.assert_allclose(unc.std, np.sqrt(base.std**2 + d**2), rtol=1e-10)
    assert unc.as_dict(("a", "b"))["integrator_shift"] == pytest.approx({"a": -0.02, "b": 0.01})


def test_the_fits_programs_are_released_when_too_many_are_held():
    """A process that fits many logs of other shapes frees the programs it holds."""
    from identification._programs import held, program, release

    @program
    def double(x):
        return 2 * x

    for n in (1, 2, 3):
        double(jnp.ones(n))
    assert double._cache_size() == 3 and held() >= 3
    assert not release(limit=10**6) and double._cache_size() == 3
    assert release(limit=2) and held() == 0


# --- restarts: they stop at the noise, and only there ---------------------------------------------
class _Params:
    """A stand-in for a run's problem: its ``params(theta)`` are ``theta`` itself."""

    names = ("sigma0", "fc", "fv")

    def params(self, theta):
        return dict(zip(self.names, theta, strict=True))


def _run_at(final, sigma0, fc=0.5, fv=0.2):
    from identification._fit import _Run

    return _Run(final, _Params(), (sigma0, fc, fv), (final,), {}, "rtol", (), sigma0)


def _scripted_restarts(monkeypatch, finals, ceiling=math.inf):
    """The windows' restarts over runs ending at ``finals`` ((loss, σ0 start) each): the runs
    made and the progress lines."""
    from identification import _fit
    from identification._stages import MultipleShooting

    attempts = [np.log([s, 0.5, 0.2]) for _, s in finals]
    scripted = {id(a): _run_at(f, s) for a, (f, s) in zip(attempts, finals, strict=True)}
    monkeypatch.setattr(_fit, "_windows_run", lambda ctx, prob, th0, stage: scripted[id(th0)])
    lines: list[str] = []

    @dataclass(frozen=True)
    class Ctx:
        progress: Callable[[str], None] = lines.append

    return _fit._restarts(Ctx(), _Params(), attempts, MultipleShooting(1, 1, 0), ceiling), lines


@pytest.mark.parametrize(
    ("finals", "expected"),
    [
        # the 3 s study's case 11: the first two σ0 starts end in one minimum, the third at the noise
        ([(2628.0, 1.23e6), (2630.0, 1.23e6), (1.14, 1.8e6)], 3),
        ([(4989.0, 8.6e5), (5009.0, 1.1e6), (1.14, 1.5e6)], 3),  # another minimum each time, then the noise
        ([(219.0, 1e3), (21.4, 2e3), (21.37, 2.0e3)], 3),  # the last start is run in any case
        ([(1.2, 1e3), (1.2, 1e3)], 1),  # at the noise: no restart
    ],
)
@pytest.mark.parametrize("threads", [1, 2, 3])
def test_restarts_stop_at_the_noise_and_only_there(monkeypatch, finals, expected, threads):
    """The same runs whether the restarts run one after the other or side by side."""
    monkeypatch.setattr("identification._programs.THREADS", threads)
    runs, lines = _scripted_restarts(monkeypatch, finals)
    assert [r.final for r in runs] == [f for f, _ in finals[:expected]]
    announced = [m for m in lines if m.startswith("restart ") and "again from sigma0" in m]
    # one thread announces each restart it makes; side by side, the batch (here all) is announced
    side_by_side = min(len(finals) - 1, threads) if expected > 1 else 0
    assert len(announced) == (expected - 1 if threads == 1 else side_by_side)


def test_a_restart_side_by_side_with_one_that_reaches_the_noise_is_dropped_and_said_so(monkeypatch):
    monkeypatch.setattr("identification._programs.THREADS", 2)
    runs, lines = _scripted_restarts(monkeypatch, [(219.0, 1e3), (1.1, 2e3), (0.9, 4e3)])
    assert [r.final for r in runs] == [219.0, 1.1]  # one thread would not have run the third
    assert "restart 2 dropped: restart 1 reached the noise" in lines
    assert sum("side by side with restart 1" in m for m in lines) == 1


@pytest.mark.parametrize(
    ("finals", "expected"),
    [
        ([(1.49e9, 1.07e4), (1.42e9, 1.9e4), (1.47e9, 3.4e4)], 1),  # EMPS: far above the noise, no restart
        ([(5207.0, 1.2e6), (1.86, 1.8e6)], 2),  # the 3 s study's case 11, below the ceiling: restarted
        ([(2.0e6, 1e3), (5.0e5, 2e3), (1.1, 3e3)], 1),  # the first run decides
    ],
)
def test_before_the_output_error_the_windows_do_not_restart_far_above_the_noise(monkeypatch, finals, expected):
    """With an output-error stage after them the windows run again only below
    :data:`~identification.RESTART_CEILING_LOSS` (that the fit passes the ceiling then, and only
    then, the EMPS command's test and the windows-only restart test check)."""
    runs, lines = _scripted_restarts(monkeypatch, finals, idn.RESTART_CEILING_LOSS)
    assert len(runs) == expected
    assert any(m.startswith("no restart") for m in lines) == (expected < len(finals))


def test_a_start_whose_positive_parameter_underflowed_to_zero_is_a_finite_theta():
    """A positive parameter is exp(θ): a run that ended far below (fv = 0.0 in float64) hands its
    values to the next stage, which starts from log(tiny) instead of failing on log(0)."""
    log, model = _joint_log(n=101)
    settings = idn.FitSettings(window=0.05)
    prob = idn.WindowedLog(
        log, model, ("fc", "fv"), {**model.parameters(), "fv": 0.0}, settings, idn.noise_of(log, 1e-6)
    )
    theta = np.asarray(prob.theta0())
    assert np.isfinite(theta).all() and theta[1] == pytest.approx(np.log(np.finfo(float).tiny))
    assert theta[0] == pytest.approx(np.log(model.fc))


def test_the_objective_is_a_member_and_names_resolve_where_they_enter():
    """``FitSettings.objective`` takes an :class:`identification.Objective` or its name and holds
    the member; the plan compares members; result.json keeps the name, and reads back the member."""
    assert idn.OBJECTIVES == ("windows", "simulation", "both")
    for name in idn.OBJECTIVES:
        s = idn.FitSettings(objective=name)
        assert s.objective is idn.Objective(name)
        assert s == idn.FitSettings(objective=idn.Objective(name))
    assert [o for o in idn.Objective if o.windows] == [idn.Objective.WINDOWS, idn.Objective.BOTH]
    assert [o for o in idn.Objective if o.simulation] == [idn.Objective.SIMULATION, idn.Objective.BOTH]
    for bad in ("output-error", "Both", 2):
        with pytest.raises(ParameterError, match="objective must be one of windows, simulation, both"):
            idn.FitSettings(objective=bad)


def test_a_fit_reads_its_programs_back_instead_of_tracing_them_and_gets_the_same_result(tmp_path):
    """With the program cache of the command line on, a fit's programs are kept; a second fit of
    the same shapes, as a new process would run it (nothing in memory), reads them back instead of
    tracing them, and both give the fit without the cache to the bit."""
    from idapbc_jax.programs import use_program_cache
    from identification._programs import _PROGRAMS

    log, model = _joint_log()
    settings = idn.FitSettings(window=0.1, max_iter=5, gn_iter=3, objective="windows", multistart=False)
    start = model.with_parameters(fc=0.3, fv=0.15)

    def fit():
        return idn.fit(log, start, ("fc", "fv"), settings=settings, noise=1e-6)

    def fresh():  # what a new process starts from
        jax.clear_caches()
        for p in _PROGRAMS:
            p._kept.clear()

    traces: list[str] = []

    def counted(p):  # a program's function runs only while it is traced
        fun = p._fun

        def f(*args, **kwargs):
            traces.append(p.__name__)
            return fun(*args, **kwargs)

        return f

    plain = fit()
    originals = {p: p._fun for p in _PROGRAMS}
    use_program_cache(tmp_path / "programs")
    try:
        for p in _PROGRAMS:
            p._fun = counted(p)
        fresh()
        first = fit()
        kept = sorted((tmp_path / "programs").glob("*.jaxexport"))
        traced_first = list(traces)
        traces.clear()
        fresh()
        second = fit()
        traced_second = list(traces)
    finally:
        for p, fun in originals.items():
            p._fun = fun
        use_program_cache(None)
        fresh()
    assert len(kept) >= 8 and traced_first, (len(kept), traced_first)
    assert not traced_second, traced_second
    assert sorted((tmp_path / "programs").glob("*.jaxexport")) == kept  # nothing new to keep
    for r in (first, second):
        assert r.values == plain.values and r.std == plain.std and r.loss == plain.loss
        np.testing.assert_array_equal(r.history, plain.history)
