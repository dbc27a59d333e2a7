"""The package's plant against the Furuta pendulum derived from its kinematics (tests/reference.py),
at random states and for random rigs over a decade of every parameter."""

import math

import jax.numpy as jnp
import numpy as np
import pytest
from reference import mass_matrix, plant_rate, potential

import idapbc_jax as ij
from idapbc_jax import dynamics


def random_rig(rng):
    """A rig with every dimension drawn log-uniformly over a decade around Table I."""
    t = ij.Rig()
    return ij.Rig(
        **{k: float(getattr(t, k) * 10 ** rng.uniform(-0.5, 0.5)) for k in ("l1", "m1", "lc1", "I1", "l2", "m2", "I2")},
        lc2=float(t.lc2 * 10 ** rng.uniform(-0.5, 0.0)),
        g=9.81,
    )


@pytest.mark.parametrize("seed", range(6))
def test_inertia_potential_and_vector_field_match_the_kinematic_derivation(seed):
    rng = np.random.default_rng(seed)
    rig = ij.Rig() if seed == 0 else random_rig(rng)
    friction = ij.Dahl(
        sigma0=float(10 ** rng.uniform(2, 4)), fc=float(10 ** rng.uniform(-1, 0.5)), fv=float(rng.uniform(0, 0.5))
    )
    for _ in range(10):
        q = np.array([rng.uniform(-math.pi, math.pi), rng.uniform(0, 2 * math.pi)])
        np.testing.assert_allclose(
            np.asarray(dynamics.inertia_matrix(rig, jnp.asarray(q))), mass_matrix(rig, q), rtol=1e-7, atol=1e-10
        )
        # V up to a constant (the arm's centre of mass stays at one height)
        q0 = np.array([0.0, 0.0])
        dv = float(dynamics.potential_energy(rig, jnp.asarray(q)) - dynamics.potential_energy(rig, jnp.asarray(q0)))
        assert dv == pytest.approx(potential(rig, q) - potential(rig, q0), rel=1e-9, abs=1e-12)
        y = np.concatenate([q, rng.normal(scale=0.05, size=2), [rng.uniform(-1, 1) * friction.fc / friction.sigma0]])
        u = rng.uniform(-2, 2)
        got = np.asarray(dynamics.plant_rate(rig, friction, jnp.asarray(y), jnp.asarray(u)))
        ref = plant_rate(rig, friction, y, u)
        np.testing.assert_allclose(got, ref, rtol=1e-6, atol=1e-7 * np.abs(ref).max())
