"""Every notebook runs top to bottom (reduced size) and is committed with outputs."""

from pathlib import Path

import nbformat
import pytest
from nbclient import NotebookClient

NOTEBOOKS = sorted((Path(__file__).resolve().parents[1] / "notebooks").glob("*.ipynb"))


def test_there_are_notebooks():
    assert any(p.name == "01_reproduce_paper.ipynb" for p in NOTEBOOKS)


@pytest.mark.slow
@pytest.mark.parametrize("path", NOTEBOOKS, ids=[p.stem for p in NOTEBOOKS])
def test_notebook_executes(path, monkeypatch, shared_dir):
    committed = nbformat.read(path, as_version=4)
    code = [c for c in committed.cells if c.cell_type == "code"]
    assert code and sum(bool(c.get("outputs")) for c in code) >= len(code) // 2, "commit the notebook with its outputs"
    assert any("image/png" in o.get("data", {}) for c in code for o in c.get("outputs", []))
    monkeypatch.setenv("IDAPBC_NOTEBOOK_FAST", "1")
    monkeypatch.setenv("IDAPBC_SHARED", str(shared_dir))
    nb = nbformat.read(path, as_version=4)
    for c in nb.cells:
        if c.cell_type == "code":
            c.outputs = []
    NotebookClient(nb, timeout=900, kernel_name="python3", resources={"metadata": {"path": str(path.parent)}}).execute()
    errors = [o for c in nb.cells if c.cell_type == "code" for o in c.outputs if o.output_type == "error"]
    assert not errors
