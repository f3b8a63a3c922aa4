"""Small synthetic shapes (500-1300 vertices) with their operators, built once per session."""

from __future__ import annotations

import numpy as np
import pytest
import torch

from morphvq.config import NetworkConfig, ShapeSettings

SETTINGS = ShapeSettings(n_basis=40, n_wks=32, n_complex_basis=30)


def _operators(index: int, n_vertices: int, mirror: bool = False, rotate: bool = False):
    from morphvq.geometry.precompute import compute_operators
    from morphvq.geometry.synthetic import make_specimen

    specimen = make_specimen(index, n_vertices=n_vertices, random_state=0, mirror=mirror)
    vertices = np.asarray(specimen.vertices)
    if rotate:
        angle = 0.7
        rotation = np.array(
            [[np.cos(angle), -np.sin(angle), 0], [np.sin(angle), np.cos(angle), 0], [0, 0, 1]]
        )
        vertices = vertices @ rotation.T + np.array([3.0, -2.0, 1.0])
    return compute_operators(vertices, specimen.faces, SETTINGS)


@pytest.fixture(autouse=True)
def _few_threads():
    previous = torch.get_num_threads()
    torch.set_num_threads(1)
    yield
    torch.set_num_threads(previous)


@pytest.fixture(scope="session")
def shape_settings() -> ShapeSettings:
    return SETTINGS


@pytest.fixture(scope="session")
def small_network() -> NetworkConfig:
    return NetworkConfig(width=16, n_blocks=2, out_channels=16, n_diffusion_basis=40)


@pytest.fixture(scope="session")
def train_operators():
    """Four different specimens at 500 vertices."""
    return [_operators(index, 500) for index in range(4)]


@pytest.fixture(scope="session")
def copy_pair():
    """Specimen 0, and the same specimen remeshed (1300 vertices) and rigidly moved."""
    return _operators(0, 1000), _operators(0, 1300, rotate=True)


@pytest.fixture(scope="session")
def mirror_operators():
    """Specimen 0 reflected (opposite-side mandible), same resolution as copy_pair[0]."""
    return _operators(0, 1000, mirror=True)
