"""Carrying semilandmarks through a vertex map onto another surface, and combining estimates.

`carry_points` moves points from a reference to a target through the vertex-to-vertex map
of a functional map; with several references, `surface_median` combines their estimates
robustly on the target's surface. Pure geometry: no files, no settings.
"""

from __future__ import annotations

from collections.abc import Callable

import numpy as np

from ..matching.surface import MeshSurface

__all__ = ["N_NEIGHBOURS", "carry_points", "surface_median"]

N_NEIGHBOURS = 7  # reference vertices around each point whose images locate it on the target


def _local_similarity(source: np.ndarray, target: np.ndarray, weights: np.ndarray):
    """Per row, the similarity (centre, scale, rotation) taking ``source`` onto ``target``.

    ``source`` and ``target`` are (q, k, 3), ``weights`` (q, k) in {0, 1}; reflections are
    excluded, so a patch is never mirrored.
    """
    w = weights[..., None] / weights.sum(axis=1)[:, None, None]
    source_centre = (w * source).sum(axis=1)
    target_centre = (w * target).sum(axis=1)
    a = (source - source_centre[:, None]) * np.sqrt(w)
    b = (target - target_centre[:, None]) * np.sqrt(w)
    u, singular, vt = np.linalg.svd(np.einsum("qki,qkj->qij", a, b))
    flip = np.sign(np.linalg.det(u @ vt))
    flip[flip == 0] = 1.0
    d = np.ones((len(a), 3))
    d[:, 2] = flip
    rotation = np.einsum("qij,qj,qjk->qik", u, d, vt)
    scale = (singular * d).sum(axis=1) / np.maximum((a**2).sum(axis=(1, 2)), 1e-300)
    return source_centre, target_centre, scale, rotation


def _apply(fit, points: np.ndarray) -> np.ndarray:
    source_centre, target_centre, scale, rotation = fit
    offsets = np.einsum("qki,qij->qkj", points - source_centre[:, None], rotation)
    return target_centre[:, None] + scale[:, None, None] * offsets


def carry_points(
    reference_vertices: np.ndarray,
    point_vertices: np.ndarray,
    images: Callable[[np.ndarray], np.ndarray],
    target_vertices: np.ndarray,
    target_faces: np.ndarray,
    n_neighbours: int = N_NEIGHBOURS,
) -> np.ndarray:
    """(n_points, 3) positions on the target surface of reference points ``point_vertices``.

    ``point_vertices`` is either (n_points,) reference vertex indices or (n_points, 3) float
    positions on (or near) the reference surface, such as points of a curve. Each point's
    ``n_neighbours`` nearest reference vertices are mapped with ``images``
    (reference vertex indices -> target vertex indices); a local similarity fitted to those
    pairs (refitted once without matches far off the fit) carries the point, and the result
    is projected onto the target triangles. A vertex-to-vertex map thus places points between
    target vertices, a rigid motion is followed exactly, and a single stray match is ignored.
    """
    from scipy.spatial import cKDTree

    reference_vertices = np.asarray(reference_vertices, dtype=np.float64)
    target_vertices = np.asarray(target_vertices, dtype=np.float64)
    given = np.asarray(point_vertices)
    if given.ndim == 2 and given.shape[1:] == (3,) and np.issubdtype(given.dtype, np.floating):
        queries = given.astype(np.float64)
    else:
        queries = reference_vertices[given.astype(np.int64).reshape(-1)]
    k = int(min(max(n_neighbours, 3), len(reference_vertices)))
    _, neighbours = cKDTree(reference_vertices).query(queries, k=k)
    neighbours = np.asarray(neighbours).reshape(len(queries), k)
    matched = np.asarray(images(neighbours.reshape(-1))).reshape(neighbours.shape)
    source, target = reference_vertices[neighbours], target_vertices[matched]
    weights = np.ones(neighbours.shape)
    for _ in range(2):
        fit = _local_similarity(source, target, weights)
        moved = _apply(fit, source)
        residual = np.linalg.norm(moved - target, axis=2)
        typical = np.median(residual, axis=1, keepdims=True)
        keep = residual <= 3.0 * typical + 1e-12
        if keep.sum(axis=1).min() < 3:
            break
        weights = keep.astype(np.float64)
    estimate = _apply(fit, queries[:, None])[:, 0]
    positions, _, _ = MeshSurface(target_vertices, target_faces).project(estimate)
    return positions


def surface_median(
    estimates: np.ndarray, vertices: np.ndarray, faces: np.ndarray, n_iterations: int = 50
) -> tuple[np.ndarray, np.ndarray]:
    """Robust per-point combination of ``estimates`` (k, n, 3) on the surface ``vertices``.

    Returns ``(combined, spread)``: the geometric median of the k estimates of every point
    (Weiszfeld iterations, so one estimate far off moves it little) projected onto the
    triangles, and the spread, the median distance of the estimates to the combined point
    (NaN where k is 1: a single estimate says nothing about its own error).
    """
    estimates = np.asarray(estimates, dtype=np.float64)
    if estimates.ndim != 3 or estimates.shape[2] != 3 or len(estimates) == 0:
        raise ValueError(f"estimates must be (k>=1, n, 3), got {estimates.shape}")
    centre = np.median(estimates, axis=0)
    for _ in range(n_iterations):
        distance = np.linalg.norm(estimates - centre, axis=2)  # (k, n)
        weight = 1.0 / np.maximum(distance, 1e-12)
        moved = (weight[..., None] * estimates).sum(axis=0) / weight.sum(axis=0)[:, None]
        if np.abs(moved - centre).max() < 1e-12:
            centre = moved
            break
        centre = moved
    combined, _, _ = MeshSurface(vertices, faces).project(centre)
    if len(estimates) == 1:
        return combined, np.full(len(combined), np.nan)
    spread = np.median(np.linalg.norm(estimates - combined, axis=2), axis=0)
    return combined, spread
