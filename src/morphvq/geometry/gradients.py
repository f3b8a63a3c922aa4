"""Per-vertex tangent-plane gradient operators (DiffusionNet's gradient features).

The gradient of a scalar field at a vertex is the least-squares fit of the field's
differences along the incident edges, projected into the vertex tangent plane. Built fully
vectorised over edges (a Python loop over vertices costs 40x more on 12k vertices).
"""

from __future__ import annotations

import numpy as np
import scipy.sparse as sp

__all__ = ["tangent_frames", "vertex_gradient_operators"]


def tangent_frames(vertices: np.ndarray, faces: np.ndarray) -> np.ndarray:
    """Per-vertex orthonormal frames ``[basis_x, basis_y, normal]``, (n, 3, 3) float64.

    potpourri3d's frames, so that the gradients and the connection Laplacian express tangent
    vectors as complex numbers in the same frames.
    """
    import potpourri3d as pp3d

    solver = pp3d.MeshVectorHeatSolver(vertices, faces)
    basis_x, basis_y, normal = solver.get_tangent_frames()
    return np.stack([basis_x, basis_y, normal], axis=1)


def _directed_edges(faces: np.ndarray, n_vertices: int) -> tuple[np.ndarray, np.ndarray]:
    pairs = np.concatenate([faces[:, [0, 1]], faces[:, [1, 2]], faces[:, [2, 0]]])
    pairs = np.concatenate([pairs, pairs[:, ::-1]])
    keys = np.unique(pairs[:, 0] * n_vertices + pairs[:, 1])
    return keys // n_vertices, keys % n_vertices


def vertex_gradient_operators(
    vertices: np.ndarray, faces: np.ndarray, frames: np.ndarray, regularization: float = 1e-8
) -> tuple[sp.csr_matrix, sp.csr_matrix]:
    """Sparse operators giving each vertex's gradient components along its frame axes.

    For vertex i with neighbours j, edge vectors are projected to 2D tangent coordinates
    ``e_ij``; the gradient ``g_i`` minimises ``sum_j w_ij (e_ij . g_i - (f_j - f_i))^2`` with
    inverse-length weights. The 2x2 normal equations are solved in closed form for all
    vertices at once. A linear function is reproduced exactly on a planar neighbourhood.

    Returns
    -------
    grad_x, grad_y : (n_vertices, n_vertices) csr float64
    """
    n_vertices = len(vertices)
    source, target = _directed_edges(faces, n_vertices)
    edge = vertices[target] - vertices[source]
    coord_x = np.einsum("ij,ij->i", edge, frames[source, 0])
    coord_y = np.einsum("ij,ij->i", edge, frames[source, 1])
    length_sq = coord_x**2 + coord_y**2
    weight = 1.0 / np.sqrt(np.maximum(length_sq, 1e-30))
    scale = np.bincount(source, weights=length_sq, minlength=n_vertices) / np.maximum(
        np.bincount(source, minlength=n_vertices), 1
    )
    a_xx = np.bincount(source, weights=weight * coord_x * coord_x, minlength=n_vertices)
    a_xy = np.bincount(source, weights=weight * coord_x * coord_y, minlength=n_vertices)
    a_yy = np.bincount(source, weights=weight * coord_y * coord_y, minlength=n_vertices)
    ridge = regularization * np.maximum(scale, 1e-30)
    a_xx, a_yy = a_xx + ridge, a_yy + ridge
    determinant = a_xx * a_yy - a_xy**2
    inv_xx, inv_xy, inv_yy = a_yy / determinant, -a_xy / determinant, a_xx / determinant
    # Coefficient of (f_j - f_i) in each gradient component.
    coef_x = weight * (inv_xx[source] * coord_x + inv_xy[source] * coord_y)
    coef_y = weight * (inv_xy[source] * coord_x + inv_yy[source] * coord_y)

    def assemble(coefficients: np.ndarray) -> sp.csr_matrix:
        off = sp.coo_matrix((coefficients, (source, target)), shape=(n_vertices, n_vertices))
        diagonal = np.bincount(source, weights=coefficients, minlength=n_vertices)
        return (off - sp.diags(diagonal)).tocsr()

    return assemble(coef_x), assemble(coef_y)
