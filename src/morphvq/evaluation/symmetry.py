"""Left/right swaps: which landmarks are mirror partners, and when an estimate took the wrong one.

On a bilaterally symmetric bone a map that confuses the sides puts "left zygoma" where the
right one is. Pairs are found from the expert configurations themselves (each configuration
reflected onto itself by ICP; the partner is the nearest reflected landmark, voted over
specimens), so no pairing table is needed.
"""

from __future__ import annotations

from collections.abc import Sequence

import numpy as np
from scipy.spatial import cKDTree

from ..matching.symmetry import rigid_fit

__all__ = ["bilateral_partners", "swapped_landmarks"]


def _partners_of(points: np.ndarray, iterations: int = 30) -> tuple[np.ndarray, float]:
    centred = points - points.mean(axis=0)
    tree = cKDTree(centred)
    best = None
    for normal in np.linalg.svd(centred, full_matrices=False)[2]:
        moved = centred @ (np.eye(3) - 2.0 * np.outer(normal, normal))
        for _ in range(iterations):
            _, nearest = tree.query(moved)
            rotation, shift = rigid_fit(moved, centred[nearest])
            moved = moved @ rotation + shift
        distance, nearest = tree.query(moved)
        if best is None or np.median(distance) < best[1]:
            best = (nearest, float(np.median(distance)))
    return best


def bilateral_partners(configurations: Sequence[np.ndarray]) -> np.ndarray:
    """Mirror partner of every landmark (its own index on the midline).

    Parameters
    ----------
    configurations : sequence of (L, 3) float, expert landmarks of several specimens

    Returns
    -------
    (L,) int64; ``partner[partner[i]] == i`` always holds (unpaired votes become midline).
    """
    votes = np.stack([_partners_of(np.asarray(c, dtype=np.float64))[0] for c in configurations])
    n = votes.shape[1]
    partner = np.array([np.bincount(votes[:, i], minlength=n).argmax() for i in range(n)])
    mutual = partner[partner] == np.arange(n)
    return np.where(mutual, partner, np.arange(n)).astype(np.int64)


def swapped_landmarks(predicted: np.ndarray, truth: np.ndarray, partner: np.ndarray) -> np.ndarray:
    """Estimates closer to their mirror partner's true position than to their own.

    Parameters
    ----------
    predicted, truth : (S, L, 3) float
    partner : (L,) int, from :func:`bilateral_partners`

    Returns
    -------
    (S, L) bool; always False for midline landmarks.
    """
    own = np.linalg.norm(predicted - truth, axis=-1)
    other = np.linalg.norm(predicted - truth[:, partner], axis=-1)
    return (partner != np.arange(len(partner)))[None, :] & (other < own)
