"""Shared pytest fixtures, and how the suite shares the machine's cores.

``python -m pytest`` runs on every core through pytest-xdist (``-n auto`` in pyproject.toml; ``-n 0``: one
process). Each test worker is a core already busy, so the batch jobs that tests start (scripts run as
subprocesses, ``robots.parallel`` with its default worker count) run in their own process there: the default of
``SEAGRASP_WORKERS`` is 1 in a test worker, set before any test starts, inherited by every subprocess. Without it
each script run would spawn a worker per core (a second or more of imports each) for a few frames, on cores the
other test worker needs. Tests of the engine itself ask for ``workers=2`` explicitly.
"""

from __future__ import annotations

import os
from pathlib import Path

import pytest
from hypothesis import settings

# The property suites (tests/fuzz) draw the same examples on every run, so the suite is repeatable: a failure in
# CI is a real finding, reproduced by rerunning. HYPOTHESIS_PROFILE=explore draws new ones (and
# scripts/bench_robustness.py tries hundreds per area).
settings.register_profile("repeatable", derandomize=True, database=None)
settings.register_profile("explore", derandomize=False)
settings.load_profile(os.environ.get("HYPOTHESIS_PROFILE", "repeatable"))

if "PYTEST_XDIST_WORKER" in os.environ:  # a test worker of pytest-xdist (module doc)
    os.environ.setdefault("SEAGRASP_WORKERS", "1")

REPO = Path(__file__).resolve().parents[1]
TEST_DATA = REPO / "tests" / "data"
SHARED_DATA = REPO.parent / "shared" / "data"


@pytest.fixture
def test_data() -> Path:
    """The project's own copies of real data (tests/data), with their SOURCE.md."""
    return TEST_DATA


@pytest.fixture
def shared_data() -> Path:
    """``../shared/data`` beside the checkout; skips the test with a reason when it is absent."""
    if not SHARED_DATA.is_dir():
        pytest.skip(f"real datasets not found at {SHARED_DATA} (clone beside ../shared to run this test)")
    return SHARED_DATA


def pytest_collection_modifyitems(config: pytest.Config, items: list[pytest.Item]) -> None:
    """The ``slow`` tests first (stable order otherwise): the workers start on the long scenario runs (up to a
    minute each) and end on short tests, instead of one worker finishing a long test while the other is idle."""
    items.sort(key=lambda item: item.get_closest_marker("slow") is None)
