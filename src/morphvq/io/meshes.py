"""Mesh files in and out, with vertex order kept exactly as stored.

Landmark transfer refers to vertices by index, so a loader that merges duplicate vertices or
drops unused ones silently corrupts every downstream result. Every reader here therefore keeps
the file's vertex order and coordinates, and every failure is a :class:`~morphvq.errors.MeshError`
that names the file and the fix instead of a parser traceback. The checks of the arrays
themselves are :func:`~morphvq.io.mesh_arrays.validate_mesh_arrays`, shared with every other
stage (re-exported here).

Why one module of about 550 lines: the mesh format table: every reader and writer with its declared-count check, in one place.
"""

from __future__ import annotations

import logging
import os
import struct
from collections.abc import Callable
from dataclasses import dataclass
from pathlib import Path

import numpy as np

from ..atomic import atomic_path
from ..errors import MeshError
from ..registry import Registry
from .mesh_arrays import validate_mesh_arrays

__all__ = [
    "MESH_FORMATS",
    "MeshFormat",
    "SUPPORTED_MESH_EXTENSIONS",
    "MeshData",
    "read_mesh",
    "validate_mesh_arrays",
    "write_mesh",
]

logger = logging.getLogger(__name__)


@dataclass(frozen=True)
class MeshFormat:
    """How one file extension is read and written (an entry of :data:`MESH_FORMATS`).

    ``read(path) -> (vertices, faces)``; ``write(path, vertices, faces)``;
    ``requires(path)`` checks optional dependencies before a temporary file is made;
    ``merge_corners``: the format stores each triangle's corners separately (STL).
    """

    read: Callable[[Path], tuple[np.ndarray, np.ndarray]]
    write: Callable[[Path, np.ndarray, np.ndarray], None]
    requires: Callable[[Path], object] | None = None
    merge_corners: bool = False


#: extension -> MeshFormat; every reader, writer and extension list reads this table.
MESH_FORMATS = Registry("mesh format")

# What the parsers raise on malformed input; anything else is a bug and should propagate.
_PARSE_ERRORS = (
    ValueError,
    IndexError,
    KeyError,
    TypeError,
    EOFError,
    UnicodeDecodeError,
    struct.error,
)


@dataclass(frozen=True)
class MeshData:
    """A triangle mesh exactly as read from disk, before any repair or normalisation.

    The arrays are made read-only so that cached operators computed from them can never go
    stale.

    Attributes
    ----------
    vertices : (n_vertices, 3) float64
        Coordinates in the file's own units and frame.
    faces : (n_faces, 3) int64
        Zero-based vertex indices of each triangle.
    source : str or None
        File the mesh came from, used in error messages.
    """

    vertices: np.ndarray
    faces: np.ndarray
    source: str | None = None

    def __post_init__(self) -> None:
        vertices, faces = validate_mesh_arrays(
            self.vertices, self.faces, self.source, allow_nonfinite=True, allow_repeated=True
        )
        # Copies, so that making them read-only leaves the caller's arrays writable.
        vertices = np.array(vertices, dtype=np.float64)
        faces = np.array(faces, dtype=np.int64)
        vertices.setflags(write=False)
        faces.setflags(write=False)
        object.__setattr__(self, "vertices", vertices)
        object.__setattr__(self, "faces", faces)

    @property
    def n_vertices(self) -> int:
        """Number of vertices."""
        return int(self.vertices.shape[0])

    @property
    def n_faces(self) -> int:
        """Number of triangles."""
        return int(self.faces.shape[0])


