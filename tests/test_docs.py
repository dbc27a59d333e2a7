"""The documentation site (docs/, mkdocs.yml): the API pages list every public name of both tiers,
and every code block of the pages runs as written.

Code blocks: ```` ```python {.run} ```` blocks of a page run together in one fresh interpreter from
the repository root (as the README's do); ```` ```bash {.run} ```` blocks are ``idapbc`` command
lines, run in order in a fresh folder; ```` ```bash {.workflow} ```` is the README's workflow block
(test_workflow.py runs it); ```` ```toml ```` blocks are configurations ``idapbc`` must accept.
``text`` blocks are synopses and ``console`` blocks installs and long jobs: neither runs.
"""

import importlib
import pkgutil
import re
import shlex
import subprocess
import sys
import types
import zlib
from pathlib import Path

import pytest
from conftest import REPO
from test_readme import blocks

from idapbc_jax.cli import main
from idapbc_jax.io import read_config

DOCS = REPO / "docs"
PAGES = sorted(p for p in DOCS.rglob("*.md") if "notebooks" not in p.relative_to(DOCS).parts)
API = DOCS / "api"
NOT_API = {"cli"}  # the idapbc command: documented by its --help and the guides, not as an API
LANGUAGES = {"python {.run}", "bash {.run}", "bash {.workflow}", "toml", "text", "console"}


def public_modules() -> list[str]:
    """The core, its public submodules, and the applications."""
    import idapbc_jax

    subs = [m.name for m in pkgutil.iter_modules(idapbc_jax.__path__) if not m.name.startswith("_")]
    return ["idapbc_jax", *(f"idapbc_jax.{s}" for s in sorted(subs) if s not in NOT_API), "identification", "tuning"]


def public_names(module: str) -> set[str]:
    """What ``module`` offers: ``__all__`` if it has one, else its attributes without a leading
    underscore that are not modules (a submodule gets a page of its own)."""
    mod = importlib.import_module(module)
    if hasattr(mod, "__all__"):
        return set(mod.__all__)
    return {
        k
        for k, v in vars(mod).items()
        if not k.startswith("_") and not isinstance(v, types.ModuleType) and k != "annotations"
    }


def directives() -> dict[str, str]:
    """module -> the options text of its ``::: module`` directive on the API pages."""
    found: dict[str, str] = {}
    for page in API.glob("*.md"):
        for m in re.finditer(r"^::: ([\w.]+)[ \t]*\n((?:[ \t]+.*\n)*)", page.read_text(), re.M):
            found[m.group(1)] = m.group(2)
    return found


def fenced(page: Path) -> list[tuple[str, str]]:
    """(info string, body) of every fenced block of ``page``."""
    return [(m.group(1), m.group(2)) for m in re.finditer(r"^```([^\n]*)\n(.*?)^```", page.read_text(), re.M | re.S)]


def test_every_public_module_has_a_page_that_renders_the_whole_module():
    found = directives()
    for module in public_modules():
        assert module in found, f"no API page renders {module} (add docs/api/<name>.md with '::: {module}')"
        # the whole module: no 'members:' list to keep up by hand (public names come from the
        # griffe extension that reads 'from ._x import y as y', see mkdocs.yml)
        assert "members:" not in found[module], module
    config = (REPO / "mkdocs.yml").read_text()
    assert "griffe_public_aliases.py:PublicRedundantAliases" in config and "filters: public" in config
    for module in public_modules():
        page = next(p for p in API.glob("*.md") if f"::: {module}\n" in p.read_text() + "\n")
        assert f"api/{page.name}" in config, f"{page} is not in the site's nav"


def test_the_built_site_lists_every_public_name(tmp_path):
    """Build the site and read its objects inventory: each public name of each public module is
    rendered (an object of the inventory), so none can go missing from the API reference."""
    pytest.importorskip("mkdocs")
    pytest.importorskip("mkdocstrings_handlers.python")
    site = tmp_path / "site"
    r = subprocess.run(
        [sys.executable, "-m", "mkdocs", "build", "--strict", "--quiet", "--site-dir", str(site)],
        cwd=REPO,
        capture_output=True,
        text=True,
        timeout=300,
    )
    assert r.returncode == 0, r.stderr[-3000:]
    raw = (site / "objects.inv").read_bytes()
    header_end = 0
    for _ in range(4):  # four header lines, then zlib
        header_end = raw.index(b"\n", header_end) + 1
    inventory = {line.split(" ", 1)[0] for line in zlib.decompress(raw[header_end:]).decode().splitlines()}
    missing = [f"{m}.{n}" for m in public_modules() for n in sorted(public_names(m)) if f"{m}.{n}" not in inventory]
    assert not missing, f"public names the API reference does not render: {missing}"


