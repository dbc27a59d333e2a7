"""Gain tuning: constraints by construction, gradients and the cost's pieces (the command line is in
test_tuning_cli.py, the improvement it must show in test_tuning_improvement.py)."""

import math

import jax
import jax.numpy as jnp
import numpy as np
import pytest

import idapbc_jax as ij
import tuning as tn
from idapbc_jax.doa import RandomStarts, SweepFidelity, initial_states
from idapbc_jax.twin import FilteredDifference

SYS = ij.System()
RIG = SYS.rig


def starts_in_box(system, experiment, n, seed):
    """n training starts in tuning's default box (deviations from the equilibrium)."""
    box = RandomStarts(tn.TRAINING_RANGES, n=n, seed=seed, relative=True)
    return initial_states(system, box.points(experiment))


def near_boundary_gains(c: tn.GainConstraints) -> ij.Gains:
    """k1 k2 at 97 % of its limit, k3 3 % above its (A3) bound."""
    limit = min(RIG.a3 / RIG.a2, tn._constraints._product_limit(RIG, c.delta))
    k1 = 0.7
    k2 = 0.97 * limit / k1
    g = ij.Gains(k1=k1, k2=k2, k3=1.0, kp=0.05, kv=0.5)
    b = float(tn.k3_bound(RIG, g, c))
    return g.replace(k3=1.03 * b)


def test_gain_map_round_trip_and_admissible_everywhere():
    c = tn.GainConstraints()
    gm = tn.GainMap(RIG, ij.Gains(), c)
    th0 = gm.initial_theta()
    g = gm.gains(jnp.asarray(th0))
    for k in ij.GAIN_NAMES:
        assert float(getattr(g, k)) == pytest.approx(float(getattr(ij.Gains(), k)), rel=1e-12)
    # 500 random θ, mapped in one compiled call; every margin checked on all of them, and
    # the library's satisfies (one eager call per gain set) on the first 50
    thetas = np.random.default_rng(0).normal(scale=5.0, size=(500, 5))
    gs = jax.jit(jax.vmap(gm.gains))(jnp.asarray(thetas))
    k = {name: np.asarray(getattr(gs, name)) for name in ij.GAIN_NAMES}
    eps = np.asarray(jax.vmap(lambda g: ij.epsilon(RIG, g))(gs))
    bound = np.asarray(jax.vmap(lambda g: tn.k3_bound(RIG, g, c))(gs))
    assert np.all(k["k1"] * k["k2"] < RIG.a3 / RIG.a2) and np.all(eps > c.delta)  # (A1), ε > δ
    assert np.all(k["k3"] > bound) and np.all(k["kp"] > 0) and np.all(k["kv"] > 0)  # (A3)
    for i in range(50):
        assert tn.satisfies(RIG, ij.Gains(**{name: float(k[name][i]) for name in ij.GAIN_NAMES}), c)


def test_initial_gains_outside_the_set_rejected():
    with pytest.raises(ValueError, match="A3"):
        tn.GainMap(RIG, ij.Gains(k3=0.1), tn.GainConstraints())
    with pytest.raises(ValueError, match="unknown gain"):
        tn.GainMap(RIG, ij.Gains(), tn.GainConstraints(), fixed=("k9",))