def read_mesh(path: str | os.PathLike, validate: bool = True) -> MeshData:
    """Read a triangle mesh without merging, dropping or reordering any vertex (except STL).

    STL has no shared vertices, so its exactly coincident corners are merged
    (:func:`merge_coincident_vertices`); every other format keeps the file's vertices as they are.

    Parameters
    ----------
    path : str or path
        A ``.ply``, ``.obj``, ``.stl``, ``.off`` (via trimesh), ``.vtk``, ``.vtu`` (via meshio)
        or ``.vtp`` (via the optional ``vtk`` package) file. Polygon faces are split into
        triangles with a logged note.
    validate : bool, default True
        Check finiteness and degenerate faces. ``False`` still rejects unreadable files and
        out-of-range indices, but lets the repair stage receive NaN coordinates.

    Returns
    -------
    MeshData

    Raises
    ------
    MeshError
        Missing file, unsupported extension, truncated or corrupt file, a point cloud,
        an empty mesh, or (with ``validate``) non-finite coordinates and degenerate faces.
    """
    path = Path(path)
    extension = _extension(path)
    if not path.exists():
        raise MeshError(f"{path}: mesh file not found; check the path and the folder name")
    if path.is_dir():
        raise MeshError(f"{path}: is a folder, not a mesh file; pass one of the files inside it")
    if extension not in MESH_FORMATS:
        raise MeshError(
            f"{path}: unsupported mesh extension {extension or '(none)'!r}; "
            f"supported: {', '.join(MESH_FORMATS)}. Convert the file (e.g. with "
            "MeshLab or Slicer) to one of these"
        )
    if path.stat().st_size == 0:
        raise MeshError(f"{path}: the file is empty (0 bytes); re-export the mesh")
    file_format = MESH_FORMATS[extension]
    vertices, faces = file_format.read(path)
    if file_format.merge_corners:
        n_corners = len(vertices)
        vertices, faces = merge_coincident_vertices(vertices, faces)
        logger.info(
            "%s: STL stores each triangle's corners separately; merged %d corners into %d "
            "shared vertices (exactly equal coordinates)",
            path,
            n_corners,
            len(vertices),
        )
    vertices, faces = validate_mesh_arrays(
        vertices, faces, path, allow_nonfinite=not validate, allow_repeated=not validate
    )
    return MeshData(vertices=vertices, faces=faces, source=str(path))


def merge_coincident_vertices(
    vertices: np.ndarray, faces: np.ndarray
) -> tuple[np.ndarray, np.ndarray]:
    """Share vertices whose coordinates are exactly equal, in order of first appearance.

    STL writes every triangle's three corners on their own, so without this a closed surface
    reads as a soup of separate triangles. Only bit-identical coordinates are merged (an STL
    writer repeats the same floats for a shared corner), so distinct vertices never move.
    """
    vertices = np.asarray(vertices, dtype=np.float64)
    _, first, inverse = np.unique(vertices, axis=0, return_index=True, return_inverse=True)
    order = np.argsort(first, kind="stable")  # keep the file's order of first appearance
    rank = np.empty_like(order)
    rank[order] = np.arange(len(order))
    return vertices[first[order]], rank[inverse.reshape(-1)][faces]


def write_mesh(path: str | os.PathLike, vertices: np.ndarray, faces: np.ndarray) -> Path:
    """Write a triangle mesh atomically, choosing the format from the extension.

    ``.ply`` (binary, float64, so coordinates round-trip exactly), ``.obj`` and ``.off``
    (text with 17 significant digits, also exact) are written here; ``.stl`` through trimesh
    (binary float32, the format's limit); ``.vtk``/``.vtu`` through meshio; ``.vtp`` through the
    optional ``vtk`` package.

    Parameters
    ----------
    path : str or path
    vertices : (n_vertices, 3) float array
    faces : (n_faces, 3) integer array

    Returns
    -------
    Path
        The written file.

    Raises
    ------
    MeshError
        Invalid arrays or an unsupported extension.
    """
    path = Path(path)
    extension = _extension(path)
    if extension not in MESH_FORMATS:
        raise MeshError(
            f"{path}: cannot write mesh extension {extension or '(none)'!r}; "
            f"choose one of {', '.join(MESH_FORMATS)}"
        )
    vertices, faces = validate_mesh_arrays(vertices, faces, path)
    file_format = MESH_FORMATS[extension]
    if file_format.requires is not None:
        file_format.requires(path)  # fail before creating a temporary file, naming the real path
    vertices = np.ascontiguousarray(vertices, dtype=np.float64)
    faces = np.ascontiguousarray(faces, dtype=np.int64)
    with atomic_path(path) as tmp:
        file_format.write(tmp, vertices, faces)
    return path


def _extension(path: Path) -> str:
    return path.suffix.lower()


