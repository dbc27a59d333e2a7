"""Gain tuning: constraints by construction, gradients, and the improvement it must show."""

import csv
import json
import math

import jax
import jax.numpy as jnp
import numpy as np
import pytest

import idapbc_jax as ij
import tuning as tn
from idapbc_jax.cli import main
from idapbc_jax.doa import RandomStarts, initial_states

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
    settings = tn.TuneSettings(steps=15, learning_rate=0.5, horizon=0.05, fixed=fixed, constraints=c)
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
    per_draw, _ = tn.rollout_costs(SYS, exp, starts, 100, rigs=rigs, frictions=frictions)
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
        tn.rollout_costs(SYS, exp, starts, 100, rigs=rigs, frictions=tn.friction_draws(SYS.friction, (0.2,) * 3, 3))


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
    per_draw, _ = tn.rollout_costs(SYS, exp, starts, 400, w, key=key, sensors=d)
    plain, _ = tn.rollout_costs(SYS, exp, starts, 400, w, key=key)
    np.testing.assert_allclose(np.asarray(per_draw)[0], np.asarray(plain), rtol=1e-8)
    for i in (2, 5):
        by_hand, _ = tn.rollout_costs(SYS, d._make(v[i] for v in d).apply(exp), starts, 400, w, key=key)
        np.testing.assert_allclose(np.asarray(per_draw)[i], np.asarray(by_hand), rtol=1e-8)
    assert float(np.mean(per_draw[2])) > 1.05 * float(np.mean(plain))
    with pytest.raises(ValueError, match="PRNG key"):
        tn.rollout_costs(SYS, exp, starts, 10, sensors=d)
    with pytest.raises(ValueError, match="as many"):
        tn.rollout_costs(SYS, exp, starts, 10, key=key, sensors=d, rigs=tn.rig_draws(RIG, 0.1, 3))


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


def test_tune_cli_small(tmp_path, capsys):
    argv = ["tune", "--steps", "1", "--ics", "2", "--test-ics", "2", "--horizon", "0.25", "--velocity", "filtered"]
    rc = main([*argv, "--tune-cutoff", "--out", str(tmp_path)])
    out, err = capsys.readouterr()
    assert rc == 0, err
    r = json.loads((tmp_path / "result.json").read_text())
    assert set(r["gains"]["initial"]) == set(ij.GAIN_NAMES) and set(r["gains"]["tuned"]) == set(ij.GAIN_NAMES)
    for split in ("train", "held_out"):
        assert {"initial", "tuned"} <= set(r["cost"][split])
    assert all(v > 0 for v in r["margins"]["tuned"].values() if isinstance(v, float))
    # trained on the dithered 5-sub-step twin, evaluated on the exact one: this can fail
    assert r["cost"]["train"]["tuned"] <= r["cost"]["train"]["initial"] * 1.001
    # the tuned gains are judged with their own velocity filter corner
    vc = r["velocity_cutoff"]
    assert vc["initial"] == ij.Experiment().velocity_cutoff and vc["tuned"] != vc["initial"]
    assert r["config"]["experiment"]["velocity_estimator"] == "filtered"
    for name in ("history.csv", "cost_history.png", "responses.png", "held_out_costs.png"):
        assert (tmp_path / name).stat().st_size > 100
    assert (tmp_path / "history.csv").read_text().splitlines()[0].startswith("iteration,cost,k1,k2,k3,kp,kv")