@pytest.mark.slow
@pytest.mark.parametrize("fixed", [(), ("k3",), ("k1", "kv")], ids=["all-free", "k3-fixed", "k1-kv-fixed"])
def test_every_iterate_admissible_from_the_boundary(fixed):
    c = tn.GainConstraints()
    g0 = near_boundary_gains(c)
    system = SYS.replace(gains=g0)
    exp = ij.Experiment(substeps=2, counts_arm=None, counts_pendulum=None)
    starts = starts_in_box(system, exp, 2, 3)
    # a short horizon keeps iterations cheap; a large learning rate pushes at the boundary
    settings = tn.TuneSettings(
        optimiser=tn.OptimiserSettings(steps=15, learning_rate=0.5),
        objective=tn.ObjectiveSettings(horizon=0.05),
        fixed=fixed,
        constraints=c,
    )
    res = tn.tune(system, exp, starts, settings, progress=lambda m: None)
    assert len(res.history) == 16
    for h in res.history:
        g = ij.Gains(**{k: h[k] for k in ij.GAIN_NAMES})
        assert h["k1"] * h["k2"] < RIG.a3 / RIG.a2  # (A1)
        assert ij.admissibility(RIG, g, c.delta).a3_holds  # (A3), checked independently
        assert h["kp"] > 0 and h["kv"] > 0
        for k in fixed:
            assert h[k] == pytest.approx(float(getattr(g0, k)), rel=1e-12)
    moved = [k for k in ij.GAIN_NAMES if k not in fixed and abs(res.history[-1][k] / res.history[0][k] - 1) > 1e-3]
    assert moved  # it did move


def test_batch_cost_gradient_matches_central_differences():
    exp = ij.Experiment(counts_arm=None, counts_pendulum=None, substeps=5)
    starts = starts_in_box(SYS, exp, 3, 0)

    def cost(g):
        return tn.batch_cost(SYS.replace(gains=g), exp, starts, 40)

    g0 = jax.tree_util.tree_map(jnp.asarray, ij.Gains())
    grad = jax.jit(jax.grad(cost))(g0)
    f = jax.jit(cost)
    for k in ij.GAIN_NAMES:
        v = float(getattr(g0, k))
        h = 1e-6 * v
        fd = (float(f(g0.replace(**{k: jnp.asarray(v + h)}))) - float(f(g0.replace(**{k: jnp.asarray(v - h)})))) / (
            2 * h
        )
        assert float(getattr(grad, k)) == pytest.approx(fd, rel=1e-5, abs=1e-9), k


def test_robust_draws_include_the_corners():
    d = tn.friction_draws(ij.Dahl(), (0.2, 0.2, 0.2), 5, seed=1)
    np.testing.assert_allclose(np.asarray(d.fc)[:3], [0.745, 0.745 * 0.8, 0.745 * 1.2])
    assert np.all(np.abs(np.asarray(d.sigma0) / 2764 - 1) <= 0.2 + 1e-12)


def test_rig_draws_keep_every_inertia_constant_within_the_spread():
    """The corners move a1..a4 by exactly ∓10 %; the random draws move each a_i by at most 10 % and
    not all alike; the physical lengths and gravity stay."""
    d = tn.rig_draws(RIG, 0.1, 40, seed=2)
    nominal = np.array([RIG.a1, RIG.a2, RIG.a3, RIG.a4])
    a = np.stack([np.asarray(getattr(d, k)) for k in ("a1", "a2", "a3", "a4")], axis=1) / nominal
    np.testing.assert_allclose(a[:3], [[1.0] * 4, [0.9] * 4, [1.1] * 4], rtol=1e-12)
    assert np.all(np.abs(a - 1) <= 0.1 + 1e-12) and np.ptp(a[3:, 0] / a[3:, 1]) > 0.05
    for k in ("l1", "lc1", "l2", "lc2", "g"):
        np.testing.assert_array_equal(np.asarray(getattr(d, k)), getattr(RIG, k))
    with pytest.raises(ValueError, match="rig spread"):
        tn.rig_draws(RIG, 1.0, 3)


