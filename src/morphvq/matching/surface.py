"""Points on a triangle surface: closest-point projection with barycentric coordinates.

Landmarks are not vertices: ground-truth points lie on average 0.1 mm from the nearest vertex on
the real data, so every transferred landmark is represented as a point inside a triangle.
"""

from __future__ import annotations

from dataclasses import dataclass

import numpy as np
from scipy.spatial import cKDTree

__all__ = ["SurfacePoint", "MeshSurface", "closest_point_on_triangles"]


@dataclass(frozen=True)
class SurfacePoint:
    """Points on a mesh, each as a triangle index and barycentric weights.

    Attributes
    ----------
    face : (m,) int64
    barycentric : (m, 3) float64
        Non-negative weights summing to 1 over the triangle's corners ``faces[face]``.
    """

    face: np.ndarray
    barycentric: np.ndarray

    def __len__(self) -> int:
        return int(self.face.shape[0])

    def corners(self, faces: np.ndarray) -> np.ndarray:
        """(m, 3) int64 vertex indices of each point's triangle."""
        return np.asarray(faces)[self.face]

    def positions(self, vertices: np.ndarray, faces: np.ndarray) -> np.ndarray:
        """(m, 3) float64 coordinates in the frame of ``vertices``."""
        triangles = np.asarray(vertices, dtype=np.float64)[self.corners(faces)]
        return np.einsum("mk,mkd->md", self.barycentric, triangles)


def closest_point_on_triangles(
    points: np.ndarray, a: np.ndarray, b: np.ndarray, c: np.ndarray
) -> np.ndarray:
    """Barycentric coordinates of the closest point of triangle ``(a, b, c)`` to each point.

    Vectorised Voronoi-region test (vertex, edge or interior region of the triangle).

    Parameters
    ----------
    points, a, b, c : (..., 3) float (broadcast together)

    Returns
    -------
    (..., 3) float64 barycentric weights of ``a``, ``b``, ``c``.
    """
    p, a, b, c = (np.asarray(x, dtype=np.float64) for x in (points, a, b, c))
    ab, ac, ap = b - a, c - a, p - a
    bp, cp = p - b, p - c
    d1 = np.einsum("...d,...d->...", ab, ap)
    d2 = np.einsum("...d,...d->...", ac, ap)
    d3 = np.einsum("...d,...d->...", ab, bp)
    d4 = np.einsum("...d,...d->...", ac, bp)
    d5 = np.einsum("...d,...d->...", ab, cp)
    d6 = np.einsum("...d,...d->...", ac, cp)
    va = d3 * d6 - d5 * d4
    vb = d5 * d2 - d1 * d6
    vc = d1 * d4 - d3 * d2
    tiny = 1e-300
    with np.errstate(divide="ignore", invalid="ignore"):
        v_ab = d1 / np.where(np.abs(d1 - d3) > tiny, d1 - d3, 1.0)
        w_ac = d2 / np.where(np.abs(d2 - d6) > tiny, d2 - d6, 1.0)
        den_bc = (d4 - d3) + (d5 - d6)
        w_bc = (d4 - d3) / np.where(np.abs(den_bc) > tiny, den_bc, 1.0)
        total = va + vb + vc
        total = np.where(np.abs(total) > tiny, total, 1.0)
        v_in, w_in = vb / total, vc / total
    zeros, ones = np.zeros_like(d1), np.ones_like(d1)
    conditions = [
        (d1 <= 0) & (d2 <= 0),
        (d3 >= 0) & (d4 <= d3),
        (vc <= 0) & (d1 >= 0) & (d3 <= 0),
        (d6 >= 0) & (d5 <= d6),
        (vb <= 0) & (d2 >= 0) & (d6 <= 0),
        (va <= 0) & (d4 - d3 >= 0) & (d5 - d6 >= 0),
    ]
    weight_b = np.select(conditions, [zeros, ones, v_ab, zeros, zeros, 1 - w_bc], v_in)
    weight_c = np.select(conditions, [zeros, zeros, zeros, ones, w_ac, w_bc], w_in)
    weights = np.stack([1.0 - weight_b - weight_c, weight_b, weight_c], axis=-1)
    return np.clip(weights, 0.0, 1.0) / np.clip(weights, 0.0, 1.0).sum(-1, keepdims=True)


class MeshSurface:
    """Closest-point queries on one triangle mesh (build once, query many times).

    Candidate triangles of a query are those incident to its ``n_candidates`` nearest vertices;
    exact for the near-uniform meshes this package works with (edge lengths within a small
    factor of each other) and for points closer to the surface than a few edge lengths.

    Parameters
    ----------
    vertices : (n, 3) float
    faces : (m, 3) int
    n_candidates : int
        Nearest vertices whose incident triangles are tested.
    """

    def __init__(self, vertices: np.ndarray, faces: np.ndarray, n_candidates: int = 8) -> None:
        self.vertices = np.asarray(vertices, dtype=np.float64)
        self.faces = np.asarray(faces, dtype=np.int64)
        self.n_candidates = int(min(n_candidates, len(self.vertices)))
        self._tree = cKDTree(self.vertices)
        corners = self.faces.reshape(-1)
        order = np.argsort(corners, kind="stable")
        counts = np.bincount(corners, minlength=len(self.vertices))
        width = int(counts.max(initial=1))
        starts = np.concatenate([[0], np.cumsum(counts)[:-1]])
        slot = np.arange(order.size) - np.repeat(starts, counts)
        incident = np.full((len(self.vertices), width), -1, dtype=np.int64)
        incident[corners[order], slot] = order // 3
        self._incident = incident

    @property
    def tree(self) -> cKDTree:
        """KD-tree of the vertices (shared with callers that need nearest vertices)."""
        return self._tree

    def face_normals(self, face_indices: np.ndarray) -> np.ndarray:
        """(m, 3) unit normals of the given triangles (outward for outward-oriented meshes)."""
        triangles = self.vertices[self.faces[np.asarray(face_indices, dtype=np.int64)]]
        normals = np.cross(triangles[:, 1] - triangles[:, 0], triangles[:, 2] - triangles[:, 0])
        return normals / np.maximum(np.linalg.norm(normals, axis=1, keepdims=True), 1e-300)

    def project(self, points: np.ndarray) -> tuple[np.ndarray, SurfacePoint, np.ndarray]:
        """Closest surface point of each query point.

        Parameters
        ----------
        points : (q, 3) float

        Returns
        -------
        positions : (q, 3) float64
        surface_points : SurfacePoint
        distance : (q,) float64
        """
        points = np.asarray(points, dtype=np.float64).reshape(-1, 3)
        _, nearest = self._tree.query(points, k=self.n_candidates)
        nearest = np.asarray(nearest).reshape(len(points), -1)
        candidates = self._incident[nearest].reshape(len(points), -1)  # (q, c), -1 padded
        valid = candidates >= 0
        safe = np.where(valid, candidates, 0)
        triangles = self.vertices[self.faces[safe]]  # (q, c, 3, 3)
        weights = closest_point_on_triangles(
            points[:, None], triangles[..., 0, :], triangles[..., 1, :], triangles[..., 2, :]
        )
        closest = np.einsum("qck,qckd->qcd", weights, triangles)
        squared = ((closest - points[:, None]) ** 2).sum(-1)
        squared[~valid] = np.inf
        best = np.argmin(squared, axis=1)
        rows = np.arange(len(points))
        surface_points = SurfacePoint(safe[rows, best], weights[rows, best])
        return closest[rows, best], surface_points, np.sqrt(squared[rows, best])
