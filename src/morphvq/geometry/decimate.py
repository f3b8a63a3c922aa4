"""Decimation to a vertex budget, so every specimen enters the network at a comparable density.

fast-simplification (quadric edge collapse) takes a face reduction fraction; this module turns
a vertex count into that fraction and corrects once when the first pass misses.
"""

from __future__ import annotations

import logging

import numpy as np

from ..errors import MeshError
from ..io.mesh_arrays import validate_mesh_arrays
from .mesh_check import check_mesh

__all__ = ["decimate_to_vertices"]

logger = logging.getLogger(__name__)

# A result within this fraction of the target vertex count is accepted without another pass.
_TOLERANCE = 0.05


def _simplify(vertices: np.ndarray, faces: np.ndarray, n_faces: int) -> tuple[np.ndarray, ...]:
    import fast_simplification

    reduction = float(np.clip(1.0 - n_faces / len(faces), 0.0, 0.999))
    new_vertices, new_faces = fast_simplification.simplify(
        vertices, faces.astype(np.int32), target_reduction=reduction
    )
    return np.asarray(new_vertices, dtype=np.float64), np.asarray(new_faces, dtype=np.int64)


def _drop_unreferenced(vertices: np.ndarray, faces: np.ndarray) -> tuple[np.ndarray, np.ndarray]:
    used = np.unique(faces.reshape(-1))
    if len(used) == len(vertices):
        return vertices, faces
    remap = np.full(len(vertices), -1, dtype=np.int64)
    remap[used] = np.arange(len(used))
    return vertices[used], remap[faces]


def decimate_to_vertices(
    vertices: np.ndarray, faces: np.ndarray, target_vertices: int, check: bool = True
) -> tuple[np.ndarray, np.ndarray]:
    """Reduce a mesh to about ``target_vertices`` vertices with quadric edge collapse.

    A closed surface has ``F = 2 V - 4 + 4 g`` faces, so the face target is derived from the
    vertex target and the input's Euler characteristic; one corrective pass follows when the
    result is more than 5% off. Vertices move to quadric-optimal positions, so there is no map
    from output to input vertices.

    Parameters
    ----------
    vertices : (n_vertices, 3) float64
    faces : (n_faces, 3) int64
    target_vertices : int
        Wanted vertex count; a mesh already at or below it is returned unchanged.
    check : bool
        Raise when the result lost closedness or manifoldness; ``prepare_mesh`` passes False
        because it repairs the decimated mesh itself.

    Returns
    -------
    vertices : (n_new, 3) float64
    faces : (m_new, 3) int64

    Raises
    ------
    MeshError
        When the arrays are malformed or hold NaN/inf coordinates
        (:func:`~morphvq.io.mesh_arrays.validate_mesh_arrays`), ``target_vertices`` is below
        4, or the decimated mesh lost closedness or manifoldness that the input had (then pick
        a larger target).

    Examples
    --------
    >>> import trimesh
    >>> sphere = trimesh.creation.icosphere(subdivisions=4)
    >>> vertices, faces = decimate_to_vertices(sphere.vertices, sphere.faces, 500)
    >>> abs(len(vertices) - 500) <= 25
    True
    """
    vertices, faces = validate_mesh_arrays(vertices, faces, allow_repeated=True)
    target_vertices = int(target_vertices)
    if target_vertices < 4:
        raise MeshError(f"target_vertices must be at least 4, got {target_vertices}")
    if len(vertices) <= target_vertices:
        return vertices, faces
    before = check_mesh(vertices, faces)
    # F = 2 (V - chi) on a closed surface; open meshes have fewer faces, which the second
    # pass corrects.
    faces_per_vertex = len(faces) / max(before.n_vertices - before.n_unreferenced_vertices, 1)
    offset = len(faces) - 2 * (before.n_vertices - before.n_unreferenced_vertices)
    n_faces_wanted = max(int(round(2 * target_vertices + offset)), 4)
    if not before.is_closed:
        n_faces_wanted = max(int(round(faces_per_vertex * target_vertices)), 4)
    new_vertices, new_faces = _drop_unreferenced(*_simplify(vertices, faces, n_faces_wanted))
    miss = len(new_vertices) / target_vertices - 1.0
    if abs(miss) > _TOLERANCE:
        logger.debug(
            "decimation gave %d vertices for %d; correcting", len(new_vertices), target_vertices
        )
        n_faces_wanted = max(int(round(n_faces_wanted * target_vertices / len(new_vertices))), 4)
        if n_faces_wanted < len(faces):
            new_vertices, new_faces = _drop_unreferenced(
                *_simplify(vertices, faces, n_faces_wanted)
            )
    after = check_mesh(new_vertices, new_faces) if check else before
    broke = (before.is_closed and not after.is_closed) or (
        before.is_manifold and not after.is_manifold
    )
    if broke:
        raise MeshError(
            f"decimating to {target_vertices} vertices broke the surface (closed "
            f"{before.is_closed}->{after.is_closed}, manifold {before.is_manifold}->"
            f"{after.is_manifold}); choose a larger target vertex count"
        )
    logger.info(
        "decimated %d -> %d vertices (target %d)", len(vertices), len(new_vertices), target_vertices
    )
    return new_vertices, new_faces
