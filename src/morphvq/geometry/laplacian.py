"""Discrete Laplace-Beltrami operator: cotangent stiffness and lumped mass.

Pure functions on arrays. The cotangent formula is exact for manifold triangle meshes; for
meshes that are not manifold, ``robust_laplacian`` (Sharp & Crane's tufted cover) gives a
well-behaved operator and is used instead.
"""

from __future__ import annotations

import numpy as np
import scipy.sparse as sp

from .mesh_check import face_areas

__all__ = ["cotan_laplacian", "lumped_mass", "face_areas", "laplacian_and_mass"]


def lumped_mass(vertices: np.ndarray, faces: np.ndarray) -> np.ndarray:
    """Barycentric vertex areas (a third of each incident triangle), (n_vertices,) float64.

    They sum to the surface area, which makes ``evecs.T @ diag(mass) @ evecs = I`` an
    L2 inner product on the surface.
    """
    areas = face_areas(vertices, faces) / 3.0
    return np.bincount(faces.ravel(), weights=np.repeat(areas, 3), minlength=len(vertices))


def cotan_laplacian(vertices: np.ndarray, faces: np.ndarray) -> sp.csr_matrix:
    """Cotangent stiffness matrix, positive semi-definite, rows summing to zero.

    Entry (i, j) for an edge is ``-(cot a + cot b) / 2`` over the two angles facing the edge.

    Parameters
    ----------
    vertices : (n_vertices, 3) float64
    faces : (n_faces, 3) int64

    Returns
    -------
    (n_vertices, n_vertices) scipy.sparse.csr_matrix, float64
    """
    n_vertices = len(vertices)
    rows, cols, weights = [], [], []
    for corner in range(3):
        i = faces[:, (corner + 1) % 3]
        j = faces[:, (corner + 2) % 3]
        opposite = faces[:, corner]
        to_i = vertices[i] - vertices[opposite]
        to_j = vertices[j] - vertices[opposite]
        cos_term = np.einsum("ij,ij->i", to_i, to_j)
        sin_term = np.linalg.norm(np.cross(to_i, to_j), axis=1)
        cot = cos_term / np.maximum(sin_term, 1e-12)
        rows.append(i)
        cols.append(j)
        weights.append(0.5 * cot)
    rows = np.concatenate(rows)
    cols = np.concatenate(cols)
    weights = np.concatenate(weights)
    off_diagonal = sp.coo_matrix(
        (
            np.concatenate([-weights, -weights]),
            (np.concatenate([rows, cols]), np.concatenate([cols, rows])),
        ),
        shape=(n_vertices, n_vertices),
    ).tocsr()
    diagonal = -np.asarray(off_diagonal.sum(axis=1)).ravel()
    return (off_diagonal + sp.diags(diagonal)).tocsr()


def laplacian_and_mass(
    vertices: np.ndarray, faces: np.ndarray, kind: str = "cotan"
) -> tuple[sp.csr_matrix, np.ndarray]:
    """Stiffness and lumped mass with the chosen discretisation ("cotan" or "robust")."""
    if kind == "cotan":
        return cotan_laplacian(vertices, faces), lumped_mass(vertices, faces)
    if kind == "robust":
        import robust_laplacian

        stiffness, mass = robust_laplacian.mesh_laplacian(
            np.ascontiguousarray(vertices, dtype=np.float64), np.ascontiguousarray(faces)
        )
        return stiffness.tocsr(), np.asarray(mass.diagonal()).ravel()
    raise ValueError(f"laplacian kind {kind!r} is not one of 'cotan', 'robust'")
