"""Extrinsic refinement of a pointwise map: align the template onto the target in space.

Intrinsic maps are blind to what is obvious in 3D: on a skull (many handles, thin arches,
mirror symmetry) the spectral map is right in most places and badly wrong in some. Its
correspondences are still good enough to pose the template on the target: a robust
similarity fit of the map's correspondences, then rigid ICP of the template surface onto the
target, then a smooth non-rigid ICP (Gaussian radial basis displacement, coarse to fine).
The template's landmark neighbourhoods, carried by this deformation, land on the nearest
target vertices, and the local transfer proceeds from there as with the spectral map.
Everything is in units of ``size`` (the specimen's square-root area), so any unit works.
"""

from __future__ import annotations

from dataclasses import dataclass

import numpy as np
from scipy.spatial import cKDTree

__all__ = ["Similarity", "robust_similarity", "similarity_icp", "NonRigidWarp", "nonrigid_icp"]


@dataclass(frozen=True)
class Similarity:
    """``x -> scale * x @ rotation + translation``, rotation proper."""

    scale: float
    rotation: np.ndarray
    translation: np.ndarray

    def apply(self, points: np.ndarray) -> np.ndarray:
        return self.scale * np.asarray(points) @ self.rotation + self.translation


def _weighted_similarity(source: np.ndarray, target: np.ndarray, weights: np.ndarray) -> Similarity:
    w = weights / max(weights.sum(), 1e-300)
    mu_s, mu_t = w @ source, w @ target
    a, b = source - mu_s, target - mu_t
    u, s, vt = np.linalg.svd((a * w[:, None]).T @ b)
    d = np.sign(np.linalg.det(u @ vt)) or 1.0
    rotation = (u * np.array([1.0, 1.0, d])) @ vt
    variance = float(w @ np.einsum("ij,ij->i", a, a))
    scale = float((s[0] + s[1] + d * s[2]) / max(variance, 1e-300))
    return Similarity(scale, rotation, mu_t - scale * mu_s @ rotation)


def robust_similarity(
    source: np.ndarray, target: np.ndarray, iterations: int = 8, keep: float = 0.5
) -> tuple[Similarity, float]:
    """Similarity fit of correspondences, refitted on the best ``keep`` fraction each time.

    Returns the transform and the median residual of the kept fraction (target units).
    """
    source = np.asarray(source, dtype=np.float64)
    target = np.asarray(target, dtype=np.float64)
    weights = np.ones(len(source))
    for _ in range(iterations):
        transform = _weighted_similarity(source, target, weights)
        residual = np.linalg.norm(transform.apply(source) - target, axis=1)
        weights = (residual <= np.quantile(residual, keep)).astype(np.float64)
    return transform, float(np.median(residual[weights > 0]))


def similarity_icp(
    source: np.ndarray,
    target_tree: cKDTree,
    target_points: np.ndarray,
    initial: Similarity,
    iterations: int = 20,
    keep: float = 0.8,
) -> Similarity:
    """Trimmed ICP with scale: the closest ``keep`` fraction of pairs drives each update."""
    transform = initial
    for _ in range(iterations):
        moved = transform.apply(source)
        distance, nearest = target_tree.query(moved)
        weights = (distance <= np.quantile(distance, keep)).astype(np.float64)
        transform = _weighted_similarity(source, target_points[nearest], weights)
    return transform


@dataclass(frozen=True)
class NonRigidWarp:
    """A similarity followed by a sum of Gaussian RBF displacement fields (coarse to fine)."""

    similarity: Similarity
    centres: tuple[np.ndarray, ...]
    widths: tuple[float, ...]
    coefficients: tuple[np.ndarray, ...]

    def apply(self, points: np.ndarray) -> np.ndarray:
        moved = self.similarity.apply(points)
        for centres, width, coefficients in zip(
            self.centres, self.widths, self.coefficients, strict=True
        ):
            moved = moved + _kernel(moved, centres, width) @ coefficients
        return moved


def _kernel(points: np.ndarray, centres: np.ndarray, width: float) -> np.ndarray:
    squared = (
        np.einsum("ij,ij->i", points, points)[:, None]
        - 2.0 * points @ centres.T
        + np.einsum("ij,ij->i", centres, centres)[None, :]
    )
    return np.exp(-np.maximum(squared, 0.0) / (2.0 * width * width))


def nonrigid_icp(
    source: np.ndarray,
    target_tree: cKDTree,
    target_points: np.ndarray,
    similarity: Similarity,
    size: float,
    widths: tuple[float, ...] = (0.2, 0.1, 0.05),
    steps_per_width: int = 3,
    regularisation: float = 1.0,
    keep: float = 0.9,
) -> NonRigidWarp:
    """Smoothly deform the posed ``source`` samples onto the target surface.

    At each width (fraction of ``size``) the displacement to the closest target points is
    smoothed by Gaussian RBF ridge regression centred on the current samples; the trimmed
    ``1 - keep`` farthest pairs (parts absent from the target) do not pull.
    """
    moved = similarity.apply(source)
    centres, used_widths, coefficients = [], [], []
    for fraction in widths:
        width = fraction * size
        for _ in range(steps_per_width):
            distance, nearest = target_tree.query(moved)
            residual = target_points[nearest] - moved
            weight = (distance <= np.quantile(distance, keep)).astype(np.float64)
            kernel = _kernel(moved, moved, width)
            # Weighted ridge: (W K + lambda I) c = W r; trimmed pairs only follow their neighbours.
            system = weight[:, None] * kernel + regularisation * np.eye(len(moved))
            coefficient = np.linalg.solve(system, weight[:, None] * residual)
            centres.append(moved.copy())
            used_widths.append(width)
            coefficients.append(coefficient)
            moved = moved + kernel @ coefficient
    return NonRigidWarp(similarity, tuple(centres), tuple(used_widths), tuple(coefficients))