def test_costs_over_rig_draws_keep_the_starts_velocities_and_the_controllers_model():
    """Draw 0 is the nominal plant: its costs equal the plain rollout's. Every draw's cost equals a
    rollout of that plant by hand, from the same q, q̇ (momenta of the drawn rig), with the
    controller's model rig left at the nominal."""
    exp = ij.Experiment(substeps=5)
    starts = starts_in_box(SYS, exp, 3, 6)
    rigs = tn.rig_draws(RIG, 0.1, 4, seed=3)
    frictions = tn.friction_draws(SYS.friction, (0.2, 0.2, 0.2), 4, seed=3)
    per_draw, _ = tn.rollout_costs(SYS, exp, starts, 100, ensemble=tn.PlantEnsemble(frictions, rigs))
    plain, _ = tn.rollout_costs(SYS, exp, starts, 100)
    np.testing.assert_allclose(np.asarray(per_draw)[0], np.asarray(plain), rtol=1e-10)
    i = 3
    rig_i = ij.Rig(
        **{f: float(np.asarray(getattr(rigs, f))[i]) for f in ("l1", "m1", "lc1", "I1", "l2", "m2", "lc2", "I2", "g")}
    )
    fr_i = ij.Dahl(sigma0=float(frictions.sigma0[i]), fc=float(frictions.fc[i]), fv=float(frictions.fv[i]))
    plant = ij.System(rig=rig_i, friction=fr_i, gains=SYS.gains, model_friction=SYS.friction, model_rig=RIG)
    for b in range(3):
        q, dq = starts[b, :2], ij.velocities(RIG, starts[b, :2], starts[b, 2:4])
        x0 = ij.initial_state(rig_i, q[0], q[1], dq[0], dq[1], starts[b, 4], starts[b, 5])
        by_hand, _ = tn.rollout_costs(plant, exp, x0[None], 100)
        assert float(per_draw[i, b]) == pytest.approx(float(by_hand[0]), rel=1e-10)
    assert np.abs(np.asarray(per_draw)[i] - np.asarray(plain)).max() > 1e-4  # the draw matters
    with pytest.raises(ValueError, match="as many"):
        tn.PlantEnsemble(tn.friction_draws(SYS.friction, (0.2,) * 3, 3), rigs)


def test_sensor_draws_span_the_levels_and_each_draw_is_that_experiment():
    """Draws 0 and 1 keep the experiment's own noise and jitter, draw 2 has the highest, the rest lie
    between. With ideal encoders (no rounding to amplify XLA's reordering) a zero-level draw costs
    what the nominal twin costs, and every draw what a rollout of that experiment by hand costs, on
    the same key; the noisiest, most jittered draw costs more than the clean one."""
    exp = ij.Experiment(substeps=5, counts_arm=None, counts_pendulum=None, noise_pendulum=1e-4)
    d = tn.sensor_draws(exp, (4e-4, 8e-4), 0.25, 12, seed=5)
    lv = np.stack([np.asarray(v) for v in d], axis=1)
    np.testing.assert_allclose(lv[:3], [[0, 1e-4, 0], [0, 1e-4, 0], [4e-4, 8e-4, 0.25]], rtol=1e-12)
    assert np.all(lv[3:] >= [0, 1e-4, 0]) and np.all(lv[3:] <= [4e-4, 8e-4, 0.25])
    assert np.all(np.ptp(lv[3:], axis=0) > 0)
    for noise, jitter, words in (((1e-3, 5e-5), 0.1, "pendulum noise"), (1e-3, 1.0, "jitter")):
        with pytest.raises(ValueError, match=words):
            tn.sensor_draws(exp, noise, jitter, 3)
    starts = starts_in_box(SYS, exp, 3, 7)
    key, w = jax.random.PRNGKey(8), tn.CostWeights(failure=0.0)  # 1 s: the accuracy and effort terms
    nominal = tn.draw_plants(0, SYS, exp, tn.PlantSpread(draws=12))  # friction and rig nominal
    ens = tn.PlantEnsemble(nominal.frictions, nominal.rigs, d)
    per_draw, _ = tn.rollout_costs(SYS, exp, starts, 400, w, ensemble=ens, key=key)
    plain, _ = tn.rollout_costs(SYS, exp, starts, 400, w, key=key)
    np.testing.assert_allclose(np.asarray(per_draw)[0], np.asarray(plain), rtol=1e-8)
    for i in (2, 5):
        by_hand, _ = tn.rollout_costs(SYS, d._make(v[i] for v in d).apply(exp), starts, 400, w, key=key)
        np.testing.assert_allclose(np.asarray(per_draw)[i], np.asarray(by_hand), rtol=1e-8)
    assert float(np.mean(per_draw[2])) > 1.05 * float(np.mean(plain))
    with pytest.raises(ValueError, match="PRNG key"):
        tn.rollout_costs(SYS, exp, starts, 10, ensemble=ens)
    with pytest.raises(ValueError, match="as many"):
        tn.PlantEnsemble(nominal.frictions, tn.rig_draws(RIG, 0.1, 3), d)


