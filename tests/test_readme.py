"""The README's code, exactly as written: its Python blocks in one fresh interpreter (the user's
JAX defaults, not the suite's), from the repository root, where ``../shared`` is the data."""

import re
import subprocess
import sys

import pytest
from conftest import REPO, SHARED


def blocks(info: str) -> list[str]:
    text = (REPO / "README.md").read_text()
    return [m.group(1) for m in re.finditer(r"^```" + re.escape(info) + r"\n(.*?)^```", text, re.M | re.S)]


def test_the_readme_has_the_blocks_this_file_runs():
    assert len(blocks("python")) >= 5 and len(blocks("bash workflow")) == 1


@pytest.mark.slow
def test_python_blocks_run_as_written():
    if not (REPO.parent / "shared").is_dir():
        pytest.skip(f"the README reads ../shared beside the checkout; it is at {SHARED}")
    code = (
        "\n\n".join(blocks("python"))
        + "\n\nprint('README OK', float(jnp.max(jnp.abs(kinetic))), res.fraction_converged)\n"
    )
    r = subprocess.run([sys.executable, "-c", code], cwd=REPO, capture_output=True, text=True, timeout=900)
    assert r.returncode == 0, r.stderr[-3000:]
    assert "README OK" in r.stdout
