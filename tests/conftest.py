"""Shared fixtures: paths to the real benchmark data (skipped cleanly when absent)."""

from __future__ import annotations

import os
from pathlib import Path

import pytest

REPO_ROOT = Path(__file__).resolve().parents[1]
MANDIBLE_DIR = Path(
    os.environ.get("MORPHVQ_MANDIBLE_DIR", REPO_ROOT.parent / "shared" / "data" / "mouse_mandible")
)


@pytest.fixture(scope="session")
def mandible_dir() -> Path:
    """The real mouse-mandible benchmark folder; tests using it skip when it is absent."""
    if not (MANDIBLE_DIR / "test103").is_dir():
        pytest.skip(f"real data not found at {MANDIBLE_DIR}")
    return MANDIBLE_DIR


SKULL_DIR = Path(
    os.environ.get("MORPHVQ_SKULL_DIR", REPO_ROOT.parent / "shared" / "data" / "mouse_skull")
)


@pytest.fixture(scope="session")
def skull_dir() -> Path:
    """The raw mouse-skull collection; tests using it skip when it is absent."""
    if not (SKULL_DIR / "meshes").is_dir():
        pytest.skip(f"skull data not found at {SKULL_DIR}")
    return SKULL_DIR
