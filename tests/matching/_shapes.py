"""Small meshes with known correspondence, shared by the matching tests."""

from __future__ import annotations

import numpy as np
import trimesh

from morphvq.geometry.precompute import compute_operators


def rotation(seed: int = 0) -> np.ndarray:
    """A random proper rotation."""
    q, r = np.linalg.qr(np.random.default_rng(seed).normal(size=(3, 3)))
    q = q * np.sign(np.diag(r))
    return q if np.linalg.det(q) > 0 else -q


def ellipsoid(subdivisions: int, radii=(1.0, 0.7, 0.45), jitter: float = 0.0, seed: int = 0):
    """A triaxial ellipsoid mesh (distinct radii: low eigenvalues are simple)."""
    sphere = trimesh.creation.icosphere(subdivisions=subdivisions)
    vertices = np.asarray(sphere.vertices, dtype=np.float64)
    if jitter:
        rng = np.random.default_rng(seed)
        vertices = vertices + jitter * rng.normal(size=vertices.shape)
        vertices /= np.linalg.norm(vertices, axis=1, keepdims=True)
    return vertices * np.asarray(radii), np.asarray(sphere.faces, dtype=np.int64)


def features(points: np.ndarray) -> np.ndarray:
    """Equivariant stand-in for learned features: coordinates and a few radial bumps."""
    centers = np.array([[1, 0, 0], [-1, 0, 0], [0, 0.7, 0], [0, 0, 0.45], [0.5, 0.5, 0.2]])
    bumps = np.exp(-((points[:, None] - centers[None]) ** 2).sum(-1) / 0.3)
    return np.column_stack([points, bumps])


def pair(n_basis: int = 40):
    """Ellipsoid (shape 1) and a remeshed, rigidly moved copy (shape 2) with true maps."""
    vertices_1, faces_1 = ellipsoid(3)
    vertices_2_rest, faces_2 = ellipsoid(3, jitter=0.02, seed=1)
    moved = vertices_2_rest @ rotation(3).T + np.array([5.0, -2.0, 1.0])
    from morphvq.config import ShapeSettings

    settings = ShapeSettings(n_basis=n_basis, n_complex_basis=4)
    ops_1 = compute_operators(vertices_1, faces_1, settings)
    ops_2 = compute_operators(moved, faces_2, settings)
    from scipy.spatial import cKDTree

    true_p2p_21 = cKDTree(vertices_1).query(vertices_2_rest)[1]
    return dict(
        vertices_1=vertices_1,
        vertices_2_rest=vertices_2_rest,
        vertices_2=moved,
        faces_1=faces_1,
        faces_2=faces_2,
        ops_1=ops_1,
        ops_2=ops_2,
        features_1=features(vertices_1),
        features_2=features(vertices_2_rest),
        true_p2p_21=true_p2p_21,
    )


def symmetric_bone(jitter_seed: int) -> tuple[np.ndarray, np.ndarray]:
    """An ellipsoid with a bump on each side, mirror-symmetric about x = 0 only.

    The vertices are jittered along the surface, so the triangulation is not symmetric.
    """
    sphere = trimesh.creation.icosphere(subdivisions=4)
    v = np.asarray(sphere.vertices)
    v = v + 0.01 * np.random.default_rng(jitter_seed).normal(size=v.shape)
    v /= np.linalg.norm(v, axis=1, keepdims=True)
    v = v * [4.0, 9.0, 3.0]
    folded = np.column_stack([np.abs(v[:, 0]), v[:, 1], v[:, 2]])
    bump = np.exp(-np.sum((folded - [3.0, 4.0, 1.0]) ** 2, axis=1) / 4.0)
    return v * (1.0 + 0.3 * bump[:, None]), np.asarray(sphere.faces, dtype=np.int64)