def _declared_counts(path: Path, extension: str) -> tuple[int | None, int | None]:
    """Vertex and face counts the file claims, for diagnostics; ``None`` when unknown."""
    if extension == ".ply":
        with open(path, "rb") as handle:
            head = handle.read(65536)
        counts: dict[str, int] = {}
        for raw in head.split(b"end_header")[0].splitlines():
            parts = raw.decode("ascii", errors="replace").split()
            if len(parts) == 3 and parts[0] == "element" and parts[2].isdigit():
                counts[parts[1]] = int(parts[2])
        return counts.get("vertex"), counts.get("face")
    if extension == ".off":
        with open(path, encoding="ascii", errors="replace") as handle:
            for line in handle:
                parts = line.split("#")[0].split()
                if not parts or parts[0].upper().endswith("OFF") and len(parts) == 1:
                    continue
                if parts[0].upper().endswith("OFF"):
                    parts = parts[1:]
                if len(parts) >= 2 and parts[0].isdigit() and parts[1].isdigit():
                    return int(parts[0]), int(parts[1])
                return None, None
        return None, None
    if extension == ".obj":
        n_vertices = n_faces = 0
        with open(path, "rb") as handle:
            for line in handle:
                keyword = line.split(None, 1)[:1]
                if keyword == [b"v"]:
                    n_vertices += 1
                elif keyword == [b"f"]:
                    n_faces += 1
        return n_vertices, n_faces
    return None, None


def _looks_like(path: Path) -> str | None:
    """The text mesh format a file's first word suggests (for a misnamed file), or None."""
    with open(path, "rb") as handle:
        words = handle.read(512).lstrip().split(None, 1)
    first = words[0].lower() if words else b""
    if first.startswith(b"#") or first in (b"v", b"vn", b"vt", b"o", b"g", b"mtllib"):
        return ".obj"
    return {b"ply": ".ply", b"off": ".off", b"solid": ".stl"}.get(first)


def _ascii_ply_extra_rows(path: Path) -> int:
    """Data rows of an ASCII PLY beyond what its header declares (trimesh ignores them)."""
    with open(path, "rb") as handle:
        head = handle.read(65536)
        if b"format ascii" not in head.split(b"end_header")[0]:
            return 0
        handle.seek(0)
        declared, in_header = 0, True
        rows = 0
        for line in handle:
            if in_header:
                parts = line.split()
                if len(parts) == 3 and parts[0] == b"element" and parts[2].isdigit():
                    declared += int(parts[2])
                in_header = parts[:1] != [b"end_header"]
            elif line.strip():
                rows += 1
    return max(rows - declared, 0)


def _read_with_trimesh(path: Path, extension: str) -> tuple[np.ndarray, np.ndarray]:
    import trimesh

    # process=False keeps duplicate vertices; maintain_order stops the OBJ loader from
    # re-indexing vertices by texture coordinate or dropping unused ones.
    options = {"maintain_order": True} if extension == ".obj" else {}
    try:
        mesh = trimesh.load(str(path), force="mesh", process=False, **options)
    except _PARSE_ERRORS as error:
        looks = _looks_like(path)
        if looks is not None and looks != extension:
            raise MeshError(
                f"{path}: cannot parse the {extension} file: it looks like {looks} text; "
                f"rename it to {path.stem}{looks}"
            ) from None
        raise MeshError(
            f"{path}: cannot parse the {extension} file, it looks truncated or corrupt "
            f"({type(error).__name__}: {error}); re-export or re-download it"
        ) from None
    except ModuleNotFoundError as error:
        # trimesh guesses the encoding of text that is not UTF-8 with an optional package.
        if error.name not in ("charset_normalizer", "chardet"):
            raise
        raise MeshError(
            f"{path}: the {extension} file is neither valid binary nor UTF-8 text; it looks "
            "corrupt, re-export or re-download it"
        ) from None
    vertices = np.asarray(mesh.vertices, dtype=np.float64)
    faces = np.asarray(mesh.faces, dtype=np.int64).reshape(-1, 3)
    declared_vertices, declared_faces = _declared_counts(path, extension)
    if faces.shape[0] == 0:
        if declared_vertices and not declared_faces:
            raise MeshError(
                f"{path}: the file holds {declared_vertices} points but no faces (a point "
                "cloud); morphvq needs a triangle surface, reconstruct one first"
            )
        raise MeshError(
            f"{path}: no triangles could be read (the mesh is empty or not a {extension} file); "
            "re-export the mesh"
        )
    if declared_vertices is not None and vertices.shape[0] != declared_vertices:
        raise MeshError(
            f"{path}: the file declares {declared_vertices} vertices but {vertices.shape[0]} "
            "were read; the file is corrupt, re-export it"
        )
    if declared_faces is not None and faces.shape[0] < declared_faces:
        raise MeshError(
            f"{path}: the file declares {declared_faces} faces but only {faces.shape[0]} "
            "triangles were read; the file is truncated or corrupt, re-export it"
        )
    extra = _ascii_ply_extra_rows(path) if extension == ".ply" else 0
    if extra:
        raise MeshError(
            f"{path}: the file holds {extra} more data row(s) than its header declares "
            f"({declared_vertices} vertices, {declared_faces} faces), so they would be dropped; "
            "fix the 'element' counts in the header or re-export the mesh"
        )
    if declared_faces is not None and faces.shape[0] > declared_faces:
        logger.info(
            "%s: split %d polygon faces into %d triangles",
            path,
            declared_faces,
            faces.shape[0],
        )
    return vertices, faces


