"""Shared pytest fixtures."""

from __future__ import annotations

from pathlib import Path

import pytest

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
