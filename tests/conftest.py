"""Test configuration: float64 everywhere, strict dtype promotion and no implicit rank promotion."""

import atexit
import os
import shutil
import sys
import tempfile
from pathlib import Path

# the CLI's persistent compilation cache stays out of the tests (test_workflow checks it in its own folder)
os.environ.setdefault("IDAPBC_NO_CACHE", "1")
if "JAX_COMPILATION_CACHE_DIR" not in os.environ and not os.environ.get("IDAPBC_SUITE_NO_CACHE"):
    # one JAX compilation cache for each worker and the commands it runs (one writer at a time),
    # removed at its end: tests that run the same programs in other processes compile them once
    _CACHE = tempfile.mkdtemp(prefix=f"idapbc-suite-{os.environ.get('PYTEST_XDIST_WORKER', 'main')}-")
    os.environ["JAX_COMPILATION_CACHE_DIR"] = _CACHE
    atexit.register(shutil.rmtree, _CACHE, ignore_errors=True)

import jax  # noqa: E402
import pytest  # noqa: E402

jax.config.update("jax_enable_x64", True)
jax.config.update("jax_numpy_dtype_promotion", "strict")
jax.config.update("jax_numpy_rank_promotion", "raise")

REPO = Path(__file__).resolve().parents[1]
if str(REPO) not in sys.path:  # the benchmarks package, under `pytest` as under `python -m pytest`
    sys.path.insert(0, str(REPO))
SHARED = Path(os.environ.get("IDAPBC_SHARED", REPO.parent / "shared"))

LONGEST_FIRST = (
    "test_identification_robust.py",
    "test_workflow.py",
    "test_identification_fit.py",
    "test_tuning_cli.py",
    "test_tuning.py",
    "test_docs.py",
    "test_notebooks.py",
    "test_identification_closed_loop.py",
    "test_tuning_improvement.py",
    "test_doa.py",
    "test_motor.py",
    "test_gradients.py",
    "test_any_rig.py",
    "test_twin.py",
    "test_doa_fidelity.py",
    "test_identification_model_comparison.py",
    "test_rerun.py",
    "test_benchmarks.py",
    "test_integrate.py",
)
"""The test files that take longest (test-seconds on two workers, measured 2026-12-22), in that
order. ``--dist loadfile`` hands whole files to the two workers in collection order
(``--no-loadscope-reorder``), so starting with the longest lets both workers finish together."""


def pytest_collection_modifyitems(items):
    rank = {name: i for i, name in enumerate(LONGEST_FIRST)}
    items.sort(key=lambda item: rank.get(item.path.name, len(rank)))  # stable: the rest keep their order


@pytest.fixture(scope="session")
def shared_dir() -> Path:
    if not SHARED.is_dir():
        pytest.fail(f"the shared data folder {SHARED} is missing (set IDAPBC_SHARED)")
    return SHARED
