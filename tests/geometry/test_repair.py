"""repair_mesh fixes each defect, logs why, and keeps vertex_map truthful."""

from __future__ import annotations

import logging

import numpy as np
import pytest
import trimesh

from morphvq.errors import MeshError
from morphvq.geometry.mesh_check import check_mesh
from morphvq.geometry.repair import prepare_mesh, repair_mesh

SOURCE = "specimen_07.ply"


@pytest.fixture
def sphere() -> tuple[np.ndarray, np.ndarray]:
    mesh = trimesh.creation.icosphere(subdivisions=2)
    return np.array(mesh.vertices, dtype=np.float64), np.array(mesh.faces, dtype=np.int64)


def _assert_map_is_truthful(result, input_vertices):
    kept = result.vertex_map >= 0
    np.testing.assert_array_equal(result.vertices[kept], input_vertices[result.vertex_map[kept]])


def _steps(result) -> list[str]:
    return [repair.step for repair in result.repairs]


def test_clean_mesh_is_untouched(sphere):
    vertices, faces = sphere
    result = repair_mesh(vertices, faces, source=SOURCE)
    assert result.repairs == ()
    np.testing.assert_array_equal(result.faces, faces)
    np.testing.assert_array_equal(result.vertex_map, np.arange(len(vertices)))


def test_nan_vertex_is_dropped_and_hole_filled(sphere, caplog):
    vertices, faces = sphere
    vertices = vertices.copy()
    vertices[7] = np.nan
    with caplog.at_level(logging.INFO, logger="morphvq.geometry.repair"):
        result = repair_mesh(vertices, faces, source=SOURCE)
    assert _steps(result)[:2] == ["nonfinite_vertices", "unreferenced_vertices"]
    assert "holes" in _steps(result)
    assert any(SOURCE in message and "NaN" in message for message in caplog.messages)
    assert 7 not in result.vertex_map
    _assert_map_is_truthful(result, vertices)
    report = check_mesh(result.vertices, result.faces)
    assert report.is_clean and report.genus == 0
    # The hole left by a valence-5/6 vertex is filled with one new centre vertex.
    assert np.count_nonzero(result.vertex_map == -1) == 1


def test_duplicate_and_degenerate_faces_are_removed(sphere, caplog):
    vertices, faces = sphere
    broken = np.vstack([faces, faces[:2], [[0, 0, 1]]])
    with caplog.at_level(logging.INFO, logger="morphvq.geometry.repair"):
        result = repair_mesh(vertices, broken, source=SOURCE)
    assert _steps(result) == ["degenerate_faces", "duplicate_faces"]
    counts = {repair.step: repair.count for repair in result.repairs}
    assert counts == {"degenerate_faces": 1, "duplicate_faces": 2}
    assert any("duplicate" in message and SOURCE in message for message in caplog.messages)
    np.testing.assert_array_equal(result.faces, faces)


def test_opposite_winding_pair_cancels(sphere):
    vertices, faces = sphere
    # A face plus its reverse is a zero-thickness membrane: both copies go, the hole is refilled.
    result = repair_mesh(vertices, np.vstack([faces, faces[5:6, ::-1]]), source=SOURCE)
    assert _steps(result) == ["duplicate_faces", "holes"]
    assert result.repairs[0].count == 2
    assert check_mesh(result.vertices, result.faces).is_clean
    assert {tuple(np.sort(face)) for face in result.faces} == {
        tuple(np.sort(face)) for face in faces
    }


def test_small_fragment_is_dropped(sphere, caplog):
    vertices, faces = sphere
    small = vertices * 0.1 + [5.0, 0.0, 0.0]
    both_vertices = np.vstack([small, vertices])
    both_faces = np.vstack([faces, faces + len(vertices)])
    with caplog.at_level(logging.INFO, logger="morphvq.geometry.repair"):
        result = repair_mesh(both_vertices, both_faces, source=SOURCE)
    assert _steps(result) == ["small_components"]
    assert any("removed 1 of 2 components" in message for message in caplog.messages)
    np.testing.assert_array_equal(result.vertex_map, np.arange(len(vertices)) + len(vertices))
    _assert_map_is_truthful(result, both_vertices)
    assert check_mesh(result.vertices, result.faces).n_components == 1


def test_stray_piece_larger_than_the_bone_is_kept_with_a_warning(sphere, caplog):
    """The biggest piece is not always the specimen: no large part is dropped silently."""
    vertices, faces = sphere
    stray = vertices * 1.5 + [6.0, 0.0, 0.0]  # 2.25 times the bone's area
    both_vertices = np.vstack([vertices, stray])
    both_faces = np.vstack([faces, faces + len(vertices)])
    with caplog.at_level(logging.WARNING, logger="morphvq.geometry.repair"):
        result = repair_mesh(both_vertices, both_faces, source=SOURCE)
    assert _steps(result) == ["large_components"]
    assert len(result.vertices) == len(both_vertices)  # the bone is still there
    assert any("kept 2 large separate pieces" in m and SOURCE in m for m in caplog.messages)
    assert check_mesh(result.vertices, result.faces).n_components == 2


def test_removed_face_is_filled(sphere):
    vertices, faces = sphere
    result = repair_mesh(vertices, faces[1:], source=SOURCE)
    assert _steps(result) == ["holes"]
    assert len(result.vertices) == len(vertices)  # a 3-edge loop needs no centre vertex
    report = check_mesh(result.vertices, result.faces)
    assert report.is_clean and report.volume > 0


