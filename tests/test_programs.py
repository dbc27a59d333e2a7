"""Traced programs kept between processes (idapbc_jax.programs, the CLI's warm start): a kept
program gives jax.jit's result without tracing again, and is found again only for the same
key, argument shapes and dtypes."""

import jax
import jax.numpy as jnp
import numpy as np
import pytest

from idapbc_jax.programs import cached_jit, program_cache_dir, use_program_cache


@pytest.fixture
def cache(tmp_path):
    use_program_cache(tmp_path / "programs")
    yield tmp_path / "programs"
    use_program_cache(None)


def _fresh(weights, traces):
    """A new function object each time (JAX's in-process trace cache knows it not, as in a new
    process), that counts its traces in ``traces``."""

    def f(x, p):
        traces.append(1)  # runs once per trace, never when a compiled program runs
        return jnp.sum(weights * jnp.sin(x) ** 2) * p["a"], jnp.cumsum(x * p["b"])

    return f


def _args(n=7, seed=0):
    rng = np.random.default_rng(seed)
    return jnp.asarray(rng.normal(size=n)), {"a": jnp.asarray(1.5), "b": jnp.asarray(rng.normal(size=n))}


def test_a_kept_program_is_loaded_by_a_new_wrapper_without_tracing_and_gives_jits_result(cache):
    w = jnp.linspace(0.5, 2.0, 7)
    traces: list = []
    x, p = _args()
    expected = jax.jit(_fresh(w, []))(x, p)
    first = cached_jit("demo", _fresh(w, traces), key=w)(x, p)
    assert len(traces) == 1 and len(list(cache.glob("demo-*.jaxexport"))) == 1
    second = cached_jit("demo", _fresh(w, traces), key=w)(x, p)  # as a second process would
    assert len(traces) == 1, "the kept program was traced again"
    for got in (first, second):
        jax.tree.map(lambda a, b: np.testing.assert_allclose(a, b, rtol=1e-14, atol=0), got, expected)
    wrapped = cached_jit("demo", _fresh(w, traces), key=w)
    wrapped(np.asarray(x), p)
    wrapped(jax.device_put(x, jax.devices()[0]), p)  # committed or not, numpy or not: one program
    assert len(traces) == 1


def test_another_key_shape_or_dtype_is_another_program(cache):
    w = jnp.linspace(0.5, 2.0, 7)
    traces: list = []
    x, p = _args()
    cached_jit("demo", _fresh(w, traces), key=w)(x, p)
    cached_jit("demo", _fresh(w, traces), key=w + 1e-12)(x, p)  # a closed-over value changed
    cached_jit("demo", _fresh(w, traces), key=(w, "settings A"))(x, p)
    x9, p9 = _args(9)
    cached_jit("demo", _fresh(jnp.linspace(0.5, 2.0, 9), traces), key=w)(x9, p9)
    x32, p32 = x.astype(jnp.float32), jax.tree.map(lambda a: a.astype(jnp.float32), p)
    cached_jit("demo", _fresh(w.astype(jnp.float32), traces), key=w)(x32, p32)
    cached_jit("other", _fresh(w, traces), key=w)(x, p)
    assert len(traces) == 6 and len(list(cache.glob("*.jaxexport"))) == 6


def test_a_damaged_or_unwritable_cache_is_traced_again_with_the_right_result(cache, tmp_path):
    w = jnp.linspace(0.5, 2.0, 7)
    traces: list = []
    x, p = _args()
    cached_jit("demo", _fresh(w, traces), key=w)(x, p)
    (kept,) = cache.glob("demo-*.jaxexport")
    kept.write_bytes(b"not a program")
    got = cached_jit("demo", _fresh(w, traces), key=w)(x, p)
    assert len(traces) == 2
    np.testing.assert_allclose(got[0], jax.jit(_fresh(w, []))(x, p)[0], rtol=1e-14)
    blocker = tmp_path / "file"
    blocker.write_text("")
    use_program_cache(blocker / "programs")  # a folder below a file cannot be made
    got = cached_jit("demo", _fresh(w, traces), key=w)(x, p)
    np.testing.assert_allclose(got[1], jnp.cumsum(x * p["b"]), rtol=1e-14)
    assert not any(tmp_path.glob("**/*.tmp"))


def test_without_a_program_cache_it_is_plain_jit(tmp_path):
    assert program_cache_dir() is None
    traces: list = []
    x, p = _args()
    g = cached_jit("demo", _fresh(jnp.ones(7), traces), key=None)
    g(x, p)
    g(x, p)
    assert len(traces) == 1 and not any(tmp_path.iterdir())
