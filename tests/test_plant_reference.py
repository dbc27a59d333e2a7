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
    """A rig with every dimension drawn log-uniformly over a decade around Table I, and a damped
    pendulum joint (b2 over two decades about the paper rig's b2 for ζ = 0.04, 0.0074 N m s/rad)."""
    t = ij.Rig()
    return ij.Rig(
        **{k: float(getattr(t, k) * 10 ** rng.uniform(-0.5, 0.5)) for k in ("l1", "m1", "lc1", "I1", "l2", "m2", "I2")},
        lc2=float(t.lc2 * 10 ** rng.uniform(-0.5, 0.0)),
        g=9.81,
        b2=float(0.0074 * 10 ** rng.uniform(-1, 1)),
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


def _peaks(t, x):
    i = np.flatnonzero((x[1:-1] > x[:-2]) & (x[1:-1] >= x[2:])) + 1
    return t[i], x[i]


@pytest.mark.parametrize("integrator", ["etdrk4", "midpoint", "semi-implicit"])
def test_a_damped_pendulums_free_swing_decays_at_its_damping_ratio(integrator):
    """The arm made so heavy that it stays put, the pendulum swung 0.05 rad from hanging: its
    peaks decay by the logarithmic decrement of ζ = b2 / (2 √(a2 a4)) (the closed form of a
    damped oscillator, I2 + m2 lc2² its inertia, m2 g lc2 its stiffness), in each plant step."""
    zeta = 0.05
    heavy = ij.Rig(I1=1e3)
    a2, a4 = heavy.I2 + heavy.m2 * heavy.lc2**2, heavy.m2 * heavy.g * heavy.lc2  # eq. 28, written out
    rig = heavy.replace(b2=zeta * 2 * math.sqrt(a2 * a4))
    assert float(rig.pendulum_damping_ratio) == pytest.approx(zeta, rel=1e-12)
    system = ij.System(rig=rig, friction=ij.Dahl(fv=0.0))
    exp = ij.Experiment(integrator=integrator, substeps=10)
    x0 = ij.initial_state(rig, 0.0, 0.05)
    n = 2000
    from idapbc_jax._twin import plant_sample_step

    def step(y, _):
        y = plant_sample_step(system, exp, y, jnp.asarray(0.0))
        return y, y[1]

    import jax

    _, q2 = jax.lax.scan(step, x0[:5], None, length=n)
    t = np.arange(1, n + 1) * exp.sample_period
    tp, xp = _peaks(t, np.asarray(q2))
    delta = np.log(xp[:-1] / xp[1:]).mean()
    measured = delta / math.sqrt(4 * math.pi**2 + delta**2)
    assert measured == pytest.approx(zeta, rel=0.02), (integrator, measured)
    wd = 2 * math.pi / np.diff(tp).mean()  # and the damped frequency of the same oscillator
    assert wd == pytest.approx(math.sqrt(a4 / a2) * math.sqrt(1 - zeta**2), rel=0.01)
