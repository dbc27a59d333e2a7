"""The twin's numerical methods are objects: names resolve once, in one registry, and the code that
runs calls the objects (it never compares names)."""

import ast
import dataclasses

import jax
import jax.numpy as jnp
import numpy as np
import pytest
from conftest import REPO

import idapbc_jax as ij
from idapbc_jax import integrate, twin
from idapbc_jax.io import config_dict, load_config

X0 = jnp.array([0.0, np.pi - 0.17, 0.0, 0.0, 0.0, 0.0])
KINDS = tuple(twin.METHOD_KINDS)


@pytest.mark.parametrize("kind", KINDS)
def test_every_name_resolves_to_its_own_method(kind):
    """Each registered name gives an instance of the kind's base class that carries that name, the
    same Experiment whether given by name or by object (equal, same hash: one compiled program),
    and a name outside the registry is a ParameterError that lists the known ones."""
    base = twin.METHOD_KINDS[kind]
    for name, m in twin.METHODS[kind].items():
        assert isinstance(m, base) and m.name == name == str(m)
        by_name, by_object = ij.Experiment(**{kind: name}), ij.Experiment(**{kind: m})
        assert getattr(by_name, kind) is m
        assert by_name == by_object and hash(by_name) == hash(by_object)
        assert config_dict(ij.System(), by_object)["experiment"][kind] == name
    with pytest.raises(ij.ParameterError) as e:
        ij.Experiment(**{kind: "no-such-method"})
    assert all(repr(n) in str(e.value) for n in twin.METHODS[kind])
    with pytest.raises(ij.ParameterError):
        ij.Experiment(**{kind: 3})


def test_methods_are_static_settings_not_leaves():
    """A method is part of the tree's structure: the leaves are the physical values alone, and
    replacing a method changes the structure (a recompile), as changing a name did."""
    e = ij.Experiment()
    leaves, tree = jax.tree_util.tree_flatten(e)
    assert not any(isinstance(v, tuple(twin.METHOD_KINDS.values())) for v in leaves)
    other = jax.tree_util.tree_structure(e.replace(integrator=integrate.Midpoint()))
    assert tree != other
    rebuilt = jax.tree_util.tree_unflatten(tree, leaves)
    assert isinstance(rebuilt.observer, twin.ExactObserver)


def test_a_configuration_file_gives_the_methods_it_names(tmp_path):
    """The config edge: names in [experiment] come out as the registry's objects, and the resolved
    configuration writes them back by name."""
    path = tmp_path / "c.toml"
    path.write_text(
        '[experiment]\nintegrator = "semi-implicit"\nvelocity_estimator = "filtered"\n'
        'observer = "euler"\nquantization = "dither"\n'
    )
    _, exp = load_config(path)
    assert isinstance(exp.integrator, integrate.SemiImplicit)
    assert isinstance(exp.velocity_estimator, twin.FilteredDifference)
    assert isinstance(exp.observer, twin.EulerObserver)
    assert isinstance(exp.quantization, twin.Dither)
    written = config_dict(ij.System(), exp)["experiment"]
    assert [written[k] for k in KINDS] == ["semi-implicit", "filtered", "euler", "dither"]


@dataclasses.dataclass(frozen=True)
class HalvedDifference(twin.VelocityEstimator):
    """A user's own estimator: half the backward difference (deliberately wrong)."""

    name = "halved"

    def estimate(self, experiment, v_raw, v_prev, k, v_true):
        return 0.5 * v_raw


@dataclasses.dataclass(frozen=True)
class CountingEuler(integrate.PlantStep):
    """A user's own plant step: explicit Euler on the plant's rate (the bristle not exact)."""

    name = "explicit-euler"

    def plant_step(self, system, y, u, h, unroll=False):
        from idapbc_jax.dynamics import plant_rate

        return y + h * plant_rate(system.rig, system.plant_friction, y, u)


