"""Topology and quality report of a triangle mesh, so a bad specimen is caught before training.

Everything is counted with vectorised edge tables and ``scipy.sparse.csgraph`` so a report on a
12,000-vertex mesh costs a few milliseconds and can run on every file of a large folder.

Why one module of about 420 lines: every check a mesh goes through, with the one report they fill; split, the checks would drift apart from the report.
"""

from __future__ import annotations

from dataclasses import asdict, dataclass

import numpy as np
from scipy import sparse
from scipy.sparse.csgraph import connected_components

from ..io.mesh_arrays import validate_mesh_arrays

__all__ = [
    "MeshReport",
    "check_mesh",
    "degenerate_face_mask",
    "edge_table",
    "face_areas",
    "face_components",
    "face_keys",
    "vertex_fans",
]

# A face whose doubled area is below this fraction of its squared longest edge is treated as
# zero-area: float64 cross products of collinear points land around 1e-16 of that scale.
_DEGENERATE_RELATIVE_AREA = 1e-12


@dataclass(frozen=True)
class MeshReport:
    """Counts that say whether a mesh is usable, one line per problem a repair can address.

    Attributes
    ----------
    n_vertices, n_faces : int
        Array sizes as given (unreferenced and non-finite vertices included).
    n_components : int
        Face-connected pieces (faces sharing a vertex belong to one piece).
    n_boundary_edges : int
        Edges used by exactly one face.
    n_boundary_loops : int
        Connected chains of boundary edges (one per hole on a manifold mesh).
    n_non_manifold_edges : int
        Edges used by three or more faces.
    n_non_manifold_vertices : int
        Vertices whose faces form more than one fan (two cones touching at a tip).
    n_degenerate_faces : int
        Faces with a repeated vertex index or zero area.
    n_duplicate_faces : int
        Extra copies of a face already present (same three vertices, any order).
    n_unreferenced_vertices : int
        Vertices used by no face.
    n_nonfinite_vertices : int
        Vertices with a NaN or infinite coordinate.
    n_inconsistent_edges : int
        Interior edges whose two faces traverse them in the same direction (flipped normals).
    euler_characteristic : int
        ``V - E + F`` over referenced vertices, distinct edges and all faces.
    genus : int or None
        Handles summed over components, ``(2 C - chi - b) / 2``; None when the mesh is not
        manifold or the formula gives no non-negative integer (non-orientable surface).
    area : float
        Total area of the finite faces, in squared input units.
    volume : float or None
        Signed enclosed volume (positive for outward normals); None when the mesh is not closed.
    is_closed : bool
        Faces exist and no edge is a boundary edge.
    is_manifold : bool
        No non-manifold edge and no non-manifold vertex.
    is_oriented : bool
        Every interior edge is traversed once in each direction.
    """

    n_vertices: int
    n_faces: int
    n_components: int
    n_boundary_edges: int
    n_boundary_loops: int
    n_non_manifold_edges: int
    n_non_manifold_vertices: int
    n_degenerate_faces: int
    n_duplicate_faces: int
    n_unreferenced_vertices: int
    n_nonfinite_vertices: int
    n_inconsistent_edges: int
    euler_characteristic: int
    genus: int | None
    area: float
    volume: float | None
    is_closed: bool
    is_manifold: bool
    is_oriented: bool

    @property
    def is_clean(self) -> bool:
        """True when the mesh is one closed, oriented manifold piece with no bad elements."""
        return (
            self.is_closed
            and self.is_manifold
            and self.is_oriented
            and self.n_components == 1
            and self.n_degenerate_faces == 0
            and self.n_duplicate_faces == 0
            and self.n_unreferenced_vertices == 0
            and self.n_nonfinite_vertices == 0
        )

    def as_dict(self) -> dict[str, int | float | bool | None]:
        """Plain built-in values, ready for JSON or a CSV row."""
        return asdict(self)


