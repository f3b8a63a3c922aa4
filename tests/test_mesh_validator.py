"""One mesh validator behind every entry point: same error, same words, the file named.

Each malformed ``(vertices, faces)`` pair is passed to every function that receives mesh
arrays (the file reader, ``MeshData``, the writer, the mesh report, repair, prepare,
decimation, operator precomputation and rendering). Each must raise a ``MeshError`` whose
message is the validator's own, with the caller's file name in front; the cases an entry
point deliberately accepts (NaN vertices for repair, an empty mesh for the report, ...) are
listed in ``ACCEPTS``. A valid mesh passes through the validator unchanged.
"""

from __future__ import annotations

from pathlib import Path

import numpy as np
import pytest
import trimesh
from matplotlib.figure import Figure

from morphvq.config import ShapeSettings
from morphvq.errors import MeshError
from morphvq.geometry import (
    check_mesh,
    compute_operators,
    decimate_to_vertices,
    prepare_mesh,
    repair_mesh,
)
from morphvq.io import MeshData, read_mesh, validate_mesh_arrays, write_mesh
from morphvq.io.mesh_arrays import validate_mesh_arrays as validator_itself
from morphvq.visualisation import render_mesh

SOURCE = "specimen_042.ply"
TINY = ShapeSettings(n_basis=8, n_complex_basis=6, n_wks=4)

_SPHERE = trimesh.creation.icosphere(subdivisions=1)  # 42 vertices, 80 faces
VERTICES = np.array(_SPHERE.vertices, dtype=np.float64)
FACES = np.array(_SPHERE.faces, dtype=np.int64)


def _with_face(row: int, face: list[int]) -> np.ndarray:
    faces = FACES.copy()
    faces[row] = face
    return faces


def _with_nan(row: int) -> np.ndarray:
    vertices = VERTICES.copy()
    vertices[row, 1] = np.nan
    return vertices


# case -> (vertices, faces, the validator's message after "<source>: ")
BAD = {
    "vertices_2d": (
        VERTICES[:, :2],
        FACES,
        "vertices must have shape (n_vertices, 3), got (42, 2); only 3D meshes are supported",
    ),
    "quads": (
        VERTICES,
        np.hstack([FACES, FACES[:, :1]]),
        "faces must be an (n_faces, 3) array of triangles, got shape (80, 4); "
        "triangulate the mesh first",
    ),
    "float_faces": (
        VERTICES,
        FACES.astype(np.float64),
        "face indices must be integers, got float64; "
        "cast them with faces.astype(np.int64) if they are whole numbers",
    ),
    "index_above_range": (
        VERTICES,
        _with_face(5, [0, 1, 49]),
        "face indices must lie in [0, 41] for 42 vertices, found range [0, 49]: 1 face(s) out "
        "of range (first: face 5); the file is corrupt or its faces are 1-based",
    ),
    "negative_index": (
        VERTICES,
        _with_face(3, [0, 1, -1]),
        "face indices must lie in [0, 41] for 42 vertices, found range [-1, 41]: 1 face(s) out "
        "of range (first: face 3); the file is corrupt or its faces are 1-based",
    ),
    "nan_vertex": (
        _with_nan(7),
        FACES,
        "1 of 42 vertex rows are not finite (1 NaN, 0 infinite); run `morphvq prepare` on it, "
        "which repairs or removes bad vertices and faces",
    ),
    "repeated_vertex": (
        VERTICES,
        _with_face(2, [0, 0, 1]),
        "1 degenerate face(s) repeat a vertex (first: face 2); run `morphvq prepare` on it, "
        "which repairs or removes bad vertices and faces",
    ),
    "no_faces": (
        VERTICES,
        FACES[:0],
        "the mesh has no faces (a point cloud); morphvq needs a triangle surface, reconstruct "
        "one (e.g. Poisson reconstruction) before landmarking",
    ),
    "no_vertices": (
        VERTICES[:0],
        FACES[:0],
        "the mesh has no vertices; check that the file is not empty",
    ),
}