def test_velocity_filter_corner_is_tuned_inside_its_range_by_its_gradient():
    """The batch cost's derivative in the filtered estimator's corner matches central differences
    (the dither keeps it alive through the encoders); tune_cutoff moves the corner, stays inside
    (1 rad/s, 0.9 π/Ts), and reports the tuned iterate's corner."""
    exp = ij.Experiment(substeps=2, velocity_estimator="filtered", velocity_cutoff=150.0, quantization="dither")
    starts = starts_in_box(SYS, exp, 2, 3)
    key = jax.random.PRNGKey(0)

    def cost(c):
        return tn.batch_cost(SYS, exp.replace(velocity_cutoff=c), starts, 200, remat=False, key=key)

    c0, h = 150.0, 1e-3
    grad = float(jax.jit(jax.grad(cost))(jnp.asarray(c0)))
    fd = (float(jax.jit(cost)(jnp.asarray(c0 + h))) - float(jax.jit(cost)(jnp.asarray(c0 - h)))) / (2 * h)
    assert grad == pytest.approx(fd, rel=1e-4, abs=1e-10) and abs(grad) > 0
    settings = tn.TuneSettings(steps=3, horizon=0.5, tune_cutoff=True, learning_rate=0.5)
    res = tn.tune(SYS, exp.replace(quantization="round"), starts, settings, progress=lambda m: None)
    cuts = [h["velocity_cutoff"] for h in res.history]
    hi = tn.CUTOFF_RANGE[1] * math.pi / exp.sample_period
    assert cuts[0] == pytest.approx(150.0) and len(set(np.round(cuts, 9))) > 1
    assert all(tn.CUTOFF_RANGE[0] < c < hi for c in cuts)
    assert res.initial_velocity_cutoff == 150.0 and res.velocity_cutoff == pytest.approx(cuts[res.best_step])
    with pytest.raises(ValueError, match="filtered"):
        tn.tune(SYS, ij.Experiment(), starts, tn.TuneSettings(tune_cutoff=True))


@pytest.mark.slow
def test_tune_cli_pareto_front_in_one_vmapped_run(tmp_path, capsys):
    """--pareto accuracy,reach: three weightings tuned together. Each point is admissible, its
    held-out accuracy is cost_report's (effort weight 0) and its reach certified_reach's for its
    gains; more weight on reach gives more reach and less accuracy; the dominance verdict follows
    from the values."""
    from idapbc_jax.certificate import certified_reach

    argv = ["tune", "--pareto", "accuracy,reach", "--points", "3", "--steps", "2", "--ics", "2", "--test-ics", "2"]
    assert main([*argv, "--horizon", "1.0", "--out", str(tmp_path)]) == 0, capsys.readouterr().err
    r = json.loads((tmp_path / "pareto.json").read_text())
    front = r["pareto"]
    assert len(front["points"]) == 3 and (tmp_path / "pareto.png").stat().st_size > 10_000
    exp = ij.Experiment()
    test = initial_states(SYS, RandomStarts(tn.TRAINING_RANGES, n=2, seed=1, relative=True).points(exp))
    n = ij.sample_count(1.0, exp.sample_period)
    for pt in front["points"]:
        assert sum(pt["weights"].values()) == pytest.approx(1.0)
        g = ij.Gains(**pt["gains"])
        assert tn.satisfies(RIG, g, tn.GainConstraints())
        acc = tn.cost_report(SYS.replace(gains=g), exp, test, n, tn.CostWeights(u=0.0))["mean_cost"]
        assert pt["accuracy"] == pytest.approx(acc, rel=1e-9)
        assert pt["reach"] == pytest.approx(float(certified_reach(SYS.replace(gains=g), exp).area), rel=1e-9)
    first, last = front["points"][0], front["points"][-1]  # mostly accuracy, mostly reach
    assert last["reach"] > first["reach"] and last["accuracy"] > first["accuracy"]
    init = front["initial"]
    beats = [
        i for i, pt in enumerate(front["points"]) if pt["accuracy"] <= init["accuracy"] and pt["reach"] >= init["reach"]
    ]
    assert front["dominating_points"] == beats and front["initial_dominated"] == bool(beats)
    assert "Table I gains dominated" in capsys.readouterr().out