def test_sampled_reach_is_a_smooth_converged_fraction_with_exact_gradients():
    """Each start's term is 1/(1 + d²^(1/ln 10)) of its final-window distance d² in tolerances (by
    hand from the rollout); its gradient in the gains matches central differences on starts that
    stay up (ideal encoders: no rounding in the loop); a start that fell keeps its small value and
    passes no gradient."""
    exp = ij.Experiment(substeps=5, counts_arm=None, counts_pendulum=None)
    box = {"q1": (-0.5, 0.5), "q2": (-0.3, 0.3), "dq1": (-1.0, 1.0), "dq2": (-1.0, 1.0)}
    starts = initial_states(SYS, RandomStarts(box, n=3, seed=2, relative=True).points(exp))
    fallen = ij.initial_state(RIG, 0.0, math.pi + 1.2)[None]
    starts = jnp.concatenate([starts, fallen])
    n, tol = 600, tn.ReachTolerance()

    @jax.jit
    def mean(g):  # of the starts that stay up (the fallen one passes no gradient, below)
        return tn.sampled_reach(SYS.replace(gains=g), exp, starts[:3], n)[0]

    total, per = tn.sampled_reach(SYS, exp, starts, n)
    for b in range(4):
        x = np.asarray(ij.rollout(SYS, exp, starts[b], n).x)[-400:]
        dq = np.stack([np.asarray(ij.velocities(RIG, xx[:2], xx[2:4])) for xx in x])
        e2 = np.angle(np.exp(1j * (x[:, 1] - np.pi)))
        d2 = np.mean(((x[:, 0] + np.pi / 2) ** 2 + e2**2) / tol.angle**2 + (dq**2).sum(axis=1) / tol.velocity**2)
        assert float(per[b]) == pytest.approx(1 / (1 + d2 ** (1 / math.log(10))), rel=1e-9), b
    assert float(per[3]) < 0.05 and float(total) == pytest.approx(float(np.mean(per)))
    grad = jax.grad(mean)(SYS.gains)
    for k in ij.GAIN_NAMES:
        v = float(getattr(SYS.gains, k))
        h = 1e-7 * v  # small: the Dahl model's kink at q̇1 = 0 spoils wider differences (measured)
        up, down = (SYS.gains.replace(**{k: jnp.asarray(v + d)}) for d in (h, -h))
        fd = (float(mean(up)) - float(mean(down))) / (2 * h)
        assert float(getattr(grad, k)) == pytest.approx(fd, rel=3e-3, abs=1e-6), k  # measured within 0.2 %
    one = jax.grad(lambda g: tn.sampled_reach(SYS.replace(gains=g), exp, fallen, n)[0])(SYS.gains)
    assert all(float(getattr(one, k)) == 0.0 for k in ij.GAIN_NAMES)


