"""Closed surface meshes from CT label volumes, in millimetres in the scan's LPS frame.

Marching cubes on a zero-padded mask gives a closed staircase surface; the largest piece is
kept, lightly Taubin-smoothed (which removes voxel steps without shrinking the bone), decimated
to the vertex budget and oriented with outward normals.
"""

from __future__ import annotations

import logging
from collections.abc import Sequence

import numpy as np
from scipy import sparse

from ..errors import MeshError
from .decimate import decimate_to_vertices
from .mesh_check import check_mesh, edge_table
from .repair import repair_mesh

__all__ = ["mesh_from_labels", "taubin_smooth"]

logger = logging.getLogger(__name__)

# Taubin's pass-band pair: shrink with lambda, re-inflate with mu (|mu| slightly above lambda).
_TAUBIN_LAMBDA = 0.5
_TAUBIN_MU = -0.53


def taubin_smooth(
    vertices: np.ndarray,
    faces: np.ndarray,
    iterations: int = 10,
    lambda_: float = _TAUBIN_LAMBDA,
    mu: float = _TAUBIN_MU,
) -> np.ndarray:
    """Remove voxel staircase noise while keeping volume, with uniform-weight Taubin steps.

    Parameters
    ----------
    vertices : (n_vertices, 3) float64
    faces : (n_faces, 3) int64
    iterations : int
        Number of lambda/mu pairs; 0 returns a copy.
    lambda_, mu : float
        Step sizes of the shrinking and inflating passes (``mu < -lambda_ < 0``).

    Returns
    -------
    (n_vertices, 3) float64
    """
    smoothed = np.array(vertices, dtype=np.float64)
    if iterations <= 0 or len(faces) == 0:
        return smoothed
    edges, _, _ = edge_table(np.asarray(faces, dtype=np.int64))
    n = len(smoothed)
    rows = np.concatenate([edges[:, 0], edges[:, 1]])
    cols = np.concatenate([edges[:, 1], edges[:, 0]])
    adjacency = sparse.csr_matrix((np.ones(len(rows)), (rows, cols)), shape=(n, n))
    degree = np.asarray(adjacency.sum(axis=1)).reshape(-1)
    averaging = sparse.diags(1.0 / np.maximum(degree, 1.0)) @ adjacency
    for _ in range(int(iterations)):
        for step in (lambda_, mu):
            smoothed = smoothed + step * (averaging @ smoothed - smoothed)
    return smoothed


def _mask(labels: np.ndarray, label: int | Sequence[int] | None, where: str) -> np.ndarray:
    if label is None:
        mask = labels != 0
    else:
        wanted = np.atleast_1d(np.asarray(label, dtype=np.int64))
        mask = np.isin(labels, wanted)
    if not np.any(mask):
        present = np.unique(labels)
        raise MeshError(
            f"{where}: no voxel has label {label if label is not None else '!= 0'}; labels "
            f"present: {present[:20].tolist()}"
        )
    return mask


def mesh_from_labels(
    labels: np.ndarray,
    affine_lps: np.ndarray,
    *,
    label: int | Sequence[int] | None = None,
    target_vertices: int | None = 12000,
    smoothing_iterations: int = 10,
    source: str | None = None,
) -> tuple[np.ndarray, np.ndarray]:
    """Turn one structure of a segmentation into a closed, outward-oriented surface in mm.

    The surface passes half-way between inside and outside voxel centres (marching cubes at
    0.5 on the binary mask, zero-padded so it always closes). Smoothing and decimation run in
    physical coordinates, so anisotropic voxels are handled.

    Parameters
    ----------
    labels : (n_i, n_j, n_k) integer ndarray
        Label image; 0 is background.
    affine_lps : (4, 4) float64
        Voxel index to LPS millimetres, e.g. ``LabelVolume.affine_lps`` from
        :func:`morphvq.io.volumes.read_label_volume` (where header units are corrected).
    label : int or sequence of int, optional
        Label(s) to mesh; None meshes every non-zero voxel.
    target_vertices : int or None
        Decimate to about this many vertices; None keeps the marching-cubes resolution.
    smoothing_iterations : int
        Taubin lambda/mu pairs; 10 removes voxel steps (about 0.03 mm shift on the benchmark).
    source : str, optional
        File name for log lines and errors.

    Returns
    -------
    vertices_mm : (n_vertices, 3) float64
        LPS coordinates.
    faces : (n_faces, 3) int64
        Consistently oriented, normals outward (positive signed volume).

    Raises
    ------
    MeshError
        When the label is absent, or the surface cannot be made closed and manifold.

    Examples
    --------
    >>> ball = (np.indices((20, 20, 20)) - 9.5) ** 2
    >>> labels = (ball.sum(axis=0) < 36).astype(np.uint8)
    >>> vertices, faces = mesh_from_labels(labels, np.eye(4), target_vertices=300)
    >>> bool(np.abs(np.linalg.norm(vertices - 9.5, axis=1) - 6).max() < 0.6)
    True
    """
    from skimage.measure import marching_cubes

    where = source or "label volume"
    labels = np.asarray(labels)
    affine = np.asarray(affine_lps, dtype=np.float64)
    if labels.ndim != 3:
        raise MeshError(f"{where}: labels must be 3D, got shape {labels.shape}")
    if affine.shape != (4, 4):
        raise MeshError(f"{where}: affine_lps must be (4, 4), got {affine.shape}")
    mask = _mask(labels, label, where)
    inside = np.argwhere(mask)
    low, high = inside.min(axis=0), inside.max(axis=0) + 1
    cropped = mask[low[0] : high[0], low[1] : high[1], low[2] : high[2]]
    padded = np.pad(cropped, 1).astype(np.float32)
    vertices_index, faces, _, _ = marching_cubes(padded, level=0.5, allow_degenerate=False)
    vertices_index = vertices_index.astype(np.float64) + (low - 1)
    vertices_mm = vertices_index @ affine[:3, :3].T + affine[:3, 3]
    logger.info("%s: marching cubes gave %d vertices", where, len(vertices_mm))

    repaired = repair_mesh(
        vertices_mm, faces.astype(np.int64), min_component_fraction=1.0, source=where
    )
    vertices_mm, faces = repaired.vertices, repaired.faces
    vertices_mm = taubin_smooth(vertices_mm, faces, iterations=smoothing_iterations)
    if target_vertices is not None:
        try:
            vertices_mm, faces = decimate_to_vertices(vertices_mm, faces, target_vertices)
        except MeshError as error:
            raise MeshError(
                f"{where}: {error}, or more smoothing iterations (staircase surfaces of "
                "many-handled segmentations decimate badly)"
            ) from error
    report = check_mesh(vertices_mm, faces)
    if not (report.is_closed and report.is_manifold and report.is_oriented):
        raise MeshError(
            f"{where}: surface is not a closed oriented manifold after meshing "
            f"({report.n_boundary_loops} holes, {report.n_non_manifold_edges} non-manifold "
            "edges); try a larger target_vertices or fewer smoothing iterations"
        )
    if report.volume is not None and report.volume < 0:
        faces = faces[:, ::-1].copy()
    logger.info(
        "%s: surface of %d vertices, genus %s, area %.3f",
        where,
        len(vertices_mm),
        report.genus,
        report.area,
    )
    return vertices_mm, faces