@pytest.mark.parametrize(
    "argv, words",
    [
        (["tune", "--fix", "k9", "--out", "o"], "unknown gain"),
        (["tune", "--box", "q1=1:0", "--out", "o"], "LO <= HI"),
        (["tune", "--box", "q1=0:1:3", "--out", "o"], "needs 2 values"),
        (["tune", "--steps", "0", "--out", "o"], "whole number"),
        (["tune", "--pareto", "accuracy", "--out", "o"], "2 or 3 objectives"),
        (["tune", "--pareto", "accuracy,speed", "--out", "o"], "unknown objective"),
        (["tune", "--pareto", "accuracy,reach", "--robust", "--out", "o"], "does not combine with --robust"),
        (["tune", "--robust", "--spread", "0", "--out", "o"], "needs a --spread, a --rig-spread"),
        (["tune", "--draw-noise", "1e-3", "--out", "o"], "add --robust"),
        (["tune", "--sampled-reach-weight", "1", "--mode", "continuous", "--out", "o"], "needs the sampled twin"),
        (["tune", "--pareto", "accuracy,reach", "--sampled-reach-weight", "1", "--out", "o"], "does not combine"),
        (["tune", "--robust", "--draw-jitter", "1.5", "--out", "o"], "fraction in [0, 1)"),
        (
            ["tune", "--robust", "--draw-noise", "1e-3", "--noise-arm", "2e-3", "--out", "o"],
            "below the experiment's own",
        ),
        (["tune", "--aggregate", "cvar", "--cvar-alpha", "2", "--out", "o"], "--cvar-alpha must be in (0, 1]"),
        (["tune", "--tune-cutoff", "--out", "o"], "--tune-cutoff needs --velocity filtered"),
    ],
)
def test_tune_cli_bad_input(argv, words, capsys, tmp_path, monkeypatch):
    monkeypatch.chdir(tmp_path)
    rc = main(argv)
    err = capsys.readouterr().err
    assert rc != 0 and words in err and len(err.strip().splitlines()) == 1


@pytest.mark.slow
def test_robust_tuning_lowers_held_out_cost_and_survives_friction_and_rig_errors():
    """Trained on three plant draws (nominal; friction ×0.8 with every a_i ×0.9; friction ×1.2 with
    every a_i ×1.1), from the paper's gains: >= 30 % lower cost on held-out starts in the sampled
    twin, and still lower than the paper's gains on plants it was not trained on: each friction
    parameter off on its own, all three off in directions of their own, and rig masses and inertias
    off one or two at a time (the controller keeps the nominal rig). Over those rigs the tuned cost
    moves by under 5 %."""
    exp = ij.Experiment()
    train = starts_in_box(SYS, exp, 8, 0)
    test = starts_in_box(SYS, exp, 16, 1)
    settings = tn.TuneSettings(
        steps=8, learning_rate=0.05, horizon=5.0, robust_spread=(0.2, 0.2, 0.2), robust_rig_spread=0.1
    )
    res = tn.tune(SYS, exp.replace(substeps=5), train, settings, progress=lambda m: None)
    n = 2000
    for h in res.history:
        assert tn.satisfies(RIG, ij.Gains(**{k: h[k] for k in ij.GAIN_NAMES}), settings.constraints)

    def held_out(g, scale, rig_scale=None):
        fr = ij.Dahl(sigma0=2764.0 * scale[0], fc=0.745 * scale[1], fv=0.144 * scale[2])
        rig = RIG.replace(**{k: getattr(RIG, k) * v for k, v in (rig_scale or {}).items()})
        s = ij.System(rig=rig, friction=fr, gains=g, model_friction=ij.Dahl(), model_rig=RIG)
        return tn.cost_report(s, exp, test, n)["mean_cost"]

    base, tuned = held_out(res.initial, (1, 1, 1)), held_out(res.tuned, (1, 1, 1))
    assert tuned <= 0.7 * base, (base, tuned)
    for scale in ((0.7, 1, 1), (1, 1.15, 1), (1, 1, 0.75), (1.1, 0.85, 1.25)):
        assert held_out(res.tuned, scale) < held_out(res.initial, scale), scale
    for rig_scale in ({"m2": 1.08}, {"m2": 0.92}, {"I1": 1.1, "m1": 0.9}, {"I2": 0.9, "m2": 1.05}):
        off = held_out(res.tuned, (1, 1, 1), rig_scale)
        assert off < held_out(res.initial, (1, 1, 1), rig_scale), rig_scale
        assert abs(off / tuned - 1) < 0.05, (rig_scale, off, tuned)


