"""How trustworthy a functional map is, without ground truth (for weighting templates)."""

from __future__ import annotations

import numpy as np

__all__ = ["orthogonality_error", "bijectivity_error", "quality_weights"]


def orthogonality_error(fmap_12: np.ndarray) -> np.ndarray:
    """Relative distortion ``||C C^T - I||_F / sqrt(k2)`` (0 for an area-preserving map).

    Parameters
    ----------
    fmap_12 : (..., k2, k1) float

    Returns
    -------
    (...,) float64
    """
    fmap = np.asarray(fmap_12, dtype=np.float64)
    k2 = fmap.shape[-2]
    gram = fmap @ np.swapaxes(fmap, -1, -2)
    return np.linalg.norm(gram - np.eye(k2), axis=(-2, -1)) / np.sqrt(k2)


def bijectivity_error(fmap_12: np.ndarray, fmap_21: np.ndarray) -> np.ndarray:
    """Relative cycle error ``||C21 C12 - I||_F / sqrt(k1)`` of a map and its reverse.

    Parameters
    ----------
    fmap_12 : (..., k2, k1) float
    fmap_21 : (..., k1, k2) float

    Returns
    -------
    (...,) float64
    """
    cycle = np.asarray(fmap_21, dtype=np.float64) @ np.asarray(fmap_12, dtype=np.float64)
    k1 = cycle.shape[-1]
    return np.linalg.norm(cycle - np.eye(k1), axis=(-2, -1)) / np.sqrt(k1)


def quality_weights(errors: np.ndarray) -> np.ndarray:
    """Weights in (0, 1] from map errors: ``median / max(error, median)`` (the best half get 1).

    Parameters
    ----------
    errors : (n,) float, non-negative

    Returns
    -------
    (n,) float64
        0 for non-finite errors (templates without a map).
    """
    errors = np.asarray(errors, dtype=np.float64)
    finite = np.isfinite(errors)
    if not finite.any():
        return np.zeros_like(errors)
    typical = max(float(np.median(errors[finite])), 1e-12)
    return np.where(finite, typical / np.maximum(np.where(finite, errors, 1.0), typical), 0.0)
