"""Shared fixtures: paths to the real benchmark data (skipped cleanly when absent)."""

from __future__ import annotations

import os
from pathlib import Path

import pytest

REPO_ROOT = Path(__file__).resolve().parents[1]
SHARED_DATA = REPO_ROOT.parent / "shared" / "data"
MANDIBLE_DIR = Path(os.environ.get("MORPHVQ_MANDIBLE_DIR", SHARED_DATA / "mouse_mandible"))
SKULL_DIR = Path(os.environ.get("MORPHVQ_SKULL_DIR", SHARED_DATA / "mouse_skull"))


def _data_folder(folder: Path, marker: str) -> Path:
    if not (folder / marker).is_dir():
        pytest.skip(f"real data not found at {folder}")
    return folder


@pytest.fixture(scope="session")
def mandible_dir() -> Path:
    """The real mouse-mandible benchmark folder; tests using it skip when it is absent."""
    return _data_folder(MANDIBLE_DIR, "test103")


@pytest.fixture(scope="session")
def skull_dir() -> Path:
    """The raw mouse-skull collection; tests using it skip when it is absent."""
    return _data_folder(SKULL_DIR, "meshes")