def _render(vertices, faces, source):
    return render_mesh(Figure().add_subplot(1, 1, 1), vertices, faces, source=source)


# entry point -> call(vertices, faces, folder for written files)
ENTRY_POINTS = {
    "validate_mesh_arrays": lambda v, f, tmp: validate_mesh_arrays(v, f, SOURCE),
    "MeshData": lambda v, f, tmp: MeshData(v, f, source=SOURCE),
    "write_mesh": lambda v, f, tmp: write_mesh(tmp / SOURCE, v, f),
    "check_mesh": lambda v, f, tmp: check_mesh(v, f, SOURCE),
    "repair_mesh": lambda v, f, tmp: repair_mesh(v, f, source=SOURCE),
    "prepare_mesh": lambda v, f, tmp: prepare_mesh(v, f, source=SOURCE),
    "compute_operators": lambda v, f, tmp: compute_operators(v, f, TINY, source=SOURCE),
    "render_mesh": lambda v, f, tmp: _render(v, f, SOURCE),
    "decimate_to_vertices": lambda v, f, tmp: decimate_to_vertices(v, f, 30),
}


def _where(entry: str, tmp_path: Path) -> str:
    """The name an entry point's messages start with."""
    if entry == "write_mesh":
        return str(tmp_path / SOURCE)
    if entry == "decimate_to_vertices":
        return "mesh"  # takes no file name; its callers (prepare_mesh, mesh_from_labels) add one
    return SOURCE


# What each entry point accepts on purpose, beyond a well-formed mesh.
ACCEPTS = {
    "validate_mesh_arrays": set(),
    "write_mesh": set(),
    "MeshData": {"nan_vertex", "repeated_vertex"},  # read_mesh(validate=False) feeds repair
    "check_mesh": {"nan_vertex", "repeated_vertex", "no_faces", "no_vertices"},  # counted
    "repair_mesh": {"nan_vertex", "repeated_vertex"},  # removed
    "prepare_mesh": {"nan_vertex", "repeated_vertex"},  # removed
    "compute_operators": {"repeated_vertex"},  # zero-area faces get clamped weights
    "render_mesh": {"repeated_vertex"},
    "decimate_to_vertices": {"repeated_vertex"},
}

REJECTED = [
    pytest.param(entry, case, id=f"{entry}-{case}")
    for entry in ENTRY_POINTS
    for case in BAD
    if case not in ACCEPTS[entry]
]


@pytest.mark.parametrize(("entry", "case"), REJECTED)
def test_every_entry_point_gives_the_validators_message(tmp_path, entry, case):
    vertices, faces, message = BAD[case]
    with pytest.raises(MeshError) as caught:
        ENTRY_POINTS[entry](vertices, faces, tmp_path)
    assert str(caught.value) == f"{_where(entry, tmp_path)}: {message}"
    assert isinstance(caught.value, ValueError)  # render_mesh used to raise ValueError
    assert not list(tmp_path.iterdir())  # the writer left nothing behind


def _ascii_ply(path: Path, vertices: np.ndarray, faces: np.ndarray) -> Path:
    header = (
        f"ply\nformat ascii 1.0\nelement vertex {len(vertices)}\nproperty double x\n"
        f"property double y\nproperty double z\nelement face {len(faces)}\n"
        "property list uchar int vertex_indices\nend_header\n"
    )
    rows = "".join(f"{x!r} {y!r} {z!r}\n" for x, y, z in vertices.tolist())
    rows += "".join(f"3 {a} {b} {c}\n" for a, b, c in faces.tolist())
    path.write_text(header + rows)
    return path


@pytest.mark.parametrize(
    "case", ["index_above_range", "negative_index", "nan_vertex", "repeated_vertex"]
)
def test_reader_gives_the_validators_message(tmp_path, case):
    vertices, faces, message = BAD[case]
    path = _ascii_ply(tmp_path / SOURCE, vertices, faces)
    with pytest.raises(MeshError) as caught:
        read_mesh(path)
    assert str(caught.value) == f"{path}: {message}"


