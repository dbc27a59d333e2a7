import dataclasses
import math

import jax
import jax.numpy as jnp
import pytest

from idapbc_jax import Dahl, Experiment, Gains, ParameterError, Rig, System


def test_defaults_are_the_papers_values():
    rig, fr, g = Rig(), Dahl(), Gains()
    assert (rig.l1, rig.m1, rig.lc1, rig.I1) == (0.252, 1.636, 0.019, 0.0075)
    assert (rig.l2, rig.m2, rig.lc2, rig.I2) == (0.366, 0.336, 0.177, 0.004)
    assert (fr.sigma0, fr.fc, fr.fv) == (2764.0, 0.745, 0.144)
    assert (g.k1, g.k2, g.k3, g.kp, g.kv) == (0.7, 0.7, 0.2, 0.2, 15.0)
    e = Experiment()
    assert e.qd1 == pytest.approx(-math.pi / 2) and e.sample_period == 2.5e-3 and e.torque_limit == 4.0


def test_inertia_constants_eq28():
    rig = Rig()
    assert rig.a1 == pytest.approx(0.0075 + 1.636 * 0.019**2 + 0.336 * 0.252**2, rel=1e-15)
    assert rig.a2 == pytest.approx(0.004 + 0.336 * 0.177**2, rel=1e-15)
    assert rig.a3 == pytest.approx(0.336 * 0.252 * 0.177, rel=1e-15)
    assert rig.a4 == pytest.approx(0.336 * 9.81 * 0.177, rel=1e-15)
    # the paper prints a3/a2 = 1.03
    assert rig.a3 / rig.a2 == pytest.approx(1.03, abs=0.005)


@pytest.mark.parametrize(
    "make, name",
    [
        (lambda: Dahl(sigma0=-1.0), "sigma0"),
        (lambda: Dahl(fc=0.0), "fc"),
        (lambda: Dahl(fv=float("nan")), "fv"),
        (lambda: Gains(kv=0.0), "kv"),
        (lambda: Gains(k1=-0.7), "k1"),
        (lambda: Rig(m2=-1.0), "m2"),
        (lambda: Experiment(sample_period=0.0), "sample_period"),
        (lambda: Experiment(substeps=0), "substeps"),
        (lambda: Experiment(counts_arm=1), "counts_arm"),
        (lambda: Experiment(velocity_estimator="magic"), "velocity_estimator"),
        (lambda: Experiment(observer="rk4"), "observer"),
        (lambda: Experiment(torque_limit=-4.0), "torque_limit"),
    ],
)
def test_bad_values_rejected_with_their_name(make, name):
    with pytest.raises(ParameterError, match=name):
        make()


def test_leaves_and_static_fields():
    sysm = System()
    leaves = jax.tree_util.tree_leaves(sysm)
    assert len(leaves) == 10 + 3 + 5  # rig (b2 too), friction, gains
    exp = Experiment()
    exp_leaves = jax.tree_util.tree_leaves(exp)
    assert len(exp_leaves) == 5  # qd1, torque_limit, noise_arm, noise_pendulum, sample_jitter
    # the filtered velocity estimator's corner is a leaf of its estimator
    filtered = Experiment(velocity_estimator="filtered")
    assert len(jax.tree_util.tree_leaves(filtered)) == 6
    moved = filtered.replace(velocity_estimator=filtered.velocity_estimator.replace(cutoff=50.0))
    assert jax.tree_util.tree_structure(moved) == jax.tree_util.tree_structure(filtered)
    # structural choices are static: different substeps -> different treedef
    assert jax.tree_util.tree_structure(exp) != jax.tree_util.tree_structure(exp.replace(substeps=3))


def test_frozen_and_replace():
    g = Gains()
    with pytest.raises(dataclasses.FrozenInstanceError):
        g.k1 = 1.0
    assert g.replace(k3=0.3).k3 == 0.3
    with pytest.raises(ParameterError):
        g.replace(k3=-1.0)


def test_traced_leaves_pass_through_validation():
    # inside jit the leaves are tracers; construction must not try to validate them
    @jax.jit
    def f(s):
        return s * Gains(kv=s).kv

    assert float(f(jnp.asarray(2.0))) == 4.0


def test_model_friction_defaults_to_plant():
    s = System()
    assert s.controller_friction is s.friction
    m = Dahl(fc=0.5)
    assert System(model_friction=m).controller_friction is m
