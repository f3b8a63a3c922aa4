"""ZoomOut refinement: alternate point-map extraction and functional-map growth.

Starting from a small ``fmap_12``, each step converts it to a point map ``p2p_21`` and back to a
functional map ``step`` basis functions larger, which removes high-frequency noise from the
initial map. For speed it can run on vertex samples of both shapes: the point map is then
searched among samples of shape 1 for samples of shape 2 and the new map is the least-squares
fit ``evecs_2[samples_2] C = evecs_1[image]``.
"""

from __future__ import annotations

from dataclasses import dataclass

import numpy as np
from scipy.linalg import solve_triangular

from .pointmaps import fmap_to_p2p, nearest_neighbors, p2p_to_fmap

__all__ = ["zoomout", "zoomout_schedule", "SampledBasis", "sample_vertices", "zoomout_sampled"]


def zoomout_schedule(k_start: int, k_final: int, step: int) -> list[int]:
    """Basis sizes visited after ``k_start``: ``k_start + step, ...``, ending at ``k_final``."""
    if step < 1:
        raise ValueError(f"step must be >= 1, got {step}")
    sizes = list(range(k_start + step, k_final, step))
    if k_final > k_start:
        sizes.append(k_final)
    return sizes


def sample_vertices(n_vertices: int, n_samples: int, random_state: int = 0) -> np.ndarray:
    """Sorted uniform random vertex subset (all vertices when ``n_samples >= n_vertices``)."""
    if n_samples <= 0 or n_samples >= n_vertices:
        return np.arange(n_vertices)
    rng = np.random.default_rng(random_state)
    return np.sort(rng.choice(n_vertices, size=n_samples, replace=False))


@dataclass(frozen=True)
class SampledBasis:
    """Eigenfunctions restricted to vertex samples, with the pseudo-inverses ZoomOut reuses.

    Built once per shape; every pair it takes part in then costs only matrix products.

    Attributes
    ----------
    samples : (s,) int64
    evecs : (s, k) float32
        ``evecs[samples]``.
    pinvs : dict int -> (k', s) float32
        ``pinv(evecs[:, :k'])`` for the sizes of a ZoomOut schedule (only needed on shape 2).
    """

    samples: np.ndarray
    evecs: np.ndarray
    pinvs: dict

    @classmethod
    def build(
        cls, evecs: np.ndarray, samples: np.ndarray, sizes: list[int] | tuple[int, ...] = ()
    ) -> SampledBasis:
        restricted = np.ascontiguousarray(np.asarray(evecs)[samples], dtype=np.float64)
        pinvs = {}
        if len(sizes):
            # one QR serves every prefix: A[:, :k] = Q[:, :k] R[:k, :k]
            q, r = np.linalg.qr(restricted[:, : max(sizes)])
            conditioned = np.abs(np.diag(r)).min() > 1e-10 * np.abs(np.diag(r)).max()
            for k in sizes:
                if conditioned:
                    pinv = solve_triangular(r[:k, :k], q[:, :k].T)
                else:
                    pinv = np.linalg.pinv(restricted[:, :k])
                pinvs[int(k)] = pinv.astype(np.float32)
        return cls(np.asarray(samples), restricted.astype(np.float32), pinvs)


def zoomout_sampled(
    fmap_12: np.ndarray, basis_1: SampledBasis, basis_2: SampledBasis, sizes: list[int]
) -> np.ndarray:
    """ZoomOut on precomputed :class:`SampledBasis` objects (``basis_2`` holds the pinvs).

    Returns
    -------
    fmap_12 : (sizes[-1], sizes[-1]) float32 (the input when ``sizes`` is empty)
    """
    fmap = np.asarray(fmap_12, dtype=np.float32)
    for k_new in sizes:
        k2, k1 = fmap.shape
        points = basis_1.evecs[:, :k1] @ fmap.T
        image = nearest_neighbors(basis_2.evecs[:, :k2], points)
        pinv = basis_2.pinvs.get(k_new)
        if pinv is None:
            pinv = np.linalg.pinv(basis_2.evecs[:, :k_new].astype(np.float64)).astype(np.float32)
        fmap = pinv @ basis_1.evecs[image, :k_new]
    return fmap


def zoomout(
    fmap_12: np.ndarray,
    evecs_1: np.ndarray,
    evecs_2: np.ndarray,
    mass_2: np.ndarray,
    k_final: int,
    step: int = 5,
    samples: int | tuple[np.ndarray, np.ndarray] | None = None,
    random_state: int = 0,
) -> np.ndarray:
    """Refine ``fmap_12`` by ZoomOut up to ``k_final`` basis functions on each side.

    Parameters
    ----------
    fmap_12 : (k2, k1) float
        Initial map (``k1`` and ``k2`` may differ; the first step squares it).
    evecs_1 : (n1, >=k_final) float
    evecs_2 : (n2, >=k_final) float
    mass_2 : (n2,) float
        Vertex areas of shape 2 (used by the dense variant only).
    k_final : int
    step : int
        Basis functions added per iteration.
    samples : None, int or (samples_1, samples_2)
        ``None``: dense iterations on every vertex. An int: that many random vertices of each
        shape (seeded by ``random_state``). A pair of index arrays: those vertices.
    random_state : int

    Returns
    -------
    fmap_12 : (k_final, k_final) float64

    Raises
    ------
    ValueError
        If ``k_final`` exceeds either basis.
    """
    if k_final > evecs_1.shape[1] or k_final > evecs_2.shape[1]:
        raise ValueError(
            f"k_final={k_final} exceeds the bases ({evecs_1.shape[1]}, {evecs_2.shape[1]})"
        )
    k_start = min(fmap_12.shape)
    sizes = zoomout_schedule(k_start, k_final, step)
    if samples is None:
        fmap = np.asarray(fmap_12, dtype=np.float64)
        for k_new in sizes:
            p2p_21 = fmap_to_p2p(fmap, evecs_1, evecs_2)
            fmap = p2p_to_fmap(p2p_21, evecs_1[:, :k_new], evecs_2[:, :k_new], mass_2)
        return fmap
    if isinstance(samples, int | np.integer):
        samples_1 = sample_vertices(evecs_1.shape[0], int(samples), random_state)
        samples_2 = sample_vertices(evecs_2.shape[0], int(samples), random_state + 1)
    else:
        samples_1, samples_2 = (np.asarray(s) for s in samples)
    basis_1 = SampledBasis.build(evecs_1[:, :k_final], samples_1)
    basis_2 = SampledBasis.build(evecs_2[:, :k_final], samples_2, sizes)
    return zoomout_sampled(fmap_12, basis_1, basis_2, sizes).astype(np.float64)
