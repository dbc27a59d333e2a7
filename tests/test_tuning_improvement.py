"""Gain tuning: the improvement it must show on held-out starts and plants."""

import math

import numpy as np
import pytest
from test_tuning import RIG, SYS, starts_in_box

import idapbc_jax as ij
import tuning as tn
from idapbc_jax.doa import RandomStarts, initial_states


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
        optimiser=tn.OptimiserSettings(steps=8, learning_rate=0.05),
        objective=tn.ObjectiveSettings(horizon=5.0),
        robustness=tn.Robustness(tn.PlantSpread(friction=(0.2, 0.2, 0.2), rig=0.1)),
    )
    res = tn.tune(SYS, exp, train, settings, progress=lambda m: None)  # trained in tuning.TRAINING_SCHEME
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
    settings = tn.TuneSettings(
        optimiser=tn.OptimiserSettings(steps=10), objective=tn.ObjectiveSettings(sampled_reach_weight=5.0)
    )
    res = tn.tune(SYS, exp, train, settings, progress=lambda m: None, reach_starts=reach)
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
