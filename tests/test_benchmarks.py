"""The benchmark's numba model is the same model as the JAX twin (so its timings compare like with like)."""

import math
import sys

import jax
import jax.numpy as jnp
import numpy as np
import pytest
from conftest import REPO

import idapbc_jax as ij

sys.path.insert(0, str(REPO))
nm = pytest.importorskip("benchmarks.numba_model")


@pytest.mark.slow
def test_numba_model_matches_rollout_sampled():
    system, exp = ij.System(), ij.Experiment()
    rng = np.random.default_rng(4)
    starts = [
        (exp.qd1 + rng.uniform(-0.5, 0.5), math.pi + rng.uniform(-0.4, 0.4), rng.uniform(-1, 1), rng.uniform(-2, 2))
        for _ in range(6)
    ]
    x0 = np.stack([np.asarray(ij.initial_state(system.rig, *s, 1e-4, -5e-5)) for s in starts])
    got = nm.rollout_batch(nm.pack(system, exp), x0, 40, exp.substeps)
    ref = jax.vmap(lambda x: ij.rollout_sampled(system, exp, x, 40).x_final)(jnp.asarray(x0))
    np.testing.assert_allclose(got, np.asarray(ref), rtol=1e-9, atol=1e-12)
    # and with other gains and friction (the parameter vector is read, not baked in)
    other = ij.System(friction=ij.Dahl(sigma0=1500.0, fc=0.5, fv=0.3), gains=ij.Gains(kv=8.0, kp=0.3))
    got = nm.rollout_batch(nm.pack(other, exp), x0, 40, exp.substeps)
    ref = jax.vmap(lambda x: ij.rollout_sampled(other, exp, x, 40).x_final)(jnp.asarray(x0))
    np.testing.assert_allclose(got, np.asarray(ref), rtol=1e-9, atol=1e-12)