def test_worst_draw_aggregate_is_at_least_the_mean():
    exp = ij.Experiment(substeps=5)
    starts = starts_in_box(SYS, exp, 3, 4)
    draws = tn.friction_draws(SYS.friction, (0.3, 0.3, 0.3), 3)
    mean = float(tn.batch_cost(SYS, exp, starts, 100, frictions=draws, aggregate="mean"))
    worst = float(tn.batch_cost(SYS, exp, starts, 100, frictions=draws, aggregate="max"))
    per_draw, _ = tn.rollout_costs(SYS, exp, starts, 100, frictions=draws)
    means = np.mean(np.asarray(per_draw), axis=1)
    assert worst == pytest.approx(float(means.max()), rel=1e-12) and mean == pytest.approx(float(means.mean()))
    assert means.min() < mean < worst
    # CVaR: the mean of the worst ceil(alpha K) draws; alpha = 1 is the mean, a small alpha the worst
    cvar = float(tn.batch_cost(SYS, exp, starts, 100, frictions=draws, aggregate="cvar", cvar_alpha=0.5))
    assert cvar == pytest.approx(float(np.sort(means)[-2:].mean()), rel=1e-12) and mean < cvar < worst
    for alpha, expect in ((1.0, means.mean()), (0.1, means.max())):
        got = float(tn.batch_cost(SYS, exp, starts, 100, frictions=draws, aggregate="cvar", cvar_alpha=alpha))
        assert got == pytest.approx(float(expect), rel=1e-12)
    with pytest.raises(ValueError, match="aggregate"):
        tn.batch_cost(SYS, exp, starts, 100, frictions=draws, aggregate="median")
    with pytest.raises(ValueError, match="cvar_alpha"):
        tn.batch_cost(SYS, exp, starts, 100, frictions=draws, aggregate="cvar", cvar_alpha=0.0)


@pytest.mark.slow
def test_tune_cli_robust_worst_case_continuous_with_halfwidth(tmp_path, capsys):
    """The options no other test runs: --robust --aggregate max, --mode continuous, --halfwidth,
    --rig-spread, --reach-weight. The reach term makes the certified (q2, q̇2) area of L_V(c*) grow
    from the paper's gains, iteration by iteration in history.csv; result.json's certified level is
    lyapunov_estimate's for each gain set."""
    from idapbc_jax.certificate import lyapunov_estimate

    argv = ["tune", "--steps", "2", "--ics", "2", "--test-ics", "2", "--horizon", "0.5", "--robust", "--draws", "3"]
    argv += ["--rig-spread", "0.1", "--reach-weight", "2"]
    argv += ["--aggregate", "max", "--mode", "continuous", "--halfwidth", "25deg", "--out", str(tmp_path)]
    assert main(argv) == 0, capsys.readouterr().err
    r = json.loads((tmp_path / "result.json").read_text())
    assert r["settings"]["aggregate"] == "max" and r["settings"]["mode"] == "continuous"
    assert r["settings"]["halfwidth"] == pytest.approx(math.radians(25))
    tuned = ij.Gains(**r["gains"]["tuned"])
    assert ij.admissible_q2_halfwidth(RIG, tuned) >= math.radians(25)  # Md > 0 on the asked half-width
    hp = r["cost"]["held_out_plants"]
    assert hp["draws"] == len(hp["tuned"]["per_draw"]) == 8 and hp["rig_spread"] == 0.1
    for label in ("initial", "tuned"):
        assert hp[label]["worst"] == pytest.approx(max(hp[label]["per_draw"]))
        assert hp[label]["worst_over_nominal"] == pytest.approx(hp[label]["worst"] / hp[label]["nominal"])
    # the held-out plants are not the training draws (nominal, all -spread, all +spread) ...
    fr = tn.friction_draws(ij.Dahl(), (0.2,) * 3, 11, seed=2)
    assert not np.isin(np.asarray(fr.fc)[3:], [0.745, 0.745 * 0.8, 0.745 * 1.2]).any()
    # ... and each is a plant other than the nominal: the initial gains' costs differ from draw to draw
    assert np.ptp(hp["initial"]["per_draw"]) > 1e-6
    out = capsys.readouterr().out
    assert "held-out cost over 8 plants not trained on" in out and "certified L_V(c*)" in out
    c = r["certified"]
    for label in ("initial", "tuned"):
        est = lyapunov_estimate(ij.System(gains=ij.Gains(**r["gains"][label])), ij.Experiment())
        assert c[label]["level"] == pytest.approx(est.level, rel=1e-9)
    with open(tmp_path / "history.csv") as f:
        areas = [float(row["certified_area"]) for row in csv.DictReader(f)]
    assert areas[0] == pytest.approx(c["initial"]["area"]) and r["settings"]["reach_weight"] == 2.0


