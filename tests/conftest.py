"""Shared fixtures: the paper's published initial conditions, as the package ships them."""

from pathlib import Path

import pytest

from sim.paper import DEFAULT_DIR


@pytest.fixture
def paper_inits() -> Path:
    assert DEFAULT_DIR.is_dir(), f"the package ships the paper's inits in {DEFAULT_DIR}"
    return DEFAULT_DIR