def test_velocity_filter_corner_is_tuned_inside_its_range_by_its_gradient():
    """The batch cost's derivative in the filtered estimator's corner matches central differences
    (the dither keeps it alive through the encoders); tune_cutoff moves the corner, stays inside
    (1 rad/s, 0.9 π/Ts), and reports the tuned iterate's corner."""
    exp = ij.Experiment(substeps=2, velocity_estimator=FilteredDifference(cutoff=150.0), quantization="dither")
    starts = starts_in_box(SYS, exp, 2, 3)
    key = jax.random.PRNGKey(0)

    def cost(c):
        return tn.batch_cost(
            SYS, exp.replace(velocity_estimator=FilteredDifference(cutoff=c)), starts, 200, remat=False, key=key
        )

    c0, h = 150.0, 1e-3
    grad = float(jax.jit(jax.grad(cost))(jnp.asarray(c0)))
    fd = (float(jax.jit(cost)(jnp.asarray(c0 + h))) - float(jax.jit(cost)(jnp.asarray(c0 - h)))) / (2 * h)
    assert grad == pytest.approx(fd, rel=1e-4, abs=1e-10) and abs(grad) > 0
    settings = tn.TuneSettings(
        optimiser=tn.OptimiserSettings(steps=3, learning_rate=0.5),
        objective=tn.ObjectiveSettings(horizon=0.5, tune_cutoff=True),
    )
    res = tn.tune(SYS, exp.replace(quantization="round"), starts, settings, progress=lambda m: None)
    cuts = [h["velocity_cutoff"] for h in res.history]
    hi = tn.CUTOFF_RANGE[1] * math.pi / exp.sample_period
    assert cuts[0] == pytest.approx(150.0) and len(set(np.round(cuts, 9))) > 1
    assert all(tn.CUTOFF_RANGE[0] < c < hi for c in cuts)
    assert res.initial_velocity_cutoff == 150.0 and res.velocity_cutoff == pytest.approx(cuts[res.best_step])
    with pytest.raises(ij.ParameterError, match="filtered"):
        tn.tune(SYS, ij.Experiment(), starts, tn.TuneSettings(objective=tn.ObjectiveSettings(tune_cutoff=True)))


def test_worst_draw_aggregate_is_at_least_the_mean():
    exp = ij.Experiment(substeps=5)
    starts = starts_in_box(SYS, exp, 3, 4)
    draws = tn.draw_plants(0, SYS, exp, tn.PlantSpread(friction=(0.3, 0.3, 0.3)))
    mean = float(tn.batch_cost(SYS, exp, starts, 100, ensemble=draws, aggregate=tn.Mean()))
    worst = float(tn.batch_cost(SYS, exp, starts, 100, ensemble=draws, aggregate=tn.Worst()))
    per_draw, _ = tn.rollout_costs(SYS, exp, starts, 100, ensemble=draws)
    means = np.mean(np.asarray(per_draw), axis=1)
    assert worst == pytest.approx(float(means.max()), rel=1e-12) and mean == pytest.approx(float(means.mean()))
    assert means.min() < mean < worst
    # CVaR: the mean of the worst ceil(alpha K) draws; alpha = 1 is the mean, a small alpha the worst
    cvar = float(tn.batch_cost(SYS, exp, starts, 100, ensemble=draws, aggregate=tn.CVaR(0.5)))
    assert cvar == pytest.approx(float(np.sort(means)[-2:].mean()), rel=1e-12) and mean < cvar < worst
    for alpha, expect in ((1.0, means.mean()), (0.1, means.max())):
        got = float(tn.batch_cost(SYS, exp, starts, 100, ensemble=draws, aggregate=tn.CVaR(alpha)))
        assert got == pytest.approx(float(expect), rel=1e-12)
    with pytest.raises(TypeError, match="aggregate"):
        tn.batch_cost(SYS, exp, starts, 100, ensemble=draws, aggregate="max")
    with pytest.raises(ij.ParameterError, match="alpha must be in"):
        tn.CVaR(0.0)


