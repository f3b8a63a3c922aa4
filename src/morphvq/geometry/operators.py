"""The per-shape spectral operators every later stage consumes (one container, no tuples)."""

from __future__ import annotations

from dataclasses import dataclass

import numpy as np
import scipy.sparse as sp

__all__ = ["ShapeOperators"]


@dataclass(frozen=True)
class ShapeOperators:
    """Everything precomputed for one mesh, in its centred unit-area frame.

    ``vertices_normalized = (vertices_mm - center) * scale``; multiply by ``1 / scale`` and add
    ``center`` to return to the input mesh's own frame and units.

    Attributes
    ----------
    vertices_normalized : (n, 3) float32
    faces : (m, 3) int64
    center : (3,) float64
    scale : float
    mass : (n,) float32            lumped (barycentric) vertex areas, sum 1
    laplacian : (n, n) csr float32 cotangent stiffness, positive semi-definite
    evals : (k,) float32           ascending, first ~0
    evecs : (n, k) float32         mass-orthonormal: evecs.T @ diag(mass) @ evecs = I
    frames : (n, 3, 3) float32     per-vertex [basis_x, basis_y, normal] (potpourri3d's frames)
    grad_x, grad_y : (n, n) csr float32
        Per-vertex gradient of a scalar field, components along basis_x / basis_y.
    complex_evals : (kc,) float32           connection-Laplacian eigenvalues, ascending
    complex_evecs : (n, kc) complex64       mass-orthonormal tangent-vector basis
    spectral_gradient : (kc, n) complex64
        pinv(complex_evecs) @ (grad_x + i grad_y): maps a scalar field to the spectral
        coefficients of its gradient vector field.
    """

    vertices_normalized: np.ndarray
    faces: np.ndarray
    center: np.ndarray
    scale: float
    mass: np.ndarray
    laplacian: sp.csr_matrix
    evals: np.ndarray
    evecs: np.ndarray
    frames: np.ndarray
    grad_x: sp.csr_matrix
    grad_y: sp.csr_matrix
    complex_evals: np.ndarray
    complex_evecs: np.ndarray
    spectral_gradient: np.ndarray

    @property
    def n_vertices(self) -> int:
        return int(self.vertices_normalized.shape[0])

    def to_mm(self, points_normalized: np.ndarray) -> np.ndarray:
        """Map points from the normalised frame back to the input mesh's frame."""
        return np.asarray(points_normalized, dtype=np.float64) / self.scale + self.center

    def to_normalized(self, points_mm: np.ndarray) -> np.ndarray:
        """Map points from the input mesh's frame into the normalised frame."""
        return (np.asarray(points_mm, dtype=np.float64) - self.center) * self.scale
