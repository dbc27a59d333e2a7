"""jax.grad through batched rollouts against central finite differences (float64)."""

import math
import warnings

import jax
import jax.numpy as jnp
import numpy as np
import pytest

import idapbc_jax as ij
from idapbc_jax import Experiment, Gains, System
from idapbc_jax.twin import RoundingGradientWarning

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
        h = rel * max(abs(float(v)), 1e-2)  # b2 is 0: a step of 1e-8, not 1e-9 (the rounding of the loss)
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
    assert len(g) == 10 + 3 + 5 + 1  # rig (with the pendulum's b2), friction, gains, qd1: all differentiable
    rel = np.abs(g - fd) / np.maximum(np.abs(fd), 1e-6 * np.abs(fd).max())
    bad = {n: (a, b) for n, a, b, r in zip(names, g, fd, rel) if r > 1e-5}
    assert not bad, bad
    assert np.count_nonzero(np.abs(g) > 0) >= 15  # the loss depends on (almost) all of them


# ---------------------------------------------------------------------------
# the README's gradient: exact on the differentiable twin, not through rounding encoders

README_STARTS = jnp.stack([ij.initial_state(SYS.rig, 0.0, math.pi + d) for d in (-0.2, 0.0, 0.2)])


def readme_cost(system, exp, n=200, key=None):
    """The README's cost: the mean squared q2 error [rad^2] over n samples from three starts."""
    xs = jax.vmap(lambda x: ij.rollout_sampled(system, exp, x, n, key=key).x)(README_STARTS)
    return jnp.mean((xs[..., 1] - jnp.pi) ** 2)


def test_differentiable_twin_changes_only_the_encoders():
    exp = Experiment(noise_arm=1e-4, substeps=10, torque_limit=3.0)
    ideal, dithered = exp.differentiable(), exp.differentiable(dither=True)
    assert ideal == exp.replace(counts_arm=None, counts_pendulum=None)
    assert dithered == exp.replace(quantization="dither")
    assert Experiment(quantization="dither").differentiable().quantization.name == "round"  # nothing left to dither
    with pytest.raises(ValueError, match="PRNG key"):
        ij.rollout_sampled(SYS, dithered, README_STARTS[0], 2)


@pytest.mark.slow
def test_readme_gradient_on_the_differentiable_twin_matches_central_differences():
    """jax.grad of the README's cost on Experiment().differentiable(), every leaf of the System
    against central differences (steps 1e-6 relative: the cost is piecewise smooth, its kinks
    where dq1 or the torque's saturation switch; 0.5 s keeps them apart), no rounding warning."""
    exp = Experiment().differentiable()
    system = jax.tree_util.tree_map(lambda v: jnp.asarray(float(v)), SYS)
    with warnings.catch_warnings():
        warnings.simplefilter("error", RoundingGradientWarning)
        grad = jax.jit(jax.grad(lambda s: readme_cost(s, exp)))(system)
    g = np.array([float(v) for v in jax.tree_util.tree_leaves(grad)])
    fd = finite_differences(jax.jit(lambda s: readme_cost(s, exp)), system)
    names = [jax.tree_util.keystr(k) for k, _ in jax.tree_util.tree_flatten_with_path(system)[0]]
    assert len(g) == 18 and np.count_nonzero(g) >= 15  # rig (b2 too), friction, gains
    rel = np.abs(g - fd) / np.maximum(np.abs(fd), 1e-6 * np.abs(fd).max())
    bad = {n: (a, b) for n, a, b, r in zip(names, g, fd, rel) if r > 1e-4}
    assert not bad, bad


@pytest.mark.slow
def test_gradient_through_rounding_encoders_is_not_the_derivative_and_warns():
    """The claim of Experiment's docstring: on the default rounding encoders the derivative JAX
    traces of the sampled cost in kv (forward mode here: the same rule jax.grad transposes, at a
    quarter of the compile time) disagrees with central differences at every step from 1e-6 to 1e-2
    (relative), by 5 % at the least and by orders of magnitude at small steps, where the
    differentiable twin agrees to 1e-4 at every one of them; and tracing it warns."""
    base = Gains()

    def cost(kv, exp):
        return readme_cost(SYS.replace(gains=base.replace(kv=kv)), exp, n=100)

    def errors(exp):
        f = jax.jit(lambda kv: cost(kv, exp))
        ad = float(jax.jit(lambda kv: jax.jvp(lambda k: cost(k, exp), (kv,), (1.0,))[1])(jnp.asarray(base.kv)))
        steps = base.kv * np.array([1e-6, 1e-4, 1e-3, 1e-2])
        fd = np.array([(float(f(base.kv + h)) - float(f(base.kv - h))) / (2 * h) for h in steps])
        return np.abs(fd - ad) / abs(ad)

    with pytest.warns(RoundingGradientWarning, match="straight-through"):
        rounded = errors(Experiment())
    assert rounded.min() > 0.05 and rounded[0] > 10, rounded
    ideal = errors(Experiment().differentiable())
    assert ideal.max() < 1e-4, ideal


def test_checkpointed_rollout_gives_the_gradient_of_the_plain_one():
    """rollout(remat=True) checkpoints each sample and each plant sub-step inside it (the tuning
    objective's gradient path): recomputation, not approximation, so its gradient in the gains
    equals that of the uncheckpointed rollout to rounding, on the dithered twin with noise and
    jitter. (The continuous mode checkpoints its sub-steps with the same ``jax.checkpoint``; a
    second mode would add half a minute of compilation to the suite.)"""
    exp = Experiment(substeps=5, noise_arm=1e-4, sample_jitter=0.1).differentiable(dither=True)
    keys = jax.random.split(jax.random.PRNGKey(3), STARTS.shape[0])

    def cost(gains, remat):
        def one(x0, k):
            ro = ij.rollout(SYS.replace(gains=gains), exp, x0, 60, key=k, remat=remat)
            return jnp.sum((ro.x[:, 1] - jnp.pi) ** 2) + 1e-3 * jnp.sum(ro.u**2)

        return jnp.sum(jax.vmap(one)(STARTS, keys))

    plain = jax.jit(jax.grad(lambda g: cost(g, False)))(SYS.gains)
    ckpt = jax.jit(jax.grad(lambda g: cost(g, True)))(SYS.gains)
    a = np.array([float(v) for v in jax.tree_util.tree_leaves(plain)])
    b = np.array([float(v) for v in jax.tree_util.tree_leaves(ckpt)])
    assert np.all(a != 0)
    np.testing.assert_allclose(b, a, rtol=1e-9, atol=1e-12 * np.abs(a).max())