def test_reach_weight_enlarges_the_certified_estimate():
    """With the reach term dominant, the certified (q2, q̇2) area of L_V(c*) grows step by step from
    the paper's gains; without it, the history does not carry it."""
    from idapbc_jax.certificate import certified_reach

    exp = ij.Experiment(substeps=2)
    starts = starts_in_box(SYS, exp, 1, 0)
    settings = tn.TuneSettings(
        optimiser=tn.OptimiserSettings(steps=3), objective=tn.ObjectiveSettings(horizon=0.5, reach_weight=5.0)
    )
    res = tn.tune(SYS, exp, starts, settings, progress=lambda m: None)
    areas = [h["certified_area"] for h in res.history]
    assert areas[0] == pytest.approx(float(certified_reach(SYS, exp).area))
    assert np.all(np.diff(areas) > 0) and areas[-1] > 1.02 * areas[0], areas
    with pytest.raises(ij.ParameterError, match="reach_weight"):
        tn.ObjectiveSettings(reach_weight=-1)


def test_the_training_scheme_is_a_setting_checked_and_recorded():
    """Tuning trains in ObjectiveSettings.training (default tuning.TRAINING_SCHEME): the experiment
    given with only its integrator and sub-steps changed; None keeps it as given; a bad scheme is a
    ParameterError naming what is wrong (the scheme is a SweepFidelity, checked as one); result.json's
    settings record it."""
    exp = ij.Experiment(sample_period=0.004, noise_arm=1e-4, counts_arm=4096)
    default = tn.ObjectiveSettings()
    assert default.training == tn.TRAINING_SCHEME
    trained = tn.training_experiment(exp, default)
    assert (trained.integrator.name, trained.substeps) == ("midpoint", 3)
    assert tn.TRAINING_SCHEME.as_dict() == {"integrator": "midpoint", "substeps": 3}
    assert trained.replace(integrator=exp.integrator, substeps=exp.substeps) == exp
    assert tn.training_experiment(exp, tn.ObjectiveSettings(training=None)) is exp
    own = tn.ObjectiveSettings(training=SweepFidelity("etdrk4", 7))
    assert tn.training_experiment(exp, own).substeps == 7
    assert own.describe()["training"] == {"integrator": "etdrk4", "substeps": 7}
    assert tn.ObjectiveSettings(training=None).describe()["training"] is None
    for bad, words in ((("rk45", 3), "integrator"), (("midpoint", 0), "substeps")):
        with pytest.raises(ij.ParameterError, match=words):
            SweepFidelity(*bad)
    with pytest.raises(ij.ParameterError, match="training"):
        tn.ObjectiveSettings(training=("midpoint", 3))


