"""Hd_total and its derivative (eqs. 17, 21)."""

import math

import jax
import jax.numpy as jnp
import numpy as np

import idapbc_jax as ij
from idapbc_jax import Experiment, System, certificate

SYS = System()
EXP = Experiment(saturate=False)


def random_states(n, seed=0):
    rng = np.random.default_rng(seed)
    half = ij.admissibility(SYS.rig, SYS.gains).interval[1] - math.pi
    zmax = SYS.friction.fc / SYS.friction.sigma0
    x = np.stack(
        [
            rng.uniform(-3, 1, n),
            math.pi + rng.uniform(-half, half, n),
            rng.normal(scale=0.05, size=n),
            rng.normal(scale=0.02, size=n),
            rng.uniform(-zmax, zmax, n),
            rng.uniform(-zmax, zmax, n),
        ],
        axis=1,
    )
    return jnp.asarray(x)


def test_rate_equals_closed_form():
    xs = random_states(300)
    auto = jax.vmap(lambda x: ij.hd_total_rate(SYS, EXP, x))(xs)
    closed = jax.vmap(lambda x: certificate.hd_total_rate_closed_form(SYS, EXP, x))(xs)
    scale = np.maximum(np.abs(np.asarray(closed)), 1.0)
    assert (np.abs(np.asarray(auto - closed)) / scale).max() < 1e-9
    assert np.all(np.asarray(auto) <= 1e-12)  # the rate of the implemented loop, by autodiff


def test_rate_differs_without_compensation():
    """A check that could fail: without u_fric the identity does not hold."""
    xs = random_states(50, seed=1)
    exp = EXP.replace(compensation=False)
    auto = jax.vmap(lambda x: ij.hd_total_rate(SYS, exp, x))(xs)
    closed = jax.vmap(lambda x: certificate.hd_total_rate_closed_form(SYS, exp, x))(xs)
    assert np.abs(np.asarray(auto - closed)).max() > 1e-3


def test_hd_total_never_increases_along_trajectories():
    starts = [(0.0, math.pi - 0.2, 0.0, 0.0), (-1.0, math.pi - 0.1, -2.0, 0.5), (0.3, math.pi + 0.15, 0.5, -0.5)]
    for s in starts:
        x0 = ij.initial_state(SYS.rig, *s)
        ro = jax.jit(ij.rollout_continuous, static_argnums=(3,))(SYS, EXP, x0, 3000)
        hd = np.asarray(jax.vmap(lambda x: ij.hd_total(SYS, EXP, x))(ro.x))
        inc = np.diff(hd)
        assert inc.max() <= 1e-10 * hd[0], inc.max()
        assert hd[-1] < 0.05 * hd[0]
        # and the decrease is the integral of the closed-form rate (trapezoid, 1 ms)
        rate = np.asarray(jax.vmap(lambda x: certificate.hd_total_rate_closed_form(SYS, EXP, x))(ro.x))
        integral = np.concatenate([[0.0], np.cumsum(0.5 * (rate[1:] + rate[:-1]) * 1e-3)])
        assert np.abs(hd - hd[0] - integral).max() < 2e-3 * hd[0]


def test_equilibrium_is_zero():
    x = jnp.array([EXP.qd1, math.pi, 0.0, 0.0, 1e-4, 1e-4])
    assert abs(float(ij.hd_total(SYS, EXP, x))) < 1e-15
