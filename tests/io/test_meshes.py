"""Mesh reading, writing and validation."""

from __future__ import annotations

import logging

import numpy as np
import pytest

from morphvq.errors import MeshError
from morphvq.io import (
    SUPPORTED_MESH_EXTENSIONS,
    MeshData,
    read_mesh,
    validate_mesh_arrays,
    write_mesh,
)
from morphvq.io import meshes as meshes_module

EXACT_FORMATS = (".ply", ".obj", ".off", ".vtk", ".vtu")


@pytest.mark.parametrize("extension", EXACT_FORMATS)
def test_round_trip_is_exact(tmp_path, tetrahedron, extension):
    vertices, faces = tetrahedron
    path = write_mesh(tmp_path / f"mesh{extension}", vertices, faces)
    mesh = read_mesh(path)
    assert mesh.vertices.dtype == np.float64 and mesh.faces.dtype == np.int64
    np.testing.assert_array_equal(mesh.vertices, vertices)
    np.testing.assert_array_equal(mesh.faces, faces)
    assert mesh.source == str(path)
    assert not list(tmp_path.glob(".*")), "atomic write left a temporary file behind"


def test_stl_round_trip_keeps_triangles(tmp_path, tetrahedron):
    vertices, faces = tetrahedron
    mesh = read_mesh(write_mesh(tmp_path / "mesh.stl", vertices, faces))
    # STL has no shared vertices and stores float32: compare the triangles' corners.
    np.testing.assert_allclose(mesh.vertices[mesh.faces], vertices[faces], atol=1e-7)


def test_arrays_are_read_only(tetrahedron):
    mesh = MeshData(*tetrahedron)
    with pytest.raises(ValueError):
        mesh.vertices[0, 0] = 5.0
    with pytest.raises(ValueError):
        mesh.faces[0, 0] = 1
    assert (mesh.n_vertices, mesh.n_faces) == (4, 4)


def test_duplicate_and_unused_vertices_are_kept(tmp_path):
    # trimesh's default processing would merge vertex 3 into 0 and drop vertex 1.
    path = tmp_path / "dup.obj"
    path.write_text("v 0 0 0\nv 9 9 9\nv 1 0 0\nv 0 0 0\nv 0 1 0\nf 1 3 5\nf 4 5 3\n")
    mesh = read_mesh(path)
    assert mesh.n_vertices == 5
    np.testing.assert_array_equal(mesh.faces, [[0, 2, 4], [3, 4, 2]])


def test_quads_are_triangulated_with_a_note(tmp_path, caplog):
    path = tmp_path / "quad.off"
    path.write_text("OFF\n4 1 0\n0 0 0\n1 0 0\n1 1 0\n0 1 0\n4 0 1 2 3\n")
    with caplog.at_level(logging.INFO, logger="morphvq.io.meshes"):
        mesh = read_mesh(path)
    assert mesh.n_faces == 2
    assert "split 1 polygon faces into 2 triangles" in caplog.text


@pytest.mark.realdata
def test_real_meshes_round_trip(mandible_dir, tmp_path):
    for path in sorted((mandible_dir / "test103" / "meshes").glob("*_Model.ply"))[:3]:
        mesh = read_mesh(path)
        assert mesh.vertices.shape == (12000, 3)
        assert mesh.faces.shape == (23996, 3)
        again = read_mesh(write_mesh(tmp_path / path.name, mesh.vertices, mesh.faces))
        np.testing.assert_array_equal(again.vertices, mesh.vertices)
        np.testing.assert_array_equal(again.faces, mesh.faces)