def test_fill_holes_off_leaves_the_hole(sphere):
    vertices, faces = sphere
    result = repair_mesh(vertices, faces[1:], fill_holes=False)
    assert check_mesh(result.vertices, result.faces).n_boundary_loops == 1


def test_inconsistent_and_inward_faces_are_flipped(sphere):
    vertices, faces = sphere
    flipped = faces[:, ::-1].copy()
    flipped[10] = faces[10]  # one face now disagrees with all the others
    result = repair_mesh(vertices, flipped, source=SOURCE)
    assert _steps(result) == ["orientation", "outward_normals"]
    report = check_mesh(result.vertices, result.faces)
    assert report.is_oriented and report.volume > 0


def test_pinched_vertex_is_split(sphere):
    vertices, faces = sphere
    second = vertices + [0.0, 0.0, 2.0]
    second_faces = faces + len(vertices)
    second_faces[second_faces == len(vertices)] = 0
    all_vertices = np.vstack([vertices, second])
    result = repair_mesh(all_vertices, np.vstack([faces, second_faces]), drop_fragments=False)
    assert "non_manifold_vertices" in _steps(result)
    report = check_mesh(result.vertices, result.faces)
    assert report.is_manifold and report.n_components == 2
    assert np.count_nonzero(result.vertex_map == 0) == 2  # the split vertex appears twice
    _assert_map_is_truthful(result, all_vertices)


def test_non_manifold_edge_is_resolved_without_pymeshfix(sphere):
    """A fin on a sphere edge: the fin face goes, the sphere stays closed and untouched."""
    vertices, faces = sphere
    a, b = faces[0, 0], faces[0, 1]
    vertices = np.vstack([vertices, [[0.0, 0.0, 3.0]], [[0.0, 0.1, 3.0]]])
    n = len(vertices)
    fin = [[b, a, n - 2], [a, n - 1, n - 2]]
    assert check_mesh(vertices, np.vstack([faces, fin])).n_non_manifold_edges == 1
    result = repair_mesh(vertices, np.vstack([faces, fin]), source=SOURCE)
    assert "non_manifold_edges" in _steps(result)
    report = check_mesh(result.vertices, result.faces)
    assert report.is_clean
    assert len(result.faces) == len(faces)
    assert set(map(frozenset, result.vertex_map[result.faces].tolist())) == set(
        map(frozenset, faces.tolist())
    )


def test_duplicate_sheet_on_an_edge_keeps_the_oriented_pair():
    """Three faces on one edge, two of them forming a consistently oriented sheet."""
    box = trimesh.creation.box()
    vertices, faces = np.array(box.vertices), np.array(box.faces)
    a, b = faces[0, 0], faces[0, 1]
    vertices = np.vstack([vertices, [[0.0, 0.0, 5.0]]])
    extra = np.array([[a, b, len(vertices) - 1]])  # same direction as face 0: not a partner
    result = repair_mesh(vertices, np.vstack([faces, extra]), source=SOURCE)
    report = check_mesh(result.vertices, result.faces)
    assert report.is_clean and len(result.faces) == 12


def test_missing_pymeshfix_names_the_extra(sphere, monkeypatch):
    import sys

    monkeypatch.setitem(sys.modules, "pymeshfix", None)  # import now raises ImportError
    vertices, faces = sphere
    with pytest.raises(MeshError, match=r"morphvq\[repair\]"):
        repair_mesh(vertices, faces[1:], fill_holes=False, use_pymeshfix=True, source=SOURCE)


def test_unusable_mesh_gives_one_line_error():
    vertices = np.array([[0.0, 0, 0], [1, 0, 0], [0, 1, 0], [np.nan, 0, 0]])
    faces = np.array([[0, 1, 3], [0, 0, 2]])
    with pytest.raises(MeshError) as caught:
        repair_mesh(vertices, faces, source=SOURCE)
    message = str(caught.value)
    assert "\n" not in message and message.startswith(f"{SOURCE}: nothing usable left")


def test_bad_shapes_are_reported():
    with pytest.raises(MeshError, match="triangulate"):
        repair_mesh(np.zeros((4, 3)), np.zeros((2, 4), dtype=np.int64), source=SOURCE)
    with pytest.raises(MeshError, match="out of range"):
        repair_mesh(np.zeros((4, 3)), np.array([[0, 1, 9]]), source=SOURCE)


def test_prepare_mesh_reports_and_decimates(sphere):
    big = trimesh.creation.icosphere(subdivisions=4)
    vertices = np.array(big.vertices)
    faces = np.vstack([big.faces[1:], big.faces[2:3]])  # one hole, one duplicate
    prepared = prepare_mesh(vertices, faces, target_vertices=600, source=SOURCE)
    assert prepared.report_before.n_boundary_loops == 1
    assert prepared.report_before.n_duplicate_faces == 1
    assert prepared.report_after.is_clean
    assert abs(prepared.report_after.n_vertices - 600) <= 30
    assert prepared.vertex_map is None
    assert [repair.step for repair in prepared.repairs][-1] == "decimate"


def test_prepare_mesh_without_target_keeps_map(sphere):
    vertices, faces = sphere
    prepared = prepare_mesh(vertices, faces[1:])
    np.testing.assert_array_equal(prepared.vertex_map, np.arange(len(vertices)))
    assert prepared.report_after.is_clean and not prepared.report_before.is_closed
