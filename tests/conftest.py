"""Shared fixtures: where ../shared lives (CI puts it beside the checkout)."""

from __future__ import annotations

from pathlib import Path

import pytest

SHARED = Path(__file__).resolve().parents[1].parent / "shared"


@pytest.fixture
def shared_data() -> Path:
    """../shared/data, or skip when the study data are not beside the checkout."""
    d = SHARED / "data"
    if not d.is_dir():
        pytest.skip("../shared/data is not beside the checkout")
    return d