def _triangulate_cells(cell_type: str, cells: np.ndarray) -> np.ndarray | None:
    """Triangles from one meshio cell block, fanning quads and polygons; None if not a surface."""
    cells = np.asarray(cells, dtype=np.int64)
    if cell_type == "triangle":
        return cells
    if cell_type == "quad" or cell_type.startswith("polygon"):
        corners = cells.shape[1]
        fans = [cells[:, [0, k, k + 1]] for k in range(1, corners - 1)]
        return np.stack(fans, axis=1).reshape(-1, 3)
    return None


def _read_with_meshio(path: Path) -> tuple[np.ndarray, np.ndarray]:
    import meshio

    try:
        mesh = meshio.read(str(path))
    except (*_PARSE_ERRORS, meshio.ReadError) as error:
        raise MeshError(
            f"{path}: cannot parse the file, it looks truncated or corrupt "
            f"({type(error).__name__}: {error}); re-export or re-download it"
        ) from None
    vertices = np.asarray(mesh.points, dtype=np.float64)
    blocks, ignored, polygons = [], [], 0
    for block in mesh.cells:
        triangles = _triangulate_cells(block.type, block.data)
        if triangles is None:
            ignored.append(block.type)
            continue
        if block.type != "triangle":
            polygons += len(block.data)
        blocks.append(triangles)
    if not blocks:
        found = ", ".join(sorted(set(ignored))) or "none"
        raise MeshError(
            f"{path}: no surface faces found (cell types: {found}); morphvq needs a triangle "
            "surface, extract it (e.g. Slicer or ParaView 'Extract Surface') first"
        )
    if ignored:
        logger.info("%s: ignored non-surface cells: %s", path, ", ".join(sorted(set(ignored))))
    if polygons:
        logger.info("%s: split %d polygon faces into triangles", path, polygons)
    return vertices, np.concatenate(blocks, axis=0)


def _import_vtk(path: Path):
    try:
        import vtk
    except ImportError:
        raise MeshError(
            f"{path}: .vtp files need the optional `vtk` package (meshio cannot read or write "
            "them); install it with `pip install vtk`, or convert the file to .vtk or .ply"
        ) from None
    return vtk


def _read_with_vtk(path: Path) -> tuple[np.ndarray, np.ndarray]:
    vtk = _import_vtk(path)
    from vtk.util.numpy_support import vtk_to_numpy

    reader = vtk.vtkXMLPolyDataReader()
    reader.SetFileName(str(path))
    reader.Update()
    if reader.GetErrorCode() != 0:
        raise MeshError(f"{path}: VTK could not read the file, it looks corrupt; re-export it")
    data = reader.GetOutput()
    if data is None or data.GetPoints() is None:
        raise MeshError(f"{path}: the file holds no points; re-export the mesh")
    vertices = np.asarray(vtk_to_numpy(data.GetPoints().GetData()), dtype=np.float64)
    polys = data.GetPolys()
    offsets = np.asarray(vtk_to_numpy(polys.GetOffsetsArray()), dtype=np.int64)
    connectivity = np.asarray(vtk_to_numpy(polys.GetConnectivityArray()), dtype=np.int64)
    triangles = []
    for start, stop in zip(offsets[:-1], offsets[1:], strict=True):
        corners = connectivity[start:stop]
        triangles.extend(
            [corners[0], corners[k], corners[k + 1]] for k in range(1, len(corners) - 1)
        )
    if len(triangles) > polys.GetNumberOfCells():
        logger.info("%s: split polygon faces into %d triangles", path, len(triangles))
    return vertices, np.asarray(triangles, dtype=np.int64).reshape(-1, 3)


