"""The layers, read statically: core <- domain of attraction <- identification, tuning <- CLI.

Every import in the packages is resolved from the source (no code runs) and checked against the
layer of the module that makes it; the applications reach the core through public names only.
"""

import ast
from pathlib import Path

import pytest
from conftest import REPO

PACKAGES = ("idapbc_jax", "identification", "tuning")
RANK = {"core": 0, "doa": 1, "application": 2, "cli": 3}


def modules():
    for pkg in PACKAGES:
        for path in sorted((REPO / pkg).rglob("*.py")):
            parts = list(path.relative_to(REPO).with_suffix("").parts)
            is_pkg = parts[-1] == "__init__"
            if is_pkg:
                parts = parts[:-1]
            yield ".".join(parts), path, is_pkg


def layer(module: str) -> str | None:
    parts = module.split(".")
    if parts[0] in ("identification", "tuning"):
        return "application"
    if parts[0] != "idapbc_jax":
        return None  # third party or the standard library
    if len(parts) > 1 and parts[1] in ("cli", "__main__"):
        return "cli"
    if len(parts) > 1 and parts[1] == "doa":
        return "doa"
    return "core"


def imports(module: str, path: Path, is_pkg: bool):
    """(imported module, imported names) of every import statement in the file."""
    tree = ast.parse(path.read_text(), str(path))
    package = module if is_pkg else module.rpartition(".")[0]
    for node in ast.walk(tree):
        if isinstance(node, ast.Import):
            for a in node.names:
                yield a.name, ()
        elif isinstance(node, ast.ImportFrom):
            if node.level:
                base = package.split(".")
                base = base[: len(base) - node.level + 1]
                target = ".".join(base + ([node.module] if node.module else []))
            else:
                target = node.module
            yield target, tuple(a.name for a in node.names)


ALL = list(modules())


def test_the_packages_are_found():
    names = {m for m, _, _ in ALL}
    assert {"idapbc_jax", "idapbc_jax.doa", "idapbc_jax.cli", "identification", "tuning"} <= names
    assert len(names) > 30


@pytest.mark.parametrize("module, path, is_pkg", ALL, ids=[m for m, _, _ in ALL])
def test_no_import_runs_from_a_lower_layer_to_a_higher_one(module, path, is_pkg):
    own = layer(module)
    for target, names in imports(module, path, is_pkg):
        for t in [target] + [f"{target}.{n}" for n in names]:
            other = layer(t)
            if other is not None and t.split(".")[0] in PACKAGES:
                assert RANK[other] <= RANK[own], f"{module} ({own}) imports {t} ({other})"


@pytest.mark.parametrize("module, path, is_pkg", ALL, ids=[m for m, _, _ in ALL])
def test_applications_use_public_names_of_the_layers_below(module, path, is_pkg):
    own = layer(module)
    if own == "core":
        return
    mine = module.split(".")[: 2 if own in ("doa", "cli") else 1]
    for target, names in imports(module, path, is_pkg):
        if target.split(".")[0] not in PACKAGES or target.split(".")[: len(mine)] == mine:
            continue  # another package, or a module of this same package
        private = [p for p in target.split(".") if p.startswith("_")]
        private += [n for n in names if n.startswith("_") and not n.startswith("__")]
        assert not private, f"{module} reaches {target} {names}: private names of a lower layer"


@pytest.mark.parametrize("module, path, is_pkg", ALL, ids=[m for m, _, _ in ALL])
def test_no_string_imports_and_no_backend_switch(module, path, is_pkg):
    tree = ast.parse(path.read_text())
    for node in ast.walk(tree):
        if isinstance(node, ast.Call):
            f = node.func
            name = f.attr if isinstance(f, ast.Attribute) else getattr(f, "id", "")
            assert name not in ("__import__", "import_module"), f"{module} imports by name"
            if isinstance(f, ast.Attribute) and f.attr == "use" and getattr(f.value, "id", "") == "matplotlib":
                pytest.fail(f"{module} switches the matplotlib backend")
    for target, _ in imports(module, path, is_pkg):
        assert target != "matplotlib.pyplot", f"{module} imports pyplot (figures are Figure objects)"


def test_the_top_level_is_the_user_tier():
    import idapbc_jax as ij

    public = {n for n in vars(ij) if not n.startswith("_")} - {
        "dynamics",
        "design",
        "integrate",
        "twin",
        "certificate",
        "io",
        "plots",
        "doa",
        "cli",
        "programs",
    }
    assert {"System", "Experiment", "simulate", "rollout", "furuta_design", "lyapunov_estimate"} <= public
    assert len(public) < 60
    for old in ("energy_error", "settling", "cast_parameters", "phi_doubling", "md_rows_of_md_minv"):
        assert not hasattr(ij, old), old


def test_the_tune_command_is_an_adapter():
    """``idapbc tune`` parses, resolves and calls the library (tuning.tune, evaluate, write_outputs,
    ParetoFront.save):
    its module stays under 200 lines, and writes no figure or CSV itself."""
    path = REPO / "idapbc_jax" / "cli" / "_tune.py"
    text = path.read_text()
    assert len(text.splitlines()) < 200
    for writer in ("write_history_csv", "tune_figures", "plot_pareto_front", "save_figure", "summary_page"):
        assert writer not in text, writer
