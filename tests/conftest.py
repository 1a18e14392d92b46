"""Shared pytest fixtures."""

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
