"""Test configuration: float64 everywhere, strict dtype promotion and no implicit rank promotion."""

import os
from pathlib import Path

import jax
import pytest

# the CLI's persistent compilation cache stays out of the tests (test_workflow checks it in its own folder)
os.environ.setdefault("IDAPBC_NO_CACHE", "1")

jax.config.update("jax_enable_x64", True)
jax.config.update("jax_numpy_dtype_promotion", "strict")
jax.config.update("jax_numpy_rank_promotion", "raise")

REPO = Path(__file__).resolve().parents[1]
SHARED = Path(os.environ.get("IDAPBC_SHARED", REPO.parent / "shared"))


@pytest.fixture(scope="session")
def shared_dir() -> Path:
    if not SHARED.is_dir():
        pytest.fail(f"the shared data folder {SHARED} is missing (set IDAPBC_SHARED)")
    return SHARED