def test_random_streams_are_independent_named_and_reproducible():
    """Each factor of the plant draws comes from its own stream: over 1000 draws no two of the
    friction (σ0, fc, fv), rig (m1, I1, m2, I2) and sensor (noise arm, pendulum, jitter) factors
    correlate by 0.1 (one seed given to each draw function, as before, correlates them fully); the
    held-out plants cover each factor's range and are none of the corners; a stream is named, not
    numbered: the same seed gives the same draws, another name another stream."""
    exp = ij.Experiment(noise_arm=1e-5)
    spread = tn.PlantSpread(friction=(0.2, 0.2, 0.2), rig=0.1, noise=(1e-4, 5e-4), jitter=0.2, draws=1000)

    def factors(ens):
        fr = [np.asarray(getattr(ens.frictions, k)) / float(getattr(SYS.friction, k)) for k in ("sigma0", "fc", "fv")]
        rg = [np.asarray(getattr(ens.rigs, k)) / float(getattr(RIG, k)) for k in tn.RIG_DRAWN]
        return np.stack([*fr, *rg, *(np.asarray(v) for v in ens.sensors)], axis=1)

    f = factors(tn.draw_plants(0, SYS, exp, spread))
    r = np.corrcoef(f.T)
    assert np.abs(r[~np.eye(10, dtype=bool)]).max() < 0.1
    old = tn.friction_draws(SYS.friction, (0.2,) * 3, 1000, 7), tn.sensor_draws(exp, 1e-4, 0.2, 1000, 7)
    assert np.corrcoef(np.asarray(old[0].fc)[3:], np.asarray(old[1].noise_pendulum)[3:])[0, 1] > 0.99  # one seed
    held = factors(tn.draw_plants(0, SYS, exp, spread, held_out=True))
    lo = np.array([0.8] * 3 + [0.9] * 4 + [1e-5, 0.0, 0.0])
    hi = np.array([1.2] * 3 + [1.1] * 4 + [1e-4, 5e-4, 0.2])
    assert held.shape == (1000, 10) and np.all(held >= lo - 1e-9) and np.all(held <= hi + 1e-9)
    np.testing.assert_allclose(held.min(axis=0), lo, atol=0.01 * (hi - lo).max(), rtol=0.01)
    np.testing.assert_allclose(held.max(axis=0), hi, rtol=0.01)
    corners = f[:3]
    assert not np.any(np.all(np.isclose(held[:, None, :], corners[None]), axis=2))
    assert not np.isclose(held, f).all(axis=1).any()  # held-out plants are not training's
    again = factors(tn.draw_plants(0, SYS, exp, spread))
    np.testing.assert_array_equal(again, f)
    assert not np.allclose(factors(tn.draw_plants(1, SYS, exp, spread)), f)
    s = tn.streams(3)
    assert tn.streams(3, ("dither", "something new"))["dither"] == s["dither"] == tn.stream_seed(3, "dither")
    assert len(set(s.values())) == len(s)
    train, held_out = (
        RandomStarts(tn.TRAINING_RANGES, n=8, seed=s[k], relative=True).points(exp)
        for k in ("training_starts", "held_out_starts")
    )
    assert not np.isclose(train[:, None, :4], held_out[None, :, :4]).all(axis=2).any()
    drawn = tn.draw_starts(
        exp, {"training_starts": (tn.TRAINING_RANGES, 8), "held_out_starts": (tn.TRAINING_RANGES, 8)}, 3
    )
    np.testing.assert_array_equal(drawn["training_starts"], train)  # the set's name is its stream
    np.testing.assert_array_equal(drawn["held_out_starts"], held_out)
    with pytest.raises(ij.ParameterError, match="seed"):
        tn.stream_seed(-1, "dither")
    with pytest.raises(ij.ParameterError, match="friction"):
        tn.PlantSpread(friction=(0.2, 1.0, 0.2))


def test_tune_result_owns_its_file(tmp_path):
    """to_json/from_json round-trip a result; a file of another kind is refused in one line."""
    import json

    res = tn.TuneResult(
        initial=ij.Gains(),
        tuned=ij.Gains(k1=0.6),
        history=({"iteration": 0, "cost": 1.5},),
        best_step=0,
        velocity_cutoff=120.0,
        initial_velocity_cutoff=150.0,
        seed=4,
        streams=("training_starts", "dither"),
        evaluation={"cost": {"held_out": {"initial": 2.0, "tuned": 1.0}}},
    )
    path = tmp_path / "result.json"
    path.write_text(json.dumps(res.to_json()))
    back = tn.TuneResult.from_json(path)
    assert back == res.replace(history=({"iteration": 0, "cost": 1.5},))
    filtered = ij.Experiment(velocity_estimator="filtered")
    assert back.tuned.k1 == 0.6 and back.experiment(filtered).velocity_estimator.cutoff == 120.0
    for doc, words in (
        ({"params": {"fc": {"value": 0.5}}, "provenance": {"command": "identify"}}, "identify"),
        ({"config": {}}, "not a tune result"),
        ({"result": "tune", "gains": {"initial": ij.Gains().as_dict(), "tuned": {"k1": 1.0}}}, "gains.tuned"),
    ):
        with pytest.raises(ij.ParameterError, match=words) as e:
            tn.TuneResult.from_json(doc)
        assert "\n" not in str(e.value)


