"""Point maps <-> functional maps, and nearest neighbours in spectral embeddings.

Conventions: ``fmap_12`` is ``(k2, k1)`` and transports functions from shape 1 to shape 2;
``p2p_21`` is ``(n2,)`` and gives every vertex of shape 2 a vertex of shape 1 (its pull-back
is ``f1[p2p_21]``). Both directions are read from one common embedding: shape 1 as the rows of
``evecs_1 @ fmap_12.T`` and shape 2 as the rows of ``evecs_2`` (the authors' convention).
"""

from __future__ import annotations

import numpy as np

__all__ = [
    "nearest_neighbors",
    "fmap_embeddings",
    "fmap_to_p2p",
    "query_p2p",
    "query_p2p_12",
    "p2p_to_fmap",
]

_BLOCK_ELEMENTS = 4_000_000  # distance-matrix entries per block (16 MB in float32)


def nearest_neighbors(
    queries: np.ndarray,
    points: np.ndarray,
    points_sqnorm: np.ndarray | None = None,
    return_distance: bool = False,
) -> np.ndarray | tuple[np.ndarray, np.ndarray]:
    """Exact Euclidean nearest neighbour of each query row among ``points`` rows.

    Uses blocked matrix products (``|p|^2 - 2 q.p``) with an argmin, which is fast with BLAS in
    the 30-200 dimensions of spectral embeddings where k-d trees degrade to brute force.

    Parameters
    ----------
    queries : (m, d) float
    points : (n, d) float
    points_sqnorm : (n,) float, optional
        Precomputed ``(points**2).sum(1)``, to reuse across calls with the same points.
    return_distance : bool
        Also return the Euclidean distances.

    Returns
    -------
    index : (m,) int64
    distance : (m,) float64, only with ``return_distance``
    """
    queries = np.asarray(queries)
    points = np.asarray(points)
    dtype = np.result_type(queries.dtype, points.dtype, np.float32)
    queries = queries.astype(dtype, copy=False)
    points = points.astype(dtype, copy=False)
    if queries.ndim != 2 or points.ndim != 2 or queries.shape[1] != points.shape[1]:
        raise ValueError(f"queries {queries.shape} and points {points.shape} must be (., d)")
    if points_sqnorm is None:
        points_sqnorm = np.einsum("nd,nd->n", points, points)
    points_sqnorm = np.asarray(points_sqnorm, dtype=dtype)
    n_queries = queries.shape[0]
    index = np.empty(n_queries, dtype=np.int64)
    best = np.empty(n_queries, dtype=np.float64)
    block = max(1, _BLOCK_ELEMENTS // max(points.shape[0], 1))
    points_t = points.T
    for start in range(0, n_queries, block):
        stop = min(start + block, n_queries)
        scores = queries[start:stop] @ points_t
        scores *= -2.0
        scores += points_sqnorm
        arg = np.argmin(scores, axis=1)
        index[start:stop] = arg
        if return_distance:
            best[start:stop] = scores[np.arange(stop - start), arg]
    if not return_distance:
        return index
    qnorm = np.einsum("nd,nd->n", queries, queries).astype(np.float64)
    return index, np.sqrt(np.maximum(best + qnorm, 0.0))


def fmap_embeddings(
    fmap_12: np.ndarray, evecs_1: np.ndarray, evecs_2: np.ndarray
) -> tuple[np.ndarray, np.ndarray]:
    """Common embedding of both shapes: ``evecs_1[:, :k1] @ fmap_12.T`` and ``evecs_2[:, :k2]``.

    Returns
    -------
    embedding_1 : (n1, k2)
    embedding_2 : (n2, k2)
    """
    k2, k1 = fmap_12.shape
    _check_basis(evecs_1, k1, "evecs_1")
    _check_basis(evecs_2, k2, "evecs_2")
    dtype = np.result_type(evecs_1.dtype, np.float32)
    embedding_1 = evecs_1[:, :k1] @ fmap_12.T.astype(dtype)
    return embedding_1, evecs_2[:, :k2]


def fmap_to_p2p(fmap_12: np.ndarray, evecs_1: np.ndarray, evecs_2: np.ndarray) -> np.ndarray:
    """Dense point map ``p2p_21`` from ``fmap_12``: each vertex of shape 2 to one of shape 1.

    Vertex ``y`` of shape 2 goes to the vertex of shape 1 whose row of ``evecs_1 @ fmap_12.T``
    is nearest to ``evecs_2[y]``.

    Parameters
    ----------
    fmap_12 : (k2, k1) float
    evecs_1 : (n1, >=k1) float
    evecs_2 : (n2, >=k2) float

    Returns
    -------
    p2p_21 : (n2,) int64
    """
    embedding_1, embedding_2 = fmap_embeddings(fmap_12, evecs_1, evecs_2)
    return nearest_neighbors(embedding_2, embedding_1)


def query_p2p(
    fmap_12: np.ndarray,
    evecs_1: np.ndarray,
    evecs_2: np.ndarray,
    query_vertices_2: np.ndarray,
) -> np.ndarray:
    """Rows ``query_vertices_2`` of :func:`fmap_to_p2p`, without computing the dense map.

    Returns
    -------
    (len(query_vertices_2),) int64
        Vertex of shape 1 for each queried vertex of shape 2.
    """
    embedding_1, embedding_2 = fmap_embeddings(fmap_12, evecs_1, evecs_2)
    return nearest_neighbors(embedding_2[np.asarray(query_vertices_2)], embedding_1)


def query_p2p_12(
    fmap_12: np.ndarray,
    evecs_1: np.ndarray,
    evecs_2: np.ndarray,
    query_vertices_1: np.ndarray,
) -> np.ndarray:
    """The other direction from the same map: each queried vertex of shape 1 to shape 2.

    Vertex ``x`` of shape 1 goes to the vertex of shape 2 whose row of ``evecs_2`` is nearest
    to row ``x`` of ``evecs_1 @ fmap_12.T`` (the adjoint reading, exact for orthogonal maps).

    Returns
    -------
    (len(query_vertices_1),) int64
    """
    k2, k1 = fmap_12.shape
    _check_basis(evecs_1, k1, "evecs_1")
    _check_basis(evecs_2, k2, "evecs_2")
    rows = evecs_1[np.asarray(query_vertices_1), :k1] @ fmap_12.T
    return nearest_neighbors(rows, evecs_2[:, :k2])


def p2p_to_fmap(
    p2p_21: np.ndarray,
    evecs_1: np.ndarray,
    evecs_2: np.ndarray,
    mass_2: np.ndarray | None = None,
) -> np.ndarray:
    """Functional map ``fmap_12`` induced by the point map ``p2p_21`` (pull-back of functions).

    ``fmap_12 = evecs_2^T M2 evecs_1[p2p_21]`` (mass-orthonormal basis) or, without ``mass_2``,
    the least-squares solution ``pinv(evecs_2) @ evecs_1[p2p_21]``.

    Parameters
    ----------
    p2p_21 : (n2,) int
    evecs_1 : (n1, k1) float
    evecs_2 : (n2, k2) float
    mass_2 : (n2,) float, optional

    Returns
    -------
    fmap_12 : (k2, k1) float64
    """
    p2p_21 = np.asarray(p2p_21)
    if p2p_21.shape[0] != evecs_2.shape[0]:
        raise ValueError(f"p2p_21 has {p2p_21.shape[0]} entries for {evecs_2.shape[0]} vertices")
    pulled = np.asarray(evecs_1, dtype=np.float64)[p2p_21]
    basis_2 = np.asarray(evecs_2, dtype=np.float64)
    if mass_2 is None:
        return np.linalg.lstsq(basis_2, pulled, rcond=None)[0]
    return basis_2.T @ (np.asarray(mass_2, dtype=np.float64)[:, None] * pulled)


def _check_basis(evecs: np.ndarray, k: int, name: str) -> None:
    if evecs.ndim != 2 or evecs.shape[1] < k:
        raise ValueError(f"{name} has shape {evecs.shape}; the map needs {k} basis functions")