def test_tune_cli_robust_over_sensor_noise_and_jitter(tmp_path, capsys):
    """--robust --draw-noise --draw-jitter (the friction and rig nominal): training runs over the
    drawn sensors, and the 8 held-out draws are new levels with a noise of their own; each held-out
    cost is that of a rollout of its experiment by hand (ideal encoders, so no rounding amplifies
    the order of XLA's sums), and every draw moves the cost of the Table I gains."""
    argv = ["tune", "--steps", "1", "--ics", "2", "--test-ics", "3", "--horizon", "1", "--robust", "--spread", "0"]
    argv += ["--draw-noise", "3e-4,6e-4", "--draw-jitter", "0.2", "--counts-arm", "0", "--counts-pendulum", "0"]
    argv += ["--w-failure", "0"]  # 1 s: the accuracy and effort terms, which the noise raises
    assert main([*argv, "--out", str(tmp_path)]) == 0, capsys.readouterr().err
    r = json.loads((tmp_path / "result.json").read_text())
    assert r["settings"]["draw_noise"] == [3e-4, 6e-4] and r["settings"]["draw_jitter"] == 0.2
    assert any("--horizon 1 s is shorter" in w for w in r["warnings"])  # in the file as on stderr
    hp = r["cost"]["held_out_plants"]
    lv = np.array([hp["sensors"][k] for k in ("noise_arm", "noise_pendulum", "sample_jitter")]).T
    assert lv.shape == (8, 3) and np.all(lv >= 0) and np.all(lv <= [3e-4, 6e-4, 0.2])
    assert not np.isclose(lv, [3e-4, 6e-4, 0.2]).all(axis=1).any()  # not the training's heavy corner
    assert hp["noise_seed"] == r["provenance"]["seeds"]["held_out_noise"] == 3
    exp = ij.Experiment(counts_arm=None, counts_pendulum=None)
    test = initial_states(SYS, RandomStarts(tn.TRAINING_RANGES, n=3, seed=1, relative=True).points(exp))
    for i in (0, 5):
        e = exp.replace(noise_arm=lv[i, 0], noise_pendulum=lv[i, 1], sample_jitter=lv[i, 2])
        w = tn.CostWeights(failure=0.0)
        by_hand = tn.cost_report(SYS, e, test, 400, w, key=jax.random.PRNGKey(3))["mean_cost"]
        assert hp["initial"]["per_draw"][i] == pytest.approx(by_hand, rel=1e-8)
    # every draw moves the cost (either way: a little noise dithers the friction, and lowers it here)
    assert np.abs(np.array(hp["initial"]["per_draw"]) / hp["initial"]["nominal"] - 1).min() > 1e-3
    assert "held-out cost over 8 plants not trained on" in capsys.readouterr().out


def test_tune_cli_sampled_reach_term_and_its_held_out_sweep(tmp_path, capsys):
    """--sampled-reach-weight: history.csv carries the smooth reach S of every iterate, the first
    the library's sampled_reach at the initial gains on the training twin (5 sub-steps, dithered
    encoders of key seed folded with 2, reach starts of seed + 4); result.json's held-out converged
    fractions are the DoA sweep's on the reach box's starts of seed + 5."""
    from idapbc_jax.doa import SweepFidelity, sweep

    argv = ["tune", "--steps", "1", "--ics", "2", "--test-ics", "2", "--horizon", "1", "--w-failure", "0"]
    argv += ["--sampled-reach-weight", "5", "--reach-ics", "4", "--reach-horizon", "1.5", "--reach-test-ics", "16"]
    assert main([*argv, "--out", str(tmp_path)]) == 0, capsys.readouterr().err
    r = json.loads((tmp_path / "result.json").read_text())
    with open(tmp_path / "history.csv") as f:
        smooth = [float(row["sampled_reach"]) for row in csv.DictReader(f)]
    exp = ij.Experiment()
    reach = initial_states(SYS, RandomStarts(tn.REACH_RANGES, n=4, seed=4, relative=True).points(exp))
    train = exp.replace(substeps=5, quantization="dither")
    s0, _ = tn.sampled_reach(SYS, train, reach, 600, key=jax.random.fold_in(jax.random.PRNGKey(0), 2))
    assert len(smooth) == 2 and smooth[0] == pytest.approx(float(s0), rel=1e-9) and 0 < smooth[0] < 1
    sr = r["sampled_reach"]
    held = RandomStarts(tn.REACH_RANGES, n=16, seed=5, relative=True).points(exp)
    for label in ("initial", "tuned"):
        v = sweep(SYS.replace(gains=ij.Gains(**r["gains"][label])), SweepFidelity().apply(exp), held, 8.0)
        assert sr[label]["converged_fraction"] == pytest.approx(float(np.mean(v.converged)))
        lo, hi = sr[label]["ci95"]
        assert lo <= sr[label]["converged_fraction"] <= hi
    assert r["provenance"]["seeds"]["reach_starts"] == 4 and r["provenance"]["seeds"]["held_out_reach_starts"] == 5
    assert r["settings"]["reach_box"] == {k: list(v) for k, v in tn.REACH_RANGES.items()}
    assert "held-out starts of the reach box" in capsys.readouterr().out


