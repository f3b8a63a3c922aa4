"""Small synthetic meshes and landmark sets for the io tests."""

from __future__ import annotations

import numpy as np
import pytest

from morphvq.io import LandmarkSet


@pytest.fixture
def tetrahedron() -> tuple[np.ndarray, np.ndarray]:
    """A closed 4-vertex mesh with coordinates that are not exactly representable in float32."""
    vertices = np.array(
        [[0.1, 0.2, 0.3], [1.0 / 3.0, 0.0, 0.0], [0.0, 2.0 / 7.0, 0.0], [0.0, 0.0, -1e-9]]
    )
    faces = np.array([[0, 2, 1], [0, 1, 3], [0, 3, 2], [1, 2, 3]], dtype=np.int64)
    return vertices, faces


@pytest.fixture
def landmark_set() -> LandmarkSet:
    """Three landmarks, one a semilandmark, one label with a comma and quotes."""
    return LandmarkSet(
        points=np.array([[-17.752735914711046, 1.0 / 3.0, 5.0], [0.0, -0.1, 1e-12], [1, 2, 3]]),
        labels=("LM1", 'tip, "left"', "3"),
        descriptions=("", "Semi", "condyle"),
        coordinate_system="LPS",
        name="spec_a",
    )