def face_areas(vertices: np.ndarray, faces: np.ndarray) -> np.ndarray:
    """Area of each face, so degenerate faces and the largest component can be found.

    Parameters
    ----------
    vertices : (n_vertices, 3) float64
    faces : (n_faces, 3) int64

    Returns
    -------
    (n_faces,) float64
        NaN for faces touching a non-finite vertex.
    """
    corners = vertices[faces]
    first = corners[:, 1] - corners[:, 0]
    second = corners[:, 2] - corners[:, 0]
    cross = first[:, [1, 2, 0]] * second[:, [2, 0, 1]] - first[:, [2, 0, 1]] * second[:, [1, 2, 0]]
    return 0.5 * np.sqrt(np.einsum("fi,fi->f", cross, cross))


def specimen_size(vertices: np.ndarray, faces: np.ndarray) -> float:
    """Square root of the surface area: the length unit of every relative distance setting."""
    return float(np.sqrt(np.nansum(face_areas(np.asarray(vertices, float), np.asarray(faces)))))


def degenerate_face_mask(
    vertices: np.ndarray, faces: np.ndarray, areas: np.ndarray | None = None
) -> np.ndarray:
    """Flag faces with a repeated vertex or zero area, which break cotangent weights.

    Parameters
    ----------
    vertices : (n_vertices, 3) float64
    faces : (n_faces, 3) int64
    areas : (n_faces,) float64, optional
        From :func:`face_areas`, when the caller already has them.

    Returns
    -------
    (n_faces,) bool
    """
    if areas is None:
        areas = face_areas(vertices, faces)
    repeated = (
        (faces[:, 0] == faces[:, 1]) | (faces[:, 1] == faces[:, 2]) | (faces[:, 2] == faces[:, 0])
    )
    corners = vertices[faces]
    edges = corners[:, [1, 2, 0]] - corners
    longest_squared = np.max(np.einsum("fij,fij->fi", edges, edges), axis=1)
    with np.errstate(invalid="ignore"):
        flat = 2.0 * areas <= _DEGENERATE_RELATIVE_AREA * longest_squared
    return repeated | flat


