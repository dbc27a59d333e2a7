"""The README's code, exactly as written: its Python block opens the Python guide, which
test_docs.py runs in one fresh interpreter (the user's JAX defaults, not the suite's) from the
repository root; its workflow block is run by test_workflow.py. ``blocks`` also reads the
documentation's pages."""

import re

from conftest import REPO


def blocks(info: str, path=REPO / "README.md") -> list[str]:
    """The fenced blocks of ``path`` whose info string is exactly ``info`` (``python``,
    ``bash workflow``, ``python {.run}``)."""
    text = path.read_text()
    return [m.group(1) for m in re.finditer(r"^```" + re.escape(info) + r"\n(.*?)^```", text, re.M | re.S)]


def test_the_readme_has_the_blocks_this_file_runs():
    assert len(blocks("python")) >= 1 and len(blocks("bash workflow")) == 1


PYTHON_GUIDE = REPO / "docs" / "guides" / "python.md"


def test_python_blocks_are_the_start_of_the_python_guide_which_runs_them():
    """The README's Python example is the Python guide's first lines, word for word: test_docs.py
    runs the guide's blocks as written in a fresh interpreter (the user's JAX defaults), and checks
    the README's names there, so the README's code runs once in the suite, not twice."""
    readme = "\n\n".join(blocks("python"))
    guide = "\n\n".join(blocks("python {.run}", PYTHON_GUIDE))
    assert guide.startswith(readme), "the README's Python block must open docs/guides/python.md verbatim"
