"""The one structural check of a mesh's arrays, called by every entry point that receives them.

Reading, writing, repair, decimation, operator precomputation and rendering all take a
``(vertices, faces)`` pair, and all of them need the same guarantees before they index one
array with the other: (n, 3) real coordinates, (m, 3) integer triangles, every index inside
``[0, n - 1]``. :func:`validate_mesh_arrays` is that check, with one wording per problem so the
same bad array gets the same message (naming its file) wherever it enters. What a caller
accepts beyond the structure (non-finite coordinates a repair will remove, faces that repeat a
vertex, an empty mesh for a report) is chosen by its options.

It lives in :mod:`morphvq.io`, the lowest layer, because the file readers need it and ``io``
may not import ``geometry``; the geometry and visualisation layers import it from here.
"""

from __future__ import annotations

import os

import numpy as np

from ..errors import MeshError

__all__ = ["validate_mesh_arrays"]

REPAIR_HINT = "run `morphvq prepare` on it, which repairs or removes bad vertices and faces"


def validate_mesh_arrays(
    vertices: np.ndarray,
    faces: np.ndarray,
    source: str | os.PathLike | None = None,
    *,
    allow_nonfinite: bool = False,
    allow_repeated: bool = False,
    allow_empty: bool = False,
) -> tuple[np.ndarray, np.ndarray]:
    """Reject arrays that would crash or silently corrupt any later stage.

    Always checked: vertices of shape (n_vertices, 3) with real (not complex, not boolean)
    values, faces of shape (n_faces, 3) with an integer dtype (float faces are refused, never
    rounded), at least one vertex and one face, and every face index in
    ``[0, n_vertices - 1]`` (an index of 99 on a 4-vertex mesh and a negative index are both
    errors).

    Parameters
    ----------
    vertices : (n_vertices, 3) real array
    faces : (n_faces, 3) integer array
        Zero-based vertex indices of each triangle.
    source : str, path or None
        File the arrays came from, named at the start of every message (``"mesh"`` if None).
    allow_nonfinite : bool, default False
        Accept NaN or infinite coordinates: for the repair stage, which removes them, and for
        the mesh report, which counts them.
    allow_repeated : bool, default False
        Accept faces that repeat a vertex index (zero-area faces): for repair and the report,
        and for stages that tolerate zero-area faces (operators, decimation, rendering).
    allow_empty : bool, default False
        Accept a mesh without faces (and then also without vertices), which the mesh report
        can describe; a face array with no elements is then taken as ``(0, 3)`` whatever its
        shape or dtype.

    Returns
    -------
    vertices : (n_vertices, 3) float64
    faces : (n_faces, 3) int64
        The inputs converted, without a copy when they already have these dtypes.

    Raises
    ------
    MeshError
        One line naming ``source``, what is wrong and how to fix it.
    """
    where = str(source) if source is not None else "mesh"
    vertices = _as_array(vertices, "vertices", where)
    faces = _as_array(faces, "faces", where)
    if vertices.ndim != 2 or vertices.shape[1] != 3:
        raise MeshError(
            f"{where}: vertices must have shape (n_vertices, 3), got {vertices.shape}; "
            "only 3D meshes are supported"
        )
    if allow_empty and faces.size == 0:
        faces = np.zeros((0, 3), dtype=np.int64)
    if vertices.shape[0] == 0 and not allow_empty:
        raise MeshError(f"{where}: the mesh has no vertices; check that the file is not empty")
    if not np.issubdtype(vertices.dtype, np.number) or np.issubdtype(
        vertices.dtype, np.complexfloating
    ):
        raise MeshError(f"{where}: vertex coordinates must be real numbers, got {vertices.dtype}")
    if faces.ndim != 2 or faces.shape[1] != 3:
        raise MeshError(
            f"{where}: faces must be an (n_faces, 3) array of triangles, got shape {faces.shape}; "
            "triangulate the mesh first"
        )
    if faces.shape[0] == 0 and not allow_empty:
        raise MeshError(
            f"{where}: the mesh has no faces (a point cloud); morphvq needs a triangle surface, "
            "reconstruct one (e.g. Poisson reconstruction) before landmarking"
        )
    if not np.issubdtype(faces.dtype, np.integer):
        raise MeshError(
            f"{where}: face indices must be integers, got {faces.dtype}; "
            "cast them with faces.astype(np.int64) if they are whole numbers"
        )
    vertices = vertices.astype(np.float64, copy=False)
    faces = faces.astype(np.int64, copy=False)
    n_vertices = vertices.shape[0]
    if faces.size:
        low, high = int(faces.min()), int(faces.max())
        if low < 0 or high >= n_vertices:
            bad_rows = np.flatnonzero(np.any((faces < 0) | (faces >= n_vertices), axis=1))
            raise MeshError(
                f"{where}: face indices must lie in [0, {n_vertices - 1}] for {n_vertices} "
                f"vertices, found range [{low}, {high}]: {bad_rows.size} face(s) out of range "
                f"(first: face {bad_rows[0]}); the file is corrupt or its faces are 1-based"
            )
    if not allow_nonfinite:
        finite_rows = np.all(np.isfinite(vertices), axis=1)
        if not np.all(finite_rows):
            n_nan = int(np.count_nonzero(np.any(np.isnan(vertices), axis=1)))
            n_bad = int(np.count_nonzero(~finite_rows))
            raise MeshError(
                f"{where}: {n_bad} of {n_vertices} vertex rows are not finite "
                f"({n_nan} NaN, {n_bad - n_nan} infinite); {REPAIR_HINT}"
            )
    if not allow_repeated:
        repeated = (
            (faces[:, 0] == faces[:, 1])
            | (faces[:, 1] == faces[:, 2])
            | (faces[:, 0] == faces[:, 2])
        )
        if np.any(repeated):
            raise MeshError(
                f"{where}: {int(np.count_nonzero(repeated))} degenerate face(s) repeat a vertex "
                f"(first: face {int(np.flatnonzero(repeated)[0])}); {REPAIR_HINT}"
            )
    return vertices, faces


def _as_array(values, name: str, where: str) -> np.ndarray:
    """``np.asarray`` that reports ragged or non-numeric input as a MeshError naming the file."""
    try:
        return np.asarray(values)
    except (ValueError, TypeError) as error:
        raise MeshError(
            f"{where}: {name} cannot be read as one array ({error}); pass an (n, 3) array"
        ) from None