def test_a_users_own_method_runs_in_the_twin():
    """A method is any object of the kind's class: the twin calls it, so a user's estimator or plant
    step changes the run (nothing in the loop dispatches on a name)."""
    system = ij.System()
    base = twin.rollout_sampled(system, ij.Experiment(), X0, 200)
    halved = twin.rollout_sampled(system, ij.Experiment(velocity_estimator=HalvedDifference()), X0, 200)
    k = 50
    assert not np.allclose(np.asarray(base.dq_est[k]), np.asarray(halved.dq_est[k]))
    # sample 1's estimate is half the difference of the first two readings (equal in both runs)
    q = np.asarray(halved.q_meas)
    np.testing.assert_allclose(np.asarray(halved.dq_est[1]), 0.5 * (q[1] - q[0]) / 2.5e-3, rtol=1e-12)
    # a fine explicit Euler agrees with ETDRK4 to its first order over 0.1 s of the loop
    fine = ij.Experiment(integrator=CountingEuler(), substeps=400, counts_arm=None, counts_pendulum=None)
    ref = twin.rollout_sampled(system, ij.Experiment(counts_arm=None, counts_pendulum=None), X0, 40)
    euler = twin.rollout_sampled(system, fine, X0, 40)
    err = np.max(np.abs(np.asarray(euler.x[:, :2]) - np.asarray(ref.x[:, :2])))
    assert 0 < err < 1e-3


def test_a_registered_method_is_named_like_the_built_in_ones(tmp_path, monkeypatch):
    """register() puts a user's method in the one registry: Experiment, a configuration file and
    the resolved configuration then name it; a name taken by another method, or an object that is
    no method, is refused in one line."""
    for kind in KINDS:  # the registry as it was, after the test
        monkeypatch.setitem(twin.METHODS, kind, dict(twin.METHODS[kind]))
    m = twin.register(HalvedDifference)
    assert isinstance(m, HalvedDifference) and "halved" in twin.method_names("velocity_estimator")
    assert ij.Experiment(velocity_estimator="halved").velocity_estimator == m
    assert twin.register(HalvedDifference()) == m  # the same method again: nothing changes
    path = tmp_path / "c.toml"
    path.write_text('[experiment]\nvelocity_estimator = "halved"\n')
    _, exp = load_config(path)
    assert exp.velocity_estimator == m
    assert config_dict(ij.System(), exp)["experiment"]["velocity_estimator"] == "halved"

    @dataclasses.dataclass(frozen=True)
    class Other(twin.VelocityEstimator):
        name = "halved"

        def estimate(self, experiment, v_raw, v_prev, k, v_true):
            return v_raw

    with pytest.raises(ij.ParameterError, match="taken"):
        twin.register(Other())
    with pytest.raises(ij.ParameterError, match="not a method"):
        twin.register(object())


USER_PACKAGE = """
import dataclasses
from idapbc_jax import twin


@dataclasses.dataclass(frozen=True)
class Halved(twin.VelocityEstimator):
    name = "halved"

    def estimate(self, experiment, v_raw, v_prev, k, v_true):
        return 0.5 * v_raw
"""


def test_an_installed_packages_methods_reach_the_command_line(tmp_path):
    """A package that declares its method as an entry point of idapbc_jax.methods (here a
    distribution on the path, as pip installs one) makes it a name for the command line: a
    configuration naming it runs (the table equals the library's run with the object), and the
    provenance records the name."""
    import json
    import os
    import subprocess
    import sys

    from idapbc_jax.io import read_table_csv

    site = tmp_path / "site"
    (site / "usermethods-0.1.dist-info").mkdir(parents=True)
    (site / "usermethods.py").write_text(USER_PACKAGE)
    (site / "usermethods-0.1.dist-info" / "METADATA").write_text(
        "Metadata-Version: 2.1\nName: usermethods\nVersion: 0.1\n"
    )
    (site / "usermethods-0.1.dist-info" / "entry_points.txt").write_text(
        f"[{twin.ENTRY_POINTS}]\nhalved = usermethods:Halved\n"
    )
    (tmp_path / "c.toml").write_text('[experiment]\nvelocity_estimator = "halved"\n')
    env = {**os.environ, "PYTHONPATH": os.pathsep.join([str(site), os.environ.get("PYTHONPATH", "")])}
    argv = ["simulate", "--config", "c.toml", "--x0", "0,170deg,0,0", "--duration", "0.5", "--out", "h.csv"]
    r = subprocess.run(
        [sys.executable, "-m", "idapbc_jax", *argv], capture_output=True, text=True, cwd=tmp_path, env=env
    )
    assert r.returncode == 0, r.stderr
    meta = json.loads((tmp_path / "h.meta.json").read_text())
    assert meta["config"]["experiment"]["velocity_estimator"] == "halved"
    table = read_table_csv(tmp_path / "h.csv")
    ref = ij.simulate(
        ij.System(), ij.Experiment(velocity_estimator=HalvedDifference()), (0.0, np.radians(170), 0.0, 0.0), 0.5,
        check=False,
    )  # fmt: skip
    np.testing.assert_allclose(table["q1"], ref["q1"], rtol=0, atol=1e-9)
    base = ij.simulate(ij.System(), ij.Experiment(), (0.0, np.radians(170), 0.0, 0.0), 0.5, check=False)
    assert np.abs(base["q1"] - ref["q1"]).max() > 1e-6  # the estimator changed the run