def test_every_code_block_is_run_or_marked_as_not_run():
    for page in PAGES:
        for info, body in fenced(page):
            assert info in LANGUAGES, f"{page.relative_to(REPO)}: a block '```{info}' (use one of {sorted(LANGUAGES)})"
            if info == "bash {.workflow}":
                assert body == blocks("bash workflow")[0], f"{page}: not the README's workflow block"
    guides = [p for p in PAGES if p.parent.name == "guides"]
    assert all(any(i.endswith("{.run}") for i, _ in fenced(p)) for p in guides), "each guide has an example that runs"


def test_toml_blocks_are_configurations_idapbc_accepts(tmp_path):
    found = 0
    for page in PAGES:
        for i, body in enumerate(blocks("toml", page)):
            path = tmp_path / f"{page.stem}-{i}.toml"
            path.write_text(body)
            read_config(path)  # raises ConfigError naming the table and key
            found += 1
    assert found


PY_PAGES = [p for p in PAGES if blocks("python {.run}", p)]
BASH_PAGES = [p for p in PAGES if blocks("bash {.run}", p)]
DRIVER = """
import sys
for path, code in zip(sys.argv[1::2], sys.argv[2::2]):
    print("page", path, flush=True)
    names = {"__name__": "__main__"}
    exec(compile(code, path, "exec"), names)  # each page on its own
    if path.endswith("python.md"):  # it opens with the README's block (test_readme.py): its results
        import jax.numpy as jnp
        assert jnp.isfinite(names["grads"].gains.k1) and jnp.isfinite(names["batch"]).all()
        # the gradient it takes is the derivative: central differences in kv agree (measured: to 4e-6 at
        # this step; the saturation and the friction's kinks make steps below 1e-5 kv noisy)
        import jax

        system, cost = names["system"], jax.jit(names["cost"])
        kv, eps = float(system.gains.kv), 1e-4 * float(system.gains.kv)
        at = lambda v: float(cost(system.replace(gains=system.gains.replace(kv=v))))  # noqa: E731
        fd, ad = (at(kv + eps) - at(kv - eps)) / (2 * eps), float(names["grads"].gains.kv)
        assert abs(ad - fd) <= 1e-3 * abs(fd), (ad, fd)
        print("README gradient", ad, "central difference", fd, flush=True)
        print("README OK", flush=True)
print("DOCS OK")
"""


@pytest.mark.slow
def test_the_python_blocks_of_every_page_run_as_written():
    """Each page's Python blocks together, in one fresh interpreter (the user's JAX defaults, not
    the suite's) from the repository root, each page in a namespace of its own; one interpreter
    for all pages, so that they share its compilations."""
    beside = REPO.parent / "shared"
    if not beside.is_dir():  # the blocks read ../shared as written, wherever IDAPBC_SHARED points
        pytest.skip(f"the guides' blocks read ../shared beside the checkout, as a user's would: no {beside}")
    argv = [x for p in PY_PAGES for x in (str(p.relative_to(REPO)), "\n\n".join(blocks("python {.run}", p)))]
    r = subprocess.run([sys.executable, "-c", DRIVER, *argv], cwd=REPO, capture_output=True, text=True, timeout=1200)
    assert r.returncode == 0, r.stdout[-500:] + r.stderr[-3000:]
    assert "README OK" in r.stdout and "DOCS OK" in r.stdout


@pytest.mark.slow
def test_the_command_lines_of_every_page_run_as_written(tmp_path, monkeypatch, capsys):
    """Each page's ``idapbc`` lines in order, in a fresh folder per page."""
    for page in BASH_PAGES:
        folder = tmp_path / page.stem
        folder.mkdir()
        monkeypatch.chdir(folder)
        for block in blocks("bash {.run}", page):
            for line in block.splitlines():
                if line.strip():
                    argv = shlex.split(line)
                    assert argv[0] == "idapbc", line
                    assert main(argv[1:]) == 0, f"{page.name}: {line}"
    capsys.readouterr()


def test_the_readme_links_into_files_that_exist():
    text = (REPO / "README.md").read_text()
    for target in re.findall(r"\]\(([^)#]+)(?:#[^)]*)?\)", text):
        if not target.startswith(("http://", "https://")):
            assert (REPO / target).exists(), target


def test_no_issue_numbers_in_the_user_facing_documents():
    paths = [REPO / "README.md", REPO / "BENCHMARKS.md", *PAGES]
    paths += sorted((REPO / "notebooks").glob("*.ipynb"))
    paths += sorted((REPO / "benchmarks").glob("*.py"))  # their docstrings are what a user reads to rerun one
    for path in paths:
        text = path.read_text()
        if path.suffix == ".ipynb":
            import nbformat

            nb = nbformat.reads(text, as_version=4)
            text = "\n".join(c.source for c in nb.cells if c.cell_type == "markdown")
        hits = re.findall(r"(?i)\bissues? #?\d+|(?<![\w&/])#\d+\b", text)
        assert not hits, f"{path.relative_to(REPO)}: {hits}"
