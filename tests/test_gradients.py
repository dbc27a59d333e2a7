"""jax.grad through batched rollouts against central finite differences (float64)."""

import math

import jax
import jax.numpy as jnp
import numpy as np
import pytest

import idapbc_jax as ij
from idapbc_jax import Experiment, System

SYS = System()
STARTS = jnp.stack(
    [
        ij.initial_state(SYS.rig, 0.1, math.pi - 0.1, 0.5, 0.3),
        ij.initial_state(SYS.rig, -0.2, math.pi + 0.05, 0.8, -0.2),
    ]
)


def loss_continuous(params, exp):
    system, qd1 = params
    e = exp.replace(qd1=qd1)
    ro = jax.vmap(lambda x: ij.rollout_continuous(system, e, x, 30))(STARTS)
    x = ro.x
    return jnp.sum(x[:, -1, 0] ** 2 + 3.0 * x[:, -1, 1] + 10.0 * x[:, -1, 2] + 0.1 * jnp.sum(ro.u**2, axis=1) * 1e-3)


def loss_sampled(params, exp):
    system, qd1 = params
    e = exp.replace(qd1=qd1)
    ro = jax.vmap(lambda x: ij.rollout_sampled(system, e, x, 16))(STARTS)
    x = ro.x_final
    return jnp.sum(x[:, 0] ** 2 + 3.0 * x[:, 1] + 10.0 * x[:, 2] + 1e-3 * jnp.sum(ro.u**2, axis=1))


def finite_differences(f, params, rel=1e-6):
    leaves, tree = jax.tree_util.tree_flatten(params)
    out = []
    for i, v in enumerate(leaves):
        h = rel * max(abs(float(v)), 1e-3)
        up = [jnp.asarray(float(x)) for x in leaves]
        dn = [jnp.asarray(float(x)) for x in leaves]
        up[i] = jnp.asarray(float(v) + h)
        dn[i] = jnp.asarray(float(v) - h)
        fu = f(jax.tree_util.tree_unflatten(tree, up))
        fd = f(jax.tree_util.tree_unflatten(tree, dn))
        out.append((float(fu) - float(fd)) / (2 * h))
    return np.array(out)


@pytest.mark.slow
@pytest.mark.parametrize(
    "loss, exp",
    [
        (loss_continuous, Experiment(saturate=False)),
        # "short smooth case": ideal encoders (quantisation has no derivative), no clipping
        (loss_sampled, Experiment(counts_arm=None, counts_pendulum=None, saturate=False)),
    ],
    ids=["continuous", "sampled"],
)
def test_gradient_wrt_every_parameter_matches_central_differences(loss, exp):
    params = (SYS, jnp.asarray(exp.qd1))
    params = jax.tree_util.tree_map(lambda v: jnp.asarray(float(v)), params)
    f = jax.jit(lambda p: loss(p, exp))
    grad = jax.jit(jax.grad(lambda p: loss(p, exp)))(params)
    g = np.array([float(v) for v in jax.tree_util.tree_leaves(grad)])
    fd = finite_differences(f, params)
    names = [jax.tree_util.keystr(k) for k, _ in jax.tree_util.tree_flatten_with_path(params)[0]]
    assert len(g) == 9 + 3 + 5 + 1  # rig, friction, gains, qd1: all differentiable
    rel = np.abs(g - fd) / np.maximum(np.abs(fd), 1e-6 * np.abs(fd).max())
    bad = {n: (a, b) for n, a, b, r in zip(names, g, fd, rel) if r > 1e-5}
    assert not bad, bad
    assert np.count_nonzero(np.abs(g) > 0) >= 15  # the loss depends on (almost) all of them
