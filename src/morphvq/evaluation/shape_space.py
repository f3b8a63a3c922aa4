"""Shape space of landmark configurations: GPA with scaling, tangent-space PCA, outliers.

What morphometricians run right after landmarking. Sizes are removed by scaling every
configuration to unit centroid size (kept separately as `centroid_size`), so PC scores
describe shape only; a mislandmarked specimen stands out first as a large Procrustes distance
to the mean.
"""

from __future__ import annotations

from collections.abc import Sequence
from dataclasses import dataclass

import numpy as np

from ..errors import LandmarkError

__all__ = [
    "ProcrustesFit",
    "ShapePCA",
    "centroid_size",
    "flag_outliers",
    "generalized_procrustes",
    "pc_shape",
    "procrustes_distances",
    "shape_pca",
]

# Iglewicz & Hoaglin: 0.6745 makes the MAD a consistent estimate of the SD for normal data.
_MAD_TO_SD = 0.6745


@dataclass(frozen=True)
class ProcrustesFit:
    """Result of `generalized_procrustes`.

    Attributes
    ----------
    names : tuple of str
    aligned : (n_specimens, n_landmarks, 3) float64
        Configurations centred, at unit centroid size and rotated onto ``mean``:
        ``aligned[i] = (X[i] - centroids[i]) / centroid_sizes[i] @ rotations[i]``.
    mean : (n_landmarks, 3) float64
        Consensus shape, centred and of unit centroid size.
    centroid_sizes : (n_specimens,) float64
        In the input unit (millimetres for real data).
    centroids : (n_specimens, 3) float64
    rotations : (n_specimens, 3, 3) float64
        Proper rotations (determinant +1): shapes are never mirrored.
    n_iterations : int
    converged : bool
    """

    names: tuple[str, ...]
    aligned: np.ndarray
    mean: np.ndarray
    centroid_sizes: np.ndarray
    centroids: np.ndarray
    rotations: np.ndarray
    n_iterations: int
    converged: bool


@dataclass(frozen=True)
class ShapePCA:
    """Principal components of the aligned coordinates in the tangent space at the mean.

    Attributes
    ----------
    scores : (n_specimens, n_components) float64
    components : (n_components, n_landmarks * 3) float64
        Orthonormal rows; a shape along PC j is ``mean + t * components[j].reshape(-1, 3)``.
    variance : (n_components,) float64
    variance_ratio : (n_components,) float64
        Fraction of the total shape variance; sums to 1 over all components.
    mean : (n_landmarks, 3) float64
        Average of the aligned configurations: the origin of the scores.
    """

    scores: np.ndarray
    components: np.ndarray
    variance: np.ndarray
    variance_ratio: np.ndarray
    mean: np.ndarray


def centroid_size(points: np.ndarray) -> float:
    """Square root of the summed squared distances to the centroid: the size GPA removes."""
    points = np.asarray(points, dtype=np.float64)
    return float(np.sqrt(((points - points.mean(axis=0)) ** 2).sum()))


def _rotation_onto(source: np.ndarray, target: np.ndarray) -> np.ndarray:
    """Proper rotation ``R`` minimising ``||source @ R - target||`` (Kabsch, no reflection)."""
    u, _, vt = np.linalg.svd(source.T @ target)
    flip = np.sign(np.linalg.det(u @ vt)) or 1.0
    return u @ np.diag([1.0, 1.0, flip]) @ vt


def _check_configurations(configurations, names) -> tuple[np.ndarray, tuple[str, ...]]:
    stack = np.asarray(configurations, dtype=np.float64)
    if stack.ndim != 3 or stack.shape[2] != 3:
        raise LandmarkError(
            f"configurations must be (n_specimens, n_landmarks, 3), got shape {stack.shape}"
        )
    names = (
        tuple(str(n) for n in names) if names is not None else tuple(map(str, range(len(stack))))
    )
    if len(names) != len(stack):
        raise LandmarkError(f"{len(names)} names for {len(stack)} configurations")
    if len(stack) < 2:
        raise LandmarkError(f"GPA needs at least 2 specimens, got {len(stack)}")
    if stack.shape[1] < 3:
        raise LandmarkError(f"GPA needs at least 3 landmarks, got {stack.shape[1]}")
    for name, points in zip(names, stack, strict=True):
        bad = np.flatnonzero(~np.all(np.isfinite(points), axis=1))
        if bad.size:
            raise LandmarkError(
                f"specimen {name}: landmark row(s) {(bad + 1).tolist()} are missing (NaN or "
                "infinite); GPA needs every landmark, so estimate them or leave the specimen out"
            )
    return stack, names


