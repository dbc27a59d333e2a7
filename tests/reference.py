"""Independent references: scipy's Radau on the same vector fields, and the Furuta pendulum
derived from its kinematics in numpy."""

import jax
import jax.numpy as jnp
import numpy as np
from scipy.integrate import solve_ivp


def radau(rate, x0, t_eval, rtol=1e-10, atol=1e-13):
    f = jax.jit(rate)
    jac = jax.jit(jax.jacfwd(rate))
    sol = solve_ivp(
        lambda t, x: np.asarray(f(jnp.asarray(x))),
        (float(t_eval[0]), float(t_eval[-1])),
        np.asarray(x0, dtype=float),
        method="Radau",
        rtol=rtol,
        atol=atol,
        jac=lambda t, x: np.asarray(jac(jnp.asarray(x))),
        t_eval=np.asarray(t_eval),
    )
    assert sol.status == 0, sol.message
    return sol.y.T


# ---------------------------------------------------------------------------
# The Furuta pendulum from its kinematics, in numpy, independent of the package's M(q), V(q).
#
# The arm turns about the vertical e_z by q1; the pendulum hangs at the arm's tip and swings by q2
# (0 hanging down, π upright) about the arm's axis e_r = (cos q1, sin q1, 0). With the tangent
# e_t = (-sin q1, cos q1, 0), its centre of mass is at l1 e_r + lc2 (sin q2 e_t − cos q2 e_z); it is
# a slender body: inertia I2 about the swing axis and about the axis normal to it and to its
# length, none about its length. The arm: mass m1 at lc1 along e_r and inertia I1 about e_z.
# Velocities come from central differences of positions and angles, the mass matrix from the
# kinetic energy by polarisation, ∂H/∂q by central differences: nothing is shared with the code.


def _frames(q1):
    er = np.array([np.cos(q1), np.sin(q1), 0.0])
    et = np.array([-np.sin(q1), np.cos(q1), 0.0])
    return er, et, np.array([0.0, 0.0, 1.0])


def _com2(rig, q):
    er, et, ez = _frames(q[0])
    return rig.l1 * er + rig.lc2 * (np.sin(q[1]) * et - np.cos(q[1]) * ez)


def _com1(rig, q):
    return rig.lc1 * _frames(q[0])[0]


def kinetic_energy(rig, q, dq, h=1e-5):
    """T(q, q̇) of the rig [J] from its kinematics (central differences along q̇)."""
    q, dq = np.asarray(q, float), np.asarray(dq, float)
    v1 = (_com1(rig, q + h * dq) - _com1(rig, q - h * dq)) / (2 * h)
    v2 = (_com2(rig, q + h * dq) - _com2(rig, q - h * dq)) / (2 * h)
    er, et, ez = _frames(q[0])
    omega = dq[0] * ez + dq[1] * er  # the pendulum's angular velocity
    w = np.cross(er, np.sin(q[1]) * et - np.cos(q[1]) * ez)  # normal to the swing axis and the length
    t_arm = 0.5 * rig.m1 * v1 @ v1 + 0.5 * rig.I1 * dq[0] ** 2
    t_pend = 0.5 * rig.m2 * v2 @ v2 + 0.5 * rig.I2 * ((omega @ er) ** 2 + (omega @ w) ** 2)
    return t_arm + t_pend


def mass_matrix(rig, q):
    """M(q) with T = ½ q̇ᵀMq̇, by polarisation of the kinetic energy."""
    e = np.eye(2)
    t = [[kinetic_energy(rig, q, e[i] + e[j]) for j in range(2)] for i in range(2)]
    d = [kinetic_energy(rig, q, e[i]) for i in range(2)]
    # T(ei + ej) = ½(Mii + Mjj) + Mij, T(ei) = ½ Mii
    return np.array([[2 * d[i] if i == j else t[i][j] - d[i] - d[j] for j in range(2)] for i in range(2)])


def potential(rig, q):
    """V(q) = g Σ m z [J]: the heights of the two centres of mass."""
    return rig.g * (rig.m1 * _com1(rig, q)[2] + rig.m2 * _com2(rig, q)[2])


def plant_rate(rig, friction, y, u, h=1e-3):
    """(q̇, ṗ, ż) of the plant with Dahl friction at the arm, from H = ½pᵀM⁻¹p + V (eqs. 2-5), and
    the pendulum joint's viscous friction ``rig.b2`` as a generalised force −b2 q̇2 on it."""
    q, p, z = np.asarray(y[:2], float), np.asarray(y[2:4], float), float(y[4])

    def ham(qq):
        return 0.5 * p @ np.linalg.solve(mass_matrix(rig, qq), p) + potential(rig, qq)

    dq = np.linalg.solve(mass_matrix(rig, q), p)

    def d(e, hh):
        return (ham(q + hh * e) - ham(q - hh * e)) / (2 * hh)

    # central differences with two Richardson steps (error ~h⁶), so that the inner differences' rounding stays small
    def richardson(e):  # D(h) -> R1 = (4 D(h/2) - D(h))/3 (error ~h⁴) -> (16 R1(h/2) - R1(h))/15 (~h⁶)
        r1_h = (4 * d(e, h / 2) - d(e, h)) / 3
        r1_h2 = (4 * d(e, h / 4) - d(e, h / 2)) / 3
        return (16 * r1_h2 - r1_h) / 15

    dh = np.array([richardson(e) for e in np.eye(2)])
    f = friction.sigma0 * z + friction.fv * dq[0]
    dz = dq[0] - friction.sigma0 / friction.fc * abs(dq[0]) * z
    b2 = float(getattr(rig, "b2", 0.0))
    return np.array([dq[0], dq[1], -dh[0] + u - f, -dh[1] - b2 * dq[1], dz])
