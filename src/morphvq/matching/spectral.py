"""The spectral matcher: functional maps between two shapes, refined by ZoomOut, as point maps.

Shared by landmarking (template -> target) and dense correspondence (reference -> target).
Per shape, :meth:`SpectralMatcher.shape` computes once what any pair needs (descriptor
coefficients, truncated eigenbasis, ZoomOut samples); per pair, :meth:`SpectralMatcher.fmaps`
solves the regularised map (batched over sources) and refines it on the samples.
"""

from __future__ import annotations

from collections.abc import Sequence
from dataclasses import dataclass

import numpy as np

from .base import ParamsMixin
from .fmap_solvers import descriptor_coefficients, solve_regularized_fmaps
from .pointmaps import fmap_to_p2p, nearest_neighbors
from .zoomout import SampledBasis, sample_vertices, zoomout_sampled, zoomout_schedule

__all__ = ["SpectralMatcher", "SpectralShape"]


@dataclass(frozen=True)
class SpectralShape:
    """What one shape contributes to any functional map, as source or as target."""

    coefs: np.ndarray  # (n_basis, d) descriptor coefficients
    evals: np.ndarray  # (n_basis,)
    evecs: np.ndarray  # (n, k_final) float32
    sqnorm: np.ndarray  # (n,) squared row norms of evecs
    samples: SampledBasis

    @property
    def n_vertices(self) -> int:
        return len(self.evecs)


class SpectralMatcher(ParamsMixin):
    """Regularised functional maps from descriptors, refined by ZoomOut on vertex samples.

    Parameters
    ----------
    n_basis : int
        Eigenfunctions of the initial regularised map.
    fmap_lambda, resolvent_gamma : float
        Weight of the Laplacian-commutativity (resolvent) regulariser and its exponent.
    zoomout_to : int
        Final basis size of ZoomOut (``<= n_basis`` disables it).
    zoomout_step : int
    zoomout_samples : int
        Vertices sampled on each shape for ZoomOut (0: all).
    """

    def __init__(
        self,
        n_basis: int = 35,
        fmap_lambda: float = 100.0,
        resolvent_gamma: float = 0.5,
        zoomout_to: int = 100,
        zoomout_step: int = 5,
        zoomout_samples: int = 1000,
    ) -> None:
        self.n_basis = n_basis
        self.fmap_lambda = fmap_lambda
        self.resolvent_gamma = resolvent_gamma
        self.zoomout_to = zoomout_to
        self.zoomout_step = zoomout_step
        self.zoomout_samples = zoomout_samples

    @property
    def k_final(self) -> int:
        """Eigenfunctions every shape must have."""
        return max(int(self.n_basis), int(self.zoomout_to))

    def sizes(self) -> list[int]:
        return zoomout_schedule(int(self.n_basis), self.k_final, int(self.zoomout_step))

    def shape(self, operators, descriptors: np.ndarray | None, seed: int) -> SpectralShape:
        """Per-shape precomputation (``descriptors=None``: WKS from the operators).

        Raises
        ------
        ValueError
            Too few eigenpairs for the basis, or descriptors of the wrong length.
        """
        k_final = self.k_final
        if operators.evecs.shape[1] < k_final:
            raise ValueError(
                f"operators have {operators.evecs.shape[1]} eigenpairs; need {k_final} "
                "(raise ShapeSettings.n_basis or lower zoomout_to)"
            )
        if descriptors is None:
            from ..geometry.descriptors import wks

            descriptors = wks(operators.evals, operators.evecs)
        descriptors = np.asarray(descriptors)
        if descriptors.shape[0] != operators.n_vertices:
            raise ValueError(
                f"descriptors have {descriptors.shape[0]} rows for {operators.n_vertices} vertices"
            )
        evecs = np.ascontiguousarray(operators.evecs[:, :k_final], dtype=np.float32)
        samples = sample_vertices(len(evecs), int(self.zoomout_samples), seed)
        return SpectralShape(
            coefs=descriptor_coefficients(evecs, operators.mass, descriptors, int(self.n_basis)),
            evals=np.asarray(operators.evals[: int(self.n_basis)], dtype=np.float64),
            evecs=evecs,
            sqnorm=np.einsum("nk,nk->n", evecs, evecs),
            samples=SampledBasis.build(evecs, samples, self.sizes()),
        )

    def fmaps(self, sources: Sequence[SpectralShape], target: SpectralShape) -> list[np.ndarray]:
        """Refined maps source -> target, ``(k_target, k_source)`` each, one solve for all."""
        coefs = np.stack([source.coefs for source in sources])
        evals = np.stack([source.evals for source in sources])
        initial = solve_regularized_fmaps(
            coefs, target.coefs, evals, target.evals, self.fmap_lambda, self.resolvent_gamma
        )
        sizes = self.sizes()
        return [
            zoomout_sampled(fmap, source.samples, target.samples, sizes)
            for source, fmap in zip(sources, initial, strict=True)
        ]

    @staticmethod
    def images(
        fmap: np.ndarray, source: SpectralShape, target: SpectralShape, rows: np.ndarray
    ) -> np.ndarray:
        """Target vertex matched to each of the source vertices ``rows`` by ``fmap``."""
        k2, k1 = fmap.shape
        sqnorm = target.sqnorm if k2 == target.evecs.shape[1] else None
        return nearest_neighbors(source.evecs[rows, :k1] @ fmap.T, target.evecs[:, :k2], sqnorm)

    def dense_map(
        self, source: SpectralShape, target: SpectralShape
    ) -> tuple[np.ndarray, np.ndarray]:
        """Refined ``fmap`` (source -> target) and ``p2p`` (a source vertex per target vertex)."""
        fmap = self.fmaps([source], target)[0]
        return fmap, fmap_to_p2p(fmap, source.evecs, target.evecs)