def generalized_procrustes(
    configurations: np.ndarray | Sequence[np.ndarray],
    names: Sequence[str] | None = None,
    *,
    tol: float = 1e-12,
    max_iter: int = 200,
) -> ProcrustesFit:
    """Superimpose configurations by translation, scaling and rotation (full GPA).

    Each configuration is centred and scaled to unit centroid size once; then every one is
    rotated onto the running mean and the mean re-estimated (and rescaled to unit size) until
    the summed squared distance to it stops falling by more than ``tol``.

    Parameters
    ----------
    configurations : (n_specimens, n_landmarks, 3) float64
        Corresponding landmarks, same order in every specimen.
    names : sequence of str, optional
        Specimen names, for error messages and the result.
    tol, max_iter
        Convergence threshold on the change in the Procrustes sum of squares, and a cap.

    Returns
    -------
    ProcrustesFit

    Raises
    ------
    LandmarkError
        A ValueError: fewer than 2 specimens or 3 landmarks, a missing (NaN) landmark (naming
        the specimen), or a configuration whose points all coincide.
    """
    stack, names = _check_configurations(configurations, names)
    centroids = stack.mean(axis=1)
    centred = stack - centroids[:, None, :]
    sizes = np.sqrt((centred**2).sum(axis=(1, 2)))
    for name, size in zip(names, sizes, strict=True):
        if not size > 0:
            raise LandmarkError(f"specimen {name}: all landmarks coincide (centroid size 0)")
    unit = centred / sizes[:, None, None]
    mean = unit[0]
    rotations = np.tile(np.eye(3), (len(unit), 1, 1))
    previous, converged, n_iterations = np.inf, False, 0
    while n_iterations < max_iter:
        n_iterations += 1
        rotations = np.stack([_rotation_onto(x, mean) for x in unit])
        aligned = np.einsum("nlj,njk->nlk", unit, rotations)
        mean = aligned.mean(axis=0)
        mean /= np.sqrt((mean**2).sum())
        sum_squares = float(((aligned - mean) ** 2).sum())
        if previous - sum_squares <= tol:
            converged = True
            break
        previous = sum_squares
    aligned = np.einsum("nlj,njk->nlk", unit, rotations)
    return ProcrustesFit(names, aligned, mean, sizes, centroids, rotations, n_iterations, converged)


def procrustes_distances(fit: ProcrustesFit) -> np.ndarray:
    """(n_specimens,) partial Procrustes distance of each aligned specimen to the mean.

    Both are at unit centroid size, so the distance is unit-free (0 = same shape).
    """
    return np.sqrt(((fit.aligned - fit.mean) ** 2).sum(axis=(1, 2)))


def flag_outliers(distances: np.ndarray, threshold: float = 3.5) -> np.ndarray:
    """(n,) bool: distances whose robust z (median and MAD) exceeds ``threshold``.

    The median and MAD ignore the outliers themselves, unlike a mean and SD that one
    mislandmarked specimen inflates. With a MAD of 0 (over half the distances equal) the mean
    absolute deviation stands in; if that is 0 too, nothing is flagged.
    """
    distances = np.asarray(distances, dtype=np.float64)
    median = np.median(distances)
    deviation = np.abs(distances - median)
    spread = np.median(deviation) / _MAD_TO_SD
    if not spread > 0:
        spread = deviation.mean() * np.sqrt(np.pi / 2)
    if not spread > 0:
        return np.zeros(distances.shape, dtype=bool)
    return (distances - median) / spread > threshold


def shape_pca(fit: ProcrustesFit, n_components: int | None = None) -> ShapePCA:
    """PCA of the aligned coordinates minus their average (tangent-space approximation).

    The average rather than the unit-size consensus is subtracted so the scores are centred
    and the ``n_specimens - 1`` components hold all the variance.

    At most ``n_specimens - 1`` components carry variance; ``n_components`` caps that.
    ``variance_ratio`` is relative to the total variance, so it sums to 1 when no component
    is dropped.
    """
    n = len(fit.aligned)
    average = fit.aligned.mean(axis=0)
    tangent = fit.aligned.reshape(n, -1) - average.reshape(1, -1)
    u, s, vt = np.linalg.svd(tangent, full_matrices=False)
    k = min(n - 1, tangent.shape[1])
    if n_components is not None:
        if int(n_components) < 1:
            raise ValueError(f"n_components must be at least 1, got {n_components}")
        k = min(k, int(n_components))
    variance = s**2 / (n - 1)
    total = variance.sum()
    ratio = variance / total if total > 0 else np.zeros_like(variance)
    # Sign convention: the largest loading of each component is positive (reproducible plots).
    signs = np.sign(vt[np.arange(len(vt)), np.abs(vt).argmax(axis=1)])
    signs[signs == 0] = 1.0
    scores = (u * s) * signs
    components = vt * signs[:, None]
    return ShapePCA(scores[:, :k], components[:k], variance[:k], ratio[:k], average)


def pc_shape(pca: ShapePCA, component: int, n_sd: float) -> np.ndarray:
    """(n_landmarks, 3) shape ``n_sd`` standard deviations along PC ``component`` (0-based)."""
    offset = n_sd * np.sqrt(pca.variance[component]) * pca.components[component]
    return pca.mean + offset.reshape(-1, 3)
