"""A second engine: the Furuta pendulum written as MJCF and solved by MuJoCo (a test extra), against
the package's inertia matrix and its equations of motion, for Table I and random rigs."""

import jax
import jax.numpy as jnp
import numpy as np
import pytest

import idapbc_jax as ij
from idapbc_jax import dynamics

mujoco = pytest.importorskip("mujoco")

MJCF = """
<mujoco>
  <option gravity="0 0 -{g}"/>
  <worldbody>
    <body name="arm">
      <joint name="q1" type="hinge" axis="0 0 1"/>
      <inertial pos="{lc1} 0 0" mass="{m1}" diaginertia="{I1} {I1} {I1}"/>
      <body name="pendulum" pos="{l1} 0 0">
        <joint name="q2" type="hinge" axis="1 0 0"/>
        <inertial pos="0 0 -{lc2}" mass="{m2}" diaginertia="{I2} {I2} 1e-12"/>
      </body>
    </body>
  </worldbody>
</mujoco>
"""
# q2 = 0 hangs down: the pendulum's centre of mass is below the arm's tip; the swing axis is the
# arm's own axis; the pendulum is slender (no inertia about its length), as in eq. (26).


def model(rig):
    return mujoco.MjModel.from_xml_string(
        MJCF.format(**{k: float(getattr(rig, k)) for k in ("g", "l1", "m1", "lc1", "I1", "m2", "lc2", "I2")})
    )


def package_bias(rig, q, dq):
    """c(q, q̇) of M q̈ + c = τ from the package's Hamiltonian vector field (no friction, no input)."""
    p = dynamics.inertia_matrix(rig, q) @ dq
    y = jnp.concatenate([q, p, jnp.zeros(1)])
    rate = dynamics.plant_rate(rig, ij.Dahl(fv=0.0), y, jnp.asarray(0.0))
    _, ddq = jax.jvp(lambda yy: ij.velocities(rig, yy[:2], yy[2:4]), (y,), (rate,))
    return -(dynamics.inertia_matrix(rig, q) @ ddq)


@pytest.mark.parametrize("seed", range(4))
def test_mass_matrix_and_bias_forces_match_mujoco(seed):
    rng = np.random.default_rng(seed)
    t = ij.Rig()
    rig = (
        t
        if seed == 0
        else ij.Rig(
            **{
                k: float(getattr(t, k) * 10 ** rng.uniform(-0.5, 0.5))
                for k in ("l1", "m1", "lc1", "I1", "m2", "lc2", "I2")
            }
        )
    )
    m = model(rig)
    d = mujoco.MjData(m)
    for _ in range(10):
        q = rng.uniform([-np.pi, 0.0], [np.pi, 2 * np.pi])
        dq = rng.normal(scale=2.0, size=2)
        d.qpos[:], d.qvel[:] = q, dq
        mujoco.mj_forward(m, d)
        full = np.zeros((2, 2))
        try:  # MuJoCo 4 takes the data; 3 took its sparse qM
            mujoco.mj_fullM(m, d, full)
        except TypeError:
            mujoco.mj_fullM(m, full, d.qM)
        np.testing.assert_allclose(
            np.asarray(dynamics.inertia_matrix(rig, jnp.asarray(q))), full, rtol=1e-9, atol=1e-12
        )
        bias = np.asarray(package_bias(rig, jnp.asarray(q), jnp.asarray(dq)))
        np.testing.assert_allclose(bias, d.qfrc_bias, rtol=1e-8, atol=1e-10 * np.abs(d.qfrc_bias).max())
