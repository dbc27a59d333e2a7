"""The README's code, exactly as written: its Python blocks in one fresh interpreter (the user's
JAX defaults, not the suite's), from the repository root, where ``../shared`` is the data.
``blocks`` also reads the documentation's pages (test_docs.py runs their blocks)."""

import re
import subprocess
import sys

import pytest
from conftest import REPO


def blocks(info: str, path=REPO / "README.md") -> list[str]:
    """The fenced blocks of ``path`` whose info string is exactly ``info`` (``python``,
    ``bash workflow``, ``python {.run}``)."""
    text = path.read_text()
    return [m.group(1) for m in re.finditer(r"^```" + re.escape(info) + r"\n(.*?)^```", text, re.M | re.S)]


def test_the_readme_has_the_blocks_this_file_runs():
    assert len(blocks("python")) >= 1 and len(blocks("bash workflow")) == 1


@pytest.mark.slow
def test_python_blocks_run_as_written():
    code = (
        "\n\n".join(blocks("python"))
        + "\n\nprint('README OK', float(grads.gains.k1), float(jnp.max(jnp.abs(batch))))\n"
    )
    r = subprocess.run([sys.executable, "-c", code], cwd=REPO, capture_output=True, text=True, timeout=900)
    assert r.returncode == 0, r.stderr[-3000:]
    assert "README OK" in r.stdout