@pytest.mark.slow
def test_sampled_reach_term_enlarges_the_held_out_domain_of_attraction():
    """Tuned with the sampled-reach term on 128 wide-box starts, the gains converge from more of 512
    held-out starts of that box (DoA sweep, 8 s) than the paper's: the Wilson intervals do not
    overlap, and of the starts where the two verdicts differ the tuned gains win most (a sign test
    at 1e-3); the tracking cost on held-out starts of the small box stays below the paper's."""
    from idapbc_jax.doa import SweepFidelity, sweep, wilson_interval

    exp = ij.Experiment()
    train = starts_in_box(SYS, exp, 8, 0)
    reach = initial_states(SYS, RandomStarts(tn.REACH_RANGES, n=128, seed=4, relative=True).points(exp))
    settings = tn.TuneSettings(steps=10, sampled_reach_weight=5.0)
    res = tn.tune(SYS, exp.replace(substeps=5), train, settings, progress=lambda m: None, reach_starts=reach)
    assert all(0 < h["sampled_reach"] < 1 for h in res.history)
    held = RandomStarts(tn.REACH_RANGES, n=512, seed=9, relative=True).points(exp)
    ci, conv = {}, {}
    for label, g in (("initial", res.initial), ("tuned", res.tuned)):
        conv[label] = np.asarray(sweep(SYS.replace(gains=g), SweepFidelity().apply(exp), held, 8.0).converged)
        ci[label] = wilson_interval(int(conv[label].sum()), 512)
    assert ci["tuned"][0] > ci["initial"][1], ci
    wins, losses = int(np.sum(conv["tuned"] & ~conv["initial"])), int(np.sum(conv["initial"] & ~conv["tuned"]))
    p = sum(math.comb(wins + losses, j) for j in range(wins, wins + losses + 1)) / 2 ** (wins + losses)
    assert p < 1e-3, (wins, losses, p)
    test = starts_in_box(SYS, exp, 16, 1)
    costs = {
        k: tn.cost_report(SYS.replace(gains=g), exp, test, 2000)["mean_cost"]
        for k, g in (("i", res.initial), ("t", res.tuned))
    }
    assert costs["t"] < costs["i"], costs


def test_reach_weight_enlarges_the_certified_estimate():
    """With the reach term dominant, the certified (q2, q̇2) area of L_V(c*) grows step by step from
    the paper's gains; without it, the history does not carry it."""
    from idapbc_jax.certificate import certified_reach

    exp = ij.Experiment(substeps=2)
    starts = starts_in_box(SYS, exp, 1, 0)
    res = tn.tune(SYS, exp, starts, tn.TuneSettings(steps=3, horizon=0.5, reach_weight=5.0), progress=lambda m: None)
    areas = [h["certified_area"] for h in res.history]
    assert areas[0] == pytest.approx(float(certified_reach(SYS, exp).area))
    assert np.all(np.diff(areas) > 0) and areas[-1] > 1.02 * areas[0], areas
    with pytest.raises(ValueError, match="reach_weight"):
        tn.tune(SYS, exp, starts, tn.TuneSettings(reach_weight=-1))
