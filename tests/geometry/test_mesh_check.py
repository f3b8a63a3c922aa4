"""Each MeshReport field on small meshes with one known defect each."""

from __future__ import annotations

import time

import numpy as np
import pytest
import trimesh

from morphvq.errors import MeshError
from morphvq.geometry.mesh_check import check_mesh


def _arrays(mesh: trimesh.Trimesh) -> tuple[np.ndarray, np.ndarray]:
    return np.array(mesh.vertices, dtype=np.float64), np.array(mesh.faces, dtype=np.int64)


@pytest.fixture
def sphere() -> tuple[np.ndarray, np.ndarray]:
    return _arrays(trimesh.creation.icosphere(subdivisions=2))


def test_clean_sphere_report(sphere):
    vertices, faces = sphere
    report = check_mesh(vertices, faces)
    assert report.n_vertices == 162 and report.n_faces == 320
    assert report.n_components == 1
    assert report.n_boundary_edges == 0 and report.n_boundary_loops == 0
    assert report.n_non_manifold_edges == 0 and report.n_non_manifold_vertices == 0
    assert report.n_degenerate_faces == 0 and report.n_duplicate_faces == 0
    assert report.n_unreferenced_vertices == 0 and report.n_nonfinite_vertices == 0
    assert report.euler_characteristic == 2 and report.genus == 0
    assert report.is_closed and report.is_manifold and report.is_oriented and report.is_clean
    mesh = trimesh.Trimesh(vertices, faces, process=False)
    assert report.area == pytest.approx(mesh.area)
    assert report.volume == pytest.approx(mesh.volume) and report.volume > 0


def test_cube_area_and_volume():
    vertices, faces = _arrays(trimesh.creation.box(extents=(1.0, 2.0, 3.0)))
    report = check_mesh(vertices, faces)
    assert report.area == pytest.approx(22.0)
    assert report.volume == pytest.approx(6.0)
    assert report.genus == 0


def test_removed_face_gives_one_boundary_loop(sphere):
    vertices, faces = sphere
    report = check_mesh(vertices, faces[1:])
    assert report.n_boundary_edges == 3 and report.n_boundary_loops == 1
    assert not report.is_closed and report.volume is None
    assert report.euler_characteristic == 1
    assert report.genus == 0  # a disc: 2C - chi - b = 2 - 1 - 1 = 0


def test_two_disjoint_spheres_are_two_components(sphere):
    vertices, faces = sphere
    both_vertices = np.vstack([vertices, vertices + [5.0, 0.0, 0.0]])
    both_faces = np.vstack([faces, faces + len(vertices)])
    report = check_mesh(both_vertices, both_faces)
    assert report.n_components == 2
    assert report.euler_characteristic == 4 and report.genus == 0
    assert not report.is_clean


def test_torus_has_genus_one():
    vertices, faces = _arrays(trimesh.creation.torus(major_radius=1.0, minor_radius=0.3))
    report = check_mesh(vertices, faces)
    assert report.euler_characteristic == 0 and report.genus == 1 and report.is_closed


def test_three_faces_on_one_edge_are_non_manifold(sphere):
    vertices, faces = sphere
    a, b = faces[0, 0], faces[0, 1]
    vertices = np.vstack([vertices, [[0.0, 0.0, 3.0]]])
    faces = np.vstack([faces, [[b, a, len(vertices) - 1]]])
    report = check_mesh(vertices, faces)
    assert report.n_non_manifold_edges == 1
    assert not report.is_manifold and report.genus is None
    assert report.n_boundary_edges == 2


def test_pinched_vertex_is_non_manifold(sphere):
    vertices, faces = sphere
    # A second sphere whose vertex 0 is replaced by the first sphere's vertex 0 (pinched).
    offset = vertices[0] * 2.0
    second = vertices + offset
    second_faces = faces + len(vertices)
    second_faces[second_faces == len(vertices)] = 0  # the touching vertex 0 is shared
    report = check_mesh(np.vstack([vertices, second]), np.vstack([faces, second_faces]))
    assert report.n_non_manifold_vertices == 1 and report.n_non_manifold_edges == 0
    assert report.n_unreferenced_vertices == 1
    assert not report.is_manifold and report.n_components == 1


def test_duplicate_and_degenerate_faces(sphere):
    vertices, faces = sphere
    extra = np.array([faces[3], faces[3][::-1], [0, 0, 1]])
    # A zero-area face on three distinct collinear vertices.
    collinear = np.array([[10.0, 0, 0], [11.0, 0, 0], [12.0, 0, 0]])
    vertices = np.vstack([vertices, collinear])
    n = len(vertices)
    faces = np.vstack([faces, extra, [[n - 3, n - 2, n - 1]]])
    report = check_mesh(vertices, faces)
    assert report.n_duplicate_faces == 2
    assert report.n_degenerate_faces == 2


def test_nan_vertex_and_unreferenced_vertex(sphere):
    vertices, faces = sphere
    vertices = np.vstack([vertices, [[0.0, 0.0, 9.0]]])
    vertices[5, 1] = np.nan
    report = check_mesh(vertices, faces)
    assert report.n_nonfinite_vertices == 1
    assert report.n_unreferenced_vertices == 1
    assert np.isfinite(report.area)


def test_flipped_face_is_inconsistent(sphere):
    vertices, faces = sphere
    faces = faces.copy()
    faces[0] = faces[0][::-1]
    report = check_mesh(vertices, faces)
    assert report.n_inconsistent_edges == 3 and not report.is_oriented


def test_as_dict_round_trips_fields(sphere):
    report = check_mesh(*sphere)
    values = report.as_dict()
    assert values["n_faces"] == 320 and values["genus"] == 0
    assert set(values) >= {"n_vertices", "area", "is_closed", "n_boundary_loops"}


def test_bad_face_index_is_reported(sphere):
    vertices, faces = sphere
    faces = faces.copy()
    faces[0, 0] = len(vertices)
    with pytest.raises(MeshError, match="face indices must lie in"):
        check_mesh(vertices, faces)
    with pytest.raises(MeshError, match="faces must be"):
        check_mesh(vertices, faces[:, :2])


def test_report_is_fast_on_12k_vertices():
    mesh = trimesh.creation.icosphere(subdivisions=5)  # 10,242 vertices
    vertices, faces = _arrays(mesh)
    check_mesh(vertices, faces)
    start = time.perf_counter()
    check_mesh(vertices, faces)
    # 50 ms is the target on an idle core; the bound leaves room for a shared CI machine.
    assert time.perf_counter() - start < 0.5