def _write_ply(path: Path, vertices: np.ndarray, faces: np.ndarray) -> None:
    header = (
        "ply\nformat binary_little_endian 1.0\ncomment written by morphvq\n"
        f"element vertex {len(vertices)}\n"
        "property double x\nproperty double y\nproperty double z\n"
        f"element face {len(faces)}\nproperty list uchar int vertex_indices\nend_header\n"
    )
    face_records = np.empty(len(faces), dtype=[("count", "u1"), ("indices", "<i4", (3,))])
    face_records["count"] = 3
    face_records["indices"] = faces
    with open(path, "wb") as handle:
        handle.write(header.encode("ascii"))
        handle.write(vertices.astype("<f8").tobytes())
        handle.write(face_records.tobytes())


def _format_rows(prefix: str, rows: np.ndarray, template: str) -> str:
    return "".join(prefix + template % tuple(row) + "\n" for row in rows.tolist())


def _write_obj(path: Path, vertices: np.ndarray, faces: np.ndarray) -> None:
    text = "# written by morphvq\n"
    text += _format_rows("v ", vertices, "%.17g %.17g %.17g")
    text += _format_rows("f ", faces + 1, "%d %d %d")
    with open(path, "w", encoding="ascii") as handle:
        handle.write(text)


def _write_off(path: Path, vertices: np.ndarray, faces: np.ndarray) -> None:
    text = f"OFF\n{len(vertices)} {len(faces)} 0\n"
    text += _format_rows("", vertices, "%.17g %.17g %.17g")
    text += _format_rows("3 ", faces, "%d %d %d")
    with open(path, "w", encoding="ascii") as handle:
        handle.write(text)


def _write_stl(path: Path, vertices: np.ndarray, faces: np.ndarray) -> None:
    import trimesh

    trimesh.Trimesh(vertices=vertices, faces=faces, process=False).export(
        str(path), file_type="stl"
    )


def _write_meshio(path: Path, vertices: np.ndarray, faces: np.ndarray) -> None:
    import meshio

    file_format = "vtu" if path.suffix.lower() == ".vtu" else "vtk"
    meshio.write(str(path), meshio.Mesh(vertices, [("triangle", faces)]), file_format=file_format)


def _write_vtp(path: Path, vertices: np.ndarray, faces: np.ndarray) -> None:
    vtk = _import_vtk(path)
    from vtk.util.numpy_support import numpy_to_vtk, numpy_to_vtkIdTypeArray

    points = vtk.vtkPoints()
    points.SetData(numpy_to_vtk(vertices, deep=True))
    cells = vtk.vtkCellArray()
    offsets = np.arange(0, 3 * len(faces) + 1, 3, dtype=np.int64)
    cells.SetData(
        numpy_to_vtkIdTypeArray(offsets, deep=True),
        numpy_to_vtkIdTypeArray(faces.ravel(), deep=True),
    )
    data = vtk.vtkPolyData()
    data.SetPoints(points)
    data.SetPolys(cells)
    writer = vtk.vtkXMLPolyDataWriter()
    writer.SetFileName(str(path))
    writer.SetInputData(data)
    if writer.Write() != 1:
        raise MeshError(f"{path}: VTK failed to write the file; check the folder is writable")


def _trimesh_reader(extension: str):
    return lambda path: _read_with_trimesh(path, extension)


for _extension_name, _writer in (
    (".ply", _write_ply),
    (".obj", _write_obj),
    (".stl", _write_stl),
    (".off", _write_off),
):
    MESH_FORMATS.register(
        _extension_name,
        "via trimesh",
        MeshFormat(
            _trimesh_reader(_extension_name), _writer, merge_corners=_extension_name == ".stl"
        ),
    )
MESH_FORMATS.register(
    ".vtk", "VTK legacy, via meshio", MeshFormat(_read_with_meshio, _write_meshio)
)
MESH_FORMATS.register(
    ".vtu", "VTK XML unstructured, via meshio", MeshFormat(_read_with_meshio, _write_meshio)
)
MESH_FORMATS.register(
    ".vtp",
    "VTK XML polydata, via the optional vtk package",
    MeshFormat(_read_with_vtk, _write_vtp, _import_vtk),
)
SUPPORTED_MESH_EXTENSIONS: tuple[str, ...] = MESH_FORMATS.choices()