def test_cost_history_axis_shows_negative_objectives():
    """A reach term takes the objective below zero: the axis is then symlog, so every iterate shows;
    positive costs keep the log axis."""
    neg = [{"iteration": i, "cost": c, **ij.Gains().as_dict()} for i, c in enumerate((0.5, -0.3, -1.2))]
    assert tn.plot_cost_history(neg).axes[0].get_yscale() == "symlog"
    pos = [dict(h, cost=abs(h["cost"]) + 0.1) for h in neg]
    assert tn.plot_cost_history(pos).axes[0].get_yscale() == "log"
    fig = tn.plot_cost_distribution([1.0, 2.0], [0.5, 1.0])
    assert fig.axes[0].get_legend().get_texts()[0].get_text().startswith("initial gains")


def test_a_second_tune_of_the_same_shapes_reuses_the_compiled_objective(monkeypatch):
    """The objective is a program of its data: other starts, initial gains, rig, box and seed with
    the same shapes trace it once (a closure over them traced and compiled it on every call)."""
    from tuning import _optimise

    traced = []
    inner = _optimise._objective

    def counting(theta, a):
        traced.append(a.program)
        return inner(theta, a)

    monkeypatch.setattr(_optimise, "_objective", counting)
    _optimise._objective_program.cache_clear()
    # the boundary test's twin and shapes: its programs are in this worker's compilation cache
    exp = ij.Experiment(substeps=2, counts_arm=None, counts_pendulum=None)
    settings = tn.TuneSettings(optimiser=tn.OptimiserSettings(steps=1), objective=tn.ObjectiveSettings(horizon=0.05))
    other_rig = RIG.replace(m2=1.1 * RIG.m2, I1=0.9 * RIG.I1)
    runs = [
        (SYS, starts_in_box(SYS, exp, 2, 0), settings),
        (SYS.replace(gains=ij.Gains(kv=0.5, kp=0.2)), starts_in_box(SYS, exp, 2, 1), settings),
        (SYS.replace(rig=other_rig), starts_in_box(SYS, exp, 2, 2), tn.TuneSettings(**{**vars(settings), "seed": 7})),
    ]
    results = [tn.tune(s, exp, x0, st, progress=lambda m: None) for s, x0, st in runs]
    assert len(traced) == 1, f"traced {len(traced)} times"
    # and each run is its own problem: the second started from its own gains, all moved differently
    assert results[1].initial.kv == 0.5 and results[1].history[0]["kv"] == pytest.approx(0.5)
    assert len({r.tuned.kv for r in results}) == 3
    # a different structure (a gain fixed) is another program
    tn.tune(SYS, exp, runs[0][1], tn.TuneSettings(**{**vars(settings), "fixed": ("k3",)}), progress=lambda m: None)
    assert len(traced) == 2


def test_tuning_starts_from_a_design_where_the_rig_is_not_the_papers_and_the_gains_are():
    """``auto``: the paper's rig keeps its gains; another rig with the paper's gains (which are
    the paper's rig's) gets a design; another rig with gains of its own keeps them."""
    other = ij.Rig(I1=2 * RIG.I1)
    assert not tn.designs_initial_gains(SYS) and tn.designs_initial_gains(SYS.replace(rig=other))
    assert not tn.designs_initial_gains(SYS.replace(rig=other, gains=ij.Gains(kp=0.5)))
    assert tn.designs_initial_gains(SYS, "design") and not tn.designs_initial_gains(SYS.replace(rig=other), "config")
    system, record, warnings = tn.initial_gains(SYS, ij.Experiment())
    assert system is SYS and record == {"from": "config"} and warnings == ()
    with pytest.raises(ij.ParameterError, match="initial gains come from one of auto, config, design"):
        tn.designs_initial_gains(SYS, "paper")