@pytest.mark.realdata
def test_truncated_real_ply(mandible_dir, tmp_path):
    data = (mandible_dir / "test103" / "meshes" / "152_10_Model.ply").read_bytes()
    cut = tmp_path / "cut.ply"
    cut.write_bytes(data[: len(data) // 2])
    with pytest.raises(MeshError, match=r"cut\.ply: cannot parse .*truncated or corrupt"):
        read_mesh(cut)


@pytest.mark.parametrize("keep", [0.5, 0.999])
def test_truncated_generated_ply(tmp_path, tetrahedron, keep):
    path = write_mesh(tmp_path / "whole.ply", *tetrahedron)
    data = path.read_bytes()
    cut = tmp_path / "cut.ply"
    cut.write_bytes(data[: int(len(data) * keep)])
    with pytest.raises(MeshError, match="truncated or corrupt.*re-export"):
        read_mesh(cut)


def test_missing_file(tmp_path):
    with pytest.raises(MeshError, match="not found; check the path"):
        read_mesh(tmp_path / "absent.ply")


def test_unknown_extension_lists_supported(tmp_path):
    path = tmp_path / "mesh.xyz"
    path.write_text("0 0 0\n")
    with pytest.raises(MeshError, match=r"unsupported mesh extension '\.xyz'.*\.ply, \.obj"):
        read_mesh(path)
    with pytest.raises(MeshError, match="cannot write mesh extension"):
        write_mesh(tmp_path / "out.xyz", np.zeros((3, 3)), [[0, 1, 2]])


def test_empty_file(tmp_path):
    path = tmp_path / "empty.ply"
    path.write_bytes(b"")
    with pytest.raises(MeshError, match="empty"):
        read_mesh(path)


def test_point_cloud(tmp_path):
    path = tmp_path / "cloud.ply"
    path.write_text(
        "ply\nformat ascii 1.0\nelement vertex 3\nproperty float x\nproperty float y\n"
        "property float z\nend_header\n0 0 0\n1 0 0\n0 1 0\n"
    )
    with pytest.raises(MeshError, match="3 points but no faces .*point cloud"):
        read_mesh(path)


def test_text_that_is_no_mesh(tmp_path):
    path = tmp_path / "notes.obj"
    path.write_text("hello\nworld\n")
    with pytest.raises(MeshError, match="no triangles could be read"):
        read_mesh(path)


def test_nan_vertices_need_repair_but_load_without_validation(tmp_path):
    path = tmp_path / "nan.obj"
    path.write_text("v nan 0 0\nv 1 0 inf\nv 1 1 0\nv 0 1 0\nf 1 2 3\nf 1 3 4\n")
    with pytest.raises(MeshError, match=r"2 of 4 vertex rows are not finite \(1 NaN, 1 infinite\)"):
        read_mesh(path)
    with pytest.raises(MeshError, match="morphvq prepare"):
        read_mesh(path)
    mesh = read_mesh(path, validate=False)
    assert np.isnan(mesh.vertices[0, 0]) and np.isinf(mesh.vertices[1, 2])


def test_out_of_range_face_in_file_is_an_error_even_without_validation(tmp_path):
    path = tmp_path / "bad.obj"
    path.write_text("v 0 0 0\nv 1 0 0\nv 1 1 0\nf 1 2 9\n")
    with pytest.raises(MeshError, match="bad.obj"):
        read_mesh(path, validate=False)


def test_validator_catches_index_above_range():
    vertices = np.zeros((4, 3))
    faces = np.array([[0, 1, 2], [1, 2, 99]])
    with pytest.raises(MeshError, match=r"\[0, 3\] for 4 vertices, found range \[0, 99\].*face 1"):
        validate_mesh_arrays(vertices, faces, "toy.ply")


def test_validator_catches_negative_index():
    faces = np.array([[0, 1, 2], [-1, 2, 3]])
    with pytest.raises(MeshError, match=r"toy.ply: .*found range \[-1, 3\]"):
        validate_mesh_arrays(np.zeros((4, 3)), faces, "toy.ply")


@pytest.mark.parametrize(
    ("vertices", "faces", "message"),
    [
        (np.zeros((4, 2)), [[0, 1, 2]], r"vertices must have shape \(n_vertices, 3\)"),
        (np.zeros((0, 3)), np.zeros((0, 3), int), "no vertices"),
        (np.zeros((4, 3)), [[0, 1, 2, 3]], "triangulate"),
        (np.zeros((4, 3)), np.zeros((0, 3), int), "point cloud"),
        (np.zeros((4, 3)), [[0.0, 1.0, 2.0]], "must be integers"),
        (np.ones((4, 3)), [[0, 1, 1]], "1 degenerate face"),
    ],
)
def test_validator_messages(vertices, faces, message):
    with pytest.raises(MeshError, match=message):
        validate_mesh_arrays(np.asarray(vertices), np.asarray(faces), "toy.ply")


def test_validator_skips_geometry_when_asked():
    vertices = np.array([[np.nan, 0, 0], [1, 0, 0], [0, 1, 0]])
    validate_mesh_arrays(vertices, np.array([[0, 1, 2]]), "toy.ply", allow_nonfinite=True)
    with pytest.raises(MeshError, match="1 NaN"):
        validate_mesh_arrays(vertices, np.array([[0, 1, 2]]), "toy.ply")
    validate_mesh_arrays(np.ones((3, 3)), np.array([[0, 1, 1]]), "toy.ply", allow_repeated=True)


def test_write_rejects_invalid_arrays(tmp_path):
    with pytest.raises(MeshError, match="out.ply: face indices"):
        write_mesh(tmp_path / "out.ply", np.zeros((4, 3)), [[0, 1, 99]])
    assert not list(tmp_path.iterdir())


def test_vtp_without_vtk_names_the_package(tmp_path, tetrahedron, monkeypatch):
    import builtins

    real_import = builtins.__import__

    def no_vtk(name, *args, **kwargs):
        if name == "vtk" or name.startswith("vtk."):
            raise ImportError("no vtk")
        return real_import(name, *args, **kwargs)

    monkeypatch.setattr(builtins, "__import__", no_vtk)
    target = tmp_path / "mesh.vtp"
    with pytest.raises(MeshError, match=r"mesh\.vtp: .*pip install vtk"):
        write_mesh(target, *tetrahedron)
    target.write_text("<VTKFile/>")
    with pytest.raises(MeshError, match="pip install vtk"):
        read_mesh(target)
    assert ".vtp" in SUPPORTED_MESH_EXTENSIONS


def test_meshio_volume_cells_are_rejected(tmp_path):
    import meshio

    path = tmp_path / "volume.vtu"
    points = np.array([[0, 0, 0], [1, 0, 0], [0, 1, 0], [0, 0, 1]], dtype=float)
    meshio.write(str(path), meshio.Mesh(points, [("tetra", np.array([[0, 1, 2, 3]]))]))
    with pytest.raises(MeshError, match=r"no surface faces found \(cell types: tetra\)"):
        read_mesh(path)


def test_meshio_quads_are_triangulated(tmp_path):
    import meshio

    path = tmp_path / "quad.vtk"
    points = np.array([[0, 0, 0], [1, 0, 0], [1, 1, 0], [0, 1, 0]], dtype=float)
    meshio.write(str(path), meshio.Mesh(points, [("quad", np.array([[0, 1, 2, 3]]))]))
    mesh = read_mesh(path)
    np.testing.assert_array_equal(mesh.faces, [[0, 1, 2], [0, 2, 3]])


def test_declared_counts_parse_headers(tmp_path):
    path = tmp_path / "a.off"
    path.write_text("OFF # comment\n# another\n4 1 0\n")
    assert meshes_module._declared_counts(path, ".off") == (4, 1)


def test_truncated_ascii_ply_is_not_read_as_a_smaller_mesh(tmp_path):
    vertices = np.array([[0, 0, 0], [1, 0, 0], [0, 1, 0], [0, 0, 1]], dtype=float)
    faces = [[0, 2, 1], [0, 1, 3], [0, 3, 2], [1, 2, 3]]
    header = (
        "ply\nformat ascii 1.0\nelement vertex 4\nproperty double x\nproperty double y\n"
        "property double z\nelement face 4\nproperty list uchar int vertex_indices\nend_header\n"
    )
    body = "".join(f"{x} {y} {z}\n" for x, y, z in vertices)
    body += "".join(f"3 {a} {b} {c}\n" for a, b, c in faces[:2])
    path = tmp_path / "cut.ply"
    path.write_text(header + body)
    with pytest.raises(MeshError, match="declares 4 faces but only 2 triangles were read"):
        read_mesh(path)


def test_multi_object_obj_keeps_vertex_order(tmp_path):
    path = tmp_path / "multi.obj"
    path.write_text(
        "o one\nv 0 0 0\nv 1 0 0\nv 0 1 0\nv 5 5 5\no two\nv 0 0 1\nv 2 2 2\n"
        "f 4 5 6\no three\nf 1 2 3\n"
    )
    mesh = read_mesh(path)
    np.testing.assert_array_equal(mesh.vertices[[3, 5]], [[5, 5, 5], [2, 2, 2]])
    assert sorted(map(tuple, mesh.faces.tolist())) == [(0, 1, 2), (3, 4, 5)]
