"""decimate_to_vertices hits the vertex target and keeps closed surfaces closed."""

from __future__ import annotations

import numpy as np
import pytest
import trimesh

from morphvq.errors import MeshError
from morphvq.geometry.decimate import decimate_to_vertices
from morphvq.geometry.mesh_check import check_mesh


@pytest.mark.parametrize(
    ("mesh", "target"),
    [
        (trimesh.creation.icosphere(subdivisions=5), 2000),
        (trimesh.creation.icosphere(subdivisions=4), 321),
        (trimesh.creation.torus(1.0, 0.3, major_sections=96, minor_sections=48), 1200),
    ],
    ids=["sphere-2000", "sphere-321", "torus-1200"],
)
def test_target_within_five_percent_and_still_closed(mesh, target):
    before = check_mesh(mesh.vertices, mesh.faces)
    vertices, faces = decimate_to_vertices(mesh.vertices, mesh.faces, target)
    assert abs(len(vertices) - target) <= 0.05 * target
    after = check_mesh(vertices, faces)
    assert after.is_closed and after.is_manifold and after.is_oriented
    assert after.genus == before.genus and after.n_components == 1
    assert after.volume == pytest.approx(before.volume, rel=0.02)
    assert vertices.dtype == np.float64 and faces.dtype == np.int64


def test_open_mesh_reaches_target():
    grid = trimesh.creation.icosphere(subdivisions=5)
    keep = grid.vertices[grid.faces].mean(axis=1)[:, 2] > 0  # open hemisphere
    vertices, faces = decimate_to_vertices(grid.vertices, grid.faces[keep], 800)
    assert abs(len(vertices) - 800) <= 40
    assert check_mesh(vertices, faces).n_unreferenced_vertices == 0


def test_at_or_below_target_is_a_no_op():
    mesh = trimesh.creation.icosphere(subdivisions=2)
    vertices, faces = decimate_to_vertices(mesh.vertices, mesh.faces, len(mesh.vertices))
    np.testing.assert_array_equal(vertices, mesh.vertices)
    np.testing.assert_array_equal(faces, mesh.faces)


def test_too_small_target_is_rejected():
    mesh = trimesh.creation.icosphere(subdivisions=2)
    with pytest.raises(MeshError, match="at least 4"):
        decimate_to_vertices(mesh.vertices, mesh.faces, 3)