def test_reader_leaves_nan_and_repeated_vertices_to_repair_when_asked(tmp_path):
    path = _ascii_ply(tmp_path / SOURCE, _with_nan(7), _with_face(2, [0, 0, 1]))
    mesh = read_mesh(path, validate=False)
    assert np.isnan(mesh.vertices[7, 1]) and mesh.faces[2].tolist() == [0, 0, 1]
    out_of_range = _ascii_ply(tmp_path / "out.ply", VERTICES, _with_face(5, [0, 1, 49]))
    with pytest.raises(MeshError, match=r"out\.ply: face indices must lie in \[0, 41\]"):
        read_mesh(out_of_range, validate=False)  # structure is always checked


def test_reader_says_point_cloud(tmp_path):
    path = _ascii_ply(tmp_path / SOURCE, VERTICES, FACES[:0])
    with pytest.raises(MeshError, match=rf"{SOURCE}: .*no faces \(a point cloud\)"):
        read_mesh(path)


def test_accepted_cases_reach_the_stage_that_handles_them():
    report = check_mesh(*BAD["nan_vertex"][:2])
    assert report.n_nonfinite_vertices == 1
    assert check_mesh(*BAD["repeated_vertex"][:2]).n_degenerate_faces == 1
    assert check_mesh(*BAD["no_faces"][:2]).n_faces == 0
    assert check_mesh(VERTICES, []).n_unreferenced_vertices == len(VERTICES)
    repaired = repair_mesh(*BAD["nan_vertex"][:2], source=SOURCE)
    assert np.isfinite(repaired.vertices).all()
    assert [r.step for r in repaired.repairs][0] == "nonfinite_vertices"
    assert MeshData(*BAD["nan_vertex"][:2]).n_vertices == len(VERTICES)


def test_valid_mesh_passes_unchanged():
    vertices, faces = VERTICES.copy(), FACES.copy()
    checked_vertices, checked_faces = validator_itself(vertices, faces, SOURCE)
    assert checked_vertices is vertices and checked_faces is faces  # no copy, no change
    np.testing.assert_array_equal(vertices, VERTICES)
    np.testing.assert_array_equal(faces, FACES)
    narrow_vertices, narrow_faces = validate_mesh_arrays(
        VERTICES.astype(np.float32), FACES.astype(np.int32)
    )
    assert narrow_vertices.dtype == np.float64 and narrow_faces.dtype == np.int64
    np.testing.assert_array_equal(narrow_vertices, VERTICES.astype(np.float32))
    np.testing.assert_array_equal(narrow_faces, FACES)
    lists = validate_mesh_arrays(VERTICES.tolist(), FACES.tolist())
    np.testing.assert_array_equal(lists[0], VERTICES)
    np.testing.assert_array_equal(lists[1], FACES)


@pytest.mark.parametrize("entry", sorted(ENTRY_POINTS))
def test_valid_mesh_goes_through_every_entry_point(tmp_path, entry):
    vertices, faces = VERTICES.copy(), FACES.copy()
    ENTRY_POINTS[entry](vertices, faces, tmp_path)
    np.testing.assert_array_equal(vertices, VERTICES)  # inputs are never modified
    np.testing.assert_array_equal(faces, FACES)


def test_fractional_faces_are_refused_not_rounded():
    with pytest.raises(MeshError, match="face indices must be integers"):
        repair_mesh(VERTICES, FACES + 0.5, source=SOURCE)


@pytest.mark.parametrize(
    ("vertices", "faces", "words"),
    [
        ([[0, 0, 0], [1, 0]], [[0, 1, 2]], "vertices cannot be read as one array"),
        (VERTICES, [[0, 1, 2], [0, 1]], "faces cannot be read as one array"),
        (VERTICES + 0j, FACES, "vertex coordinates must be real numbers, got complex128"),
        (VERTICES > 0, FACES, "vertex coordinates must be real numbers, got bool"),
    ],
)
def test_arrays_that_are_not_numeric_meshes(vertices, faces, words):
    with pytest.raises(MeshError, match=rf"^{SOURCE}: {words}"):
        validate_mesh_arrays(vertices, faces, SOURCE)
