"""Shared fixtures: where the paper's published initial conditions live."""

import os
from pathlib import Path

import pytest

REPO = Path(__file__).resolve().parents[1]
PAPER_INITS = Path(
    os.environ.get("ZENSWARM_PAPER_INITS", REPO.parent / "shared" / "data" / "paper_inits")
)


@pytest.fixture
def paper_inits() -> Path:
    if not PAPER_INITS.is_dir():
        pytest.skip(f"paper inits not found at {PAPER_INITS} (set ZENSWARM_PAPER_INITS)")
    return PAPER_INITS