def edge_table(faces: np.ndarray) -> tuple[np.ndarray, np.ndarray, np.ndarray]:
    """Distinct undirected edges and how often faces use them, the basis of every topology count.

    Parameters
    ----------
    faces : (n_faces, 3) int64

    Returns
    -------
    edges : (n_edges, 2) int64
        Sorted vertex pairs, each distinct edge once (edges of repeated-index faces skipped).
    counts : (n_edges,) int64
        Number of face sides on each edge: 1 boundary, 2 manifold, 3+ non-manifold.
    half_edge_to_edge : (n_faces, 3) int64
        Index into ``edges`` of the side from corner k to corner k+1 of each face; -1 for a
        collapsed side.
    """
    starts = faces.reshape(-1)
    ends = faces[:, [1, 2, 0]].reshape(-1)
    low = np.minimum(starts, ends)
    high = np.maximum(starts, ends)
    valid = low != high
    n_keys = int(faces.max()) + 1 if faces.size else 1
    keys = low[valid] * n_keys + high[valid]
    unique_keys, inverse, counts = np.unique(keys, return_inverse=True, return_counts=True)
    edges = np.stack([unique_keys // n_keys, unique_keys % n_keys], axis=1)
    half_edge_to_edge = np.full(starts.shape, -1, dtype=np.int64)
    half_edge_to_edge[valid] = inverse.reshape(-1)
    return edges.astype(np.int64), counts.astype(np.int64), half_edge_to_edge.reshape(-1, 3)


def face_components(faces: np.ndarray, n_vertices: int) -> tuple[int, np.ndarray]:
    """Label the face-connected pieces, so stray fragments can be counted and removed.

    Parameters
    ----------
    faces : (n_faces, 3) int64
    n_vertices : int

    Returns
    -------
    n_components : int
    face_labels : (n_faces,) int64
        Component of each face, numbered from 0.
    """
    if len(faces) == 0:
        return 0, np.zeros(0, dtype=np.int64)
    rows = np.repeat(faces[:, 0], 2)
    cols = faces[:, 1:].reshape(-1)
    graph = sparse.coo_matrix(
        (np.ones(len(rows), dtype=np.int8), (rows, cols)), shape=(n_vertices, n_vertices)
    )
    _, vertex_labels = connected_components(graph, directed=False)
    used, face_labels = np.unique(vertex_labels[faces[:, 0]], return_inverse=True)
    return len(used), face_labels.astype(np.int64)


def vertex_fans(
    faces: np.ndarray, n_vertices: int, half_edge_to_edge: np.ndarray | None = None
) -> np.ndarray:
    """Fan label of every face corner, the test for vertices where separate sheets touch.

    Two corners at the same vertex share a fan when their faces are linked through a chain of
    faces sharing an edge at that vertex. A manifold vertex has exactly one fan.

    Parameters
    ----------
    faces : (n_faces, 3) int64
    n_vertices : int
    half_edge_to_edge : (n_faces, 3) int64, optional
        From :func:`edge_table`, when the caller already has it.

    Returns
    -------
    (n_faces, 3) int64
        Fan id of each corner (ids are global, not per vertex); -1 for repeated-index faces.
    """
    n_faces = len(faces)
    if half_edge_to_edge is None:
        _, _, half_edge_to_edge = edge_table(faces)
    flat_edge = half_edge_to_edge.reshape(-1)
    half_edges = np.flatnonzero(flat_edge >= 0)
    order = half_edges[np.argsort(flat_edge[half_edges], kind="stable")]
    same_edge = flat_edge[order[1:]] == flat_edge[order[:-1]]
    first, second = order[:-1][same_edge], order[1:][same_edge]
    # A half-edge h = 3 f + k runs from corner k to corner k+1 of face f.
    next_first = 3 * (first // 3) + (first % 3 + 1) % 3
    next_second = 3 * (second // 3) + (second % 3 + 1) % 3
    corners = faces.reshape(-1)
    same_direction = corners[first] == corners[second]
    rows = np.concatenate([first, next_first])
    cols = np.concatenate(
        [
            np.where(same_direction, second, next_second),
            np.where(same_direction, next_second, second),
        ]
    )
    graph = sparse.coo_matrix(
        (np.ones(len(rows), dtype=np.int8), (rows, cols)), shape=(3 * n_faces, 3 * n_faces)
    )
    _, labels = connected_components(graph, directed=False)
    labels = labels.reshape(-1, 3).astype(np.int64)
    repeated = (
        (faces[:, 0] == faces[:, 1]) | (faces[:, 1] == faces[:, 2]) | (faces[:, 2] == faces[:, 0])
    )
    labels[repeated] = -1
    return labels


def face_keys(faces: np.ndarray) -> np.ndarray:
    """One int64 key per face, equal for faces with the same three vertices in any order.

    Parameters
    ----------
    faces : (n_faces, 3) int64

    Returns
    -------
    (n_faces,) int64
    """
    sorted_faces = np.sort(faces, axis=1)
    n_keys = int(faces.max()) + 1
    return (sorted_faces[:, 0] * n_keys + sorted_faces[:, 1]) * n_keys + sorted_faces[:, 2]


def _count_boundary_loops(boundary_edges: np.ndarray, n_vertices: int) -> int:
    if len(boundary_edges) == 0:
        return 0
    graph = sparse.coo_matrix(
        (np.ones(len(boundary_edges), dtype=np.int8), (boundary_edges[:, 0], boundary_edges[:, 1])),
        shape=(n_vertices, n_vertices),
    )
    _, labels = connected_components(graph, directed=False)
    return len(np.unique(labels[boundary_edges[:, 0]]))


def _non_manifold_vertex_count(
    faces: np.ndarray, n_vertices: int, half_edge_to_edge: np.ndarray
) -> int:
    fans = vertex_fans(faces, n_vertices, half_edge_to_edge)
    valid = fans.reshape(-1) >= 0
    n_fans = int(fans.max()) + 1
    pair_keys = np.unique(faces.reshape(-1)[valid] * n_fans + fans.reshape(-1)[valid])
    fans_per_vertex = np.bincount(pair_keys // n_fans, minlength=n_vertices)
    return int(np.count_nonzero(fans_per_vertex > 1))


def check_mesh(vertices: np.ndarray, faces: np.ndarray, source: str | None = None) -> MeshReport:
    """Count every defect a repair step addresses, so each file gets a one-line verdict.

    Parameters
    ----------
    vertices : (n_vertices, 3) float64
        Non-finite coordinates are counted, not refused.
    faces : (n_faces, 3) int64
        May be empty (a report of a point cloud) and may repeat a vertex (counted as
        degenerate).
    source : str, optional
        File named in error messages.

    Returns
    -------
    MeshReport

    Raises
    ------
    MeshError
        When :func:`~morphvq.io.mesh_arrays.validate_mesh_arrays` refuses the arrays: wrong
        shape or dtype, or a face index out of range.

    Examples
    --------
    >>> import trimesh
    >>> box = trimesh.creation.box()
    >>> report = check_mesh(box.vertices, box.faces)
    >>> report.n_components, report.genus, report.is_closed, round(report.volume, 6)
    (1, 0, True, 1.0)
    """
    vertices, faces = validate_mesh_arrays(
        vertices, faces, source, allow_nonfinite=True, allow_repeated=True, allow_empty=True
    )
    n_vertices, n_faces = len(vertices), len(faces)
    nonfinite = ~np.all(np.isfinite(vertices), axis=1)
    referenced = np.zeros(n_vertices, dtype=bool)
    referenced[faces.reshape(-1)] = True

    edges, counts, half_edge_to_edge = edge_table(faces)
    boundary = counts == 1
    n_non_manifold_edges = int(np.count_nonzero(counts > 2))
    n_boundary_loops = _count_boundary_loops(edges[boundary], n_vertices)
    n_non_manifold_vertices = (
        _non_manifold_vertex_count(faces, n_vertices, half_edge_to_edge) if n_faces else 0
    )

    # A manifold interior edge is traversed once each way; count edges traversed forwards twice.
    flat_edge = half_edge_to_edge.reshape(-1)
    valid = flat_edge >= 0
    forward = faces.reshape(-1)[valid] < faces[:, [1, 2, 0]].reshape(-1)[valid]
    n_forward = np.bincount(flat_edge[valid], weights=forward, minlength=len(edges))
    interior = counts == 2
    n_inconsistent = int(np.count_nonzero(interior & (n_forward != 1)))

    n_duplicate = n_faces - len(np.unique(face_keys(faces))) if n_faces else 0
    areas = face_areas(vertices, faces)
    n_degenerate = int(np.count_nonzero(degenerate_face_mask(vertices, faces, areas)))

    n_components, _ = face_components(faces, n_vertices)
    euler = int(np.count_nonzero(referenced)) - len(edges) + n_faces
    is_closed = n_faces > 0 and not np.any(boundary)
    is_manifold = n_non_manifold_edges == 0 and n_non_manifold_vertices == 0
    genus = None
    twice_genus = 2 * n_components - euler - n_boundary_loops
    if is_manifold and n_faces > 0 and twice_genus >= 0 and twice_genus % 2 == 0:
        genus = twice_genus // 2

    area = float(np.sum(areas[np.isfinite(areas)]))
    volume = None
    if is_closed:
        corners = vertices[faces]
        with np.errstate(invalid="ignore"):
            signed = np.einsum("fi,fi->f", corners[:, 0], np.cross(corners[:, 1], corners[:, 2]))
        volume = float(np.sum(signed[np.isfinite(signed)]) / 6.0)

    return MeshReport(
        n_vertices=n_vertices,
        n_faces=n_faces,
        n_components=n_components,
        n_boundary_edges=int(np.count_nonzero(boundary)),
        n_boundary_loops=n_boundary_loops,
        n_non_manifold_edges=n_non_manifold_edges,
        n_non_manifold_vertices=n_non_manifold_vertices,
        n_degenerate_faces=n_degenerate,
        n_duplicate_faces=int(n_duplicate),
        n_unreferenced_vertices=int(np.count_nonzero(~referenced)),
        n_nonfinite_vertices=int(np.count_nonzero(nonfinite)),
        n_inconsistent_edges=n_inconsistent,
        euler_characteristic=euler,
        genus=genus,
        area=area,
        volume=volume,
        is_closed=bool(is_closed),
        is_manifold=bool(is_manifold),
        is_oriented=n_inconsistent == 0,
    )