METHOD_FIELDS = set(KINDS)
ALL_NAMES = {n for ms in twin.METHODS.values() for n in ms}


def _compares_a_method_to_a_name(node: ast.Compare) -> bool:
    sides = [node.left, *node.comparators]
    named = any(isinstance(s, ast.Attribute) and s.attr in METHOD_FIELDS for s in sides)
    texts = set()
    for s in sides:
        if isinstance(s, ast.Constant) and isinstance(s.value, str):
            texts.add(s.value)
        if isinstance(s, ast.Tuple | ast.List | ast.Set):
            texts |= {e.value for e in s.elts if isinstance(e, ast.Constant) and isinstance(e.value, str)}
    return named and bool(texts & ALL_NAMES)


def test_no_library_code_dispatches_on_a_methods_name():
    """Statically: no comparison of an experiment's method field with a registered name anywhere
    in the packages (the CLI included), and no table of methods by name outside the registry."""
    found = []
    for pkg in ("idapbc_jax", "identification", "tuning"):
        for path in sorted((REPO / pkg).rglob("*.py")):
            tree = ast.parse(path.read_text())
            for node in ast.walk(tree):
                if isinstance(node, ast.Compare) and _compares_a_method_to_a_name(node):
                    found.append(f"{path.relative_to(REPO)}:{node.lineno}")
                if isinstance(node, ast.Dict) and path.name != "_methods.py":
                    keys = {k.value for k in node.keys if isinstance(k, ast.Constant) and isinstance(k.value, str)}
                    if len(keys & set(integrate.INTEGRATORS)) >= 2:
                        found.append(f"{path.relative_to(REPO)}:{node.lineno} (a table of integrators by name)")
    assert not found, found


def test_the_closed_loop_is_a_member_and_names_resolve_where_they_enter():
    """``mode`` takes an :class:`idapbc_jax.Loop` or its name; the name gives the same member and
    the same rollout, and an unknown name is refused in one line."""
    from idapbc_jax import MODES, Experiment, Loop, ParameterError, System, rollout
    from idapbc_jax.twin import check_mode

    assert MODES == ("sampled", "continuous")
    assert all(check_mode(name) is Loop(name) for name in MODES)
    assert check_mode(Loop.CONTINUOUS) is Loop.CONTINUOUS
    for bad in ("Sampled", "discrete", 1, None):
        with pytest.raises(ParameterError, match="mode must be one of sampled, continuous"):
            check_mode(bad)
    run = jax.jit(rollout, static_argnums=(3, 4))
    x0 = jnp.array([0.0, 3.0, 0.0, 0.0, 0.0, 0.0])
    for loop in Loop:
        by_name = run(System(), Experiment(), x0, 20, loop.value)
        by_member = run(System(), Experiment(), x0, 20, loop)
        np.testing.assert_array_equal(by_name.x, by_member.x)


def test_no_library_code_compares_the_loop_with_a_name():
    """Statically: no comparison with ``"sampled"`` or ``"continuous"`` in the packages (the CLI
    included): the library compares :class:`idapbc_jax.Loop` members."""
    found = []
    for pkg in ("idapbc_jax", "identification", "tuning"):
        for path in sorted((REPO / pkg).rglob("*.py")):
            for node in ast.walk(ast.parse(path.read_text())):
                if isinstance(node, ast.Compare):
                    parts = [node.left, *node.comparators]
                    if any(isinstance(p, ast.Constant) and p.value in ("sampled", "continuous") for p in parts):
                        found.append(f"{path.relative_to(REPO)}:{node.lineno}")
    assert not found, found
