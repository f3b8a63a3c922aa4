"""Extrinsic refinement of a pointwise map: align the template onto the target in space.

Intrinsic maps are blind to what is obvious in 3D: on a skull (many handles, thin arches,
mirror symmetry) the spectral map is right in most places and badly wrong in some. Its
correspondences are still good enough to pose the template on the target: a robust
similarity fit of the map's correspondences, then rigid ICP of the template surface onto the
target, then a smooth non-rigid ICP (Gaussian radial basis displacement, coarse to fine).
The template's landmark neighbourhoods, carried by this deformation, land on the nearest
target vertices, and the local transfer proceeds from there as with the spectral map.
Everything is in units of ``size`` (the specimen's square-root area), so any unit works.

:func:`extrinsic_fit` is the whole step for one map (orientation, pose, deformation), shared
by landmarking (template -> target) and dense correspondence (reference -> target,
:mod:`.dense`).
"""

from __future__ import annotations

from dataclasses import dataclass

import numpy as np
from scipy.spatial import cKDTree

from .spectral import SpectralMatcher, SpectralShape
from .symmetry import SWITCH_RATIO

__all__ = [
    "Similarity",
    "robust_similarity",
    "similarity_icp",
    "NonRigidWarp",
    "nonrigid_icp",
    "ExtrinsicFit",
    "oriented_pose",
    "coverage_samples",
    "extrinsic_fit",
]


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
    steps_per_width: int = 6,
    regularisation: float = 1.0,
    keep: float = 0.9,
    target_samples: np.ndarray | None = None,
    back_weight: float = 0.5,
) -> NonRigidWarp:
    """Smoothly deform the posed ``source`` samples onto the target surface.

    At each width (fraction of ``size``) the displacement to the closest target points is
    smoothed by Gaussian RBF ridge regression centred on the current samples; the trimmed
    ``1 - keep`` farthest pairs (parts absent from the target) do not pull.

    With ``target_samples`` the fit is symmetric: each target sample also pulls its nearest
    deformed source sample (weight ``back_weight`` against the sample's own pull). One-way
    closest points only ask the template to lie *on* the target, so a part of the target
    that no template sample is near (a longer snout, a wider arch) pulls nothing and the
    template folds onto the nearest surface instead; the backward pulls make it *cover* the
    target. Skull leave-one-out, 7 targets, WKS: 0.247 -> 0.221 mm with 6 steps per width
    (RESULTS.md, "Extrinsic step").
    """
    moved = similarity.apply(source)
    back = None if target_samples is None else np.asarray(target_samples, dtype=np.float64)
    centres, used_widths, coefficients = [], [], []
    for fraction in widths:
        width = fraction * size
        for _ in range(steps_per_width):
            distance, nearest = target_tree.query(moved)
            residual = target_points[nearest] - moved
            weight = (distance <= np.quantile(distance, keep)).astype(np.float64)
            if back is not None and back_weight > 0:
                residual, weight = _with_backward_pulls(
                    moved, residual, weight, back, keep, back_weight
                )
            kernel = _kernel(moved, moved, width)
            # Weighted ridge: (W K + lambda I) c = W r; trimmed pairs only follow their neighbours.
            system = weight[:, None] * kernel + regularisation * np.eye(len(moved))
            coefficient = np.linalg.solve(system, weight[:, None] * residual)
            centres.append(moved.copy())
            used_widths.append(width)
            coefficients.append(coefficient)
            moved = moved + kernel @ coefficient
    return NonRigidWarp(similarity, tuple(centres), tuple(used_widths), tuple(coefficients))


def _with_backward_pulls(
    moved: np.ndarray,
    forward: np.ndarray,
    forward_weight: np.ndarray,
    back: np.ndarray,
    keep: float,
    back_weight: float,
) -> tuple[np.ndarray, np.ndarray]:
    """Blend each sample's forward pull with the mean pull of the target samples nearest it.

    The trimmed ``1 - keep`` farthest target samples (parts absent from the source) do not
    pull. Returns the blended residuals and the per-sample weights of the ridge fit.
    """
    distance, owner = cKDTree(moved).query(back)
    pulls = (distance <= np.quantile(distance, keep)).astype(np.float64)
    count = np.bincount(owner, weights=pulls, minlength=len(moved))
    total = np.stack(
        [
            np.bincount(owner, weights=pulls * (back[:, k] - moved[owner, k]), minlength=len(moved))
            for k in range(3)
        ],
        axis=1,
    )
    pulled = count > 0
    backward = np.zeros_like(moved)
    backward[pulled] = total[pulled] / count[pulled, None]
    back_w = back_weight * pulled
    weight = forward_weight + back_w
    blended = (forward_weight[:, None] * forward + back_w[:, None] * backward) / np.maximum(
        weight, 1e-12
    )[:, None]
    return blended, weight


def oriented_pose(
    fmap: np.ndarray,
    source: SpectralShape,
    source_vertices: np.ndarray,
    target: SpectralShape,
    target_vertices: np.ndarray,
    mirror: np.ndarray | None = None,
) -> tuple[Similarity, bool]:
    """Robust similarity pose of the source's ZoomOut samples through ``fmap``, and its side.

    The samples' images under ``fmap`` are fitted by a proper similarity; with a ``mirror``
    map (the target's reflection onto itself), their mirrored images are fitted too and used
    when the residual is clearly lower (:data:`~.symmetry.SWITCH_RATIO`): a map that swaps
    left and right cannot be followed by a rigid motion, its mirror can.

    Returns
    -------
    pose : Similarity, source frame -> target frame
    mirrored : bool, the mirrored images were used
    """
    samples = source.samples.samples
    images = SpectralMatcher.images(fmap, source, target, samples)
    points = source_vertices[samples]
    pose, residual = robust_similarity(points, target_vertices[images])
    if mirror is not None:
        flipped, flipped_residual = robust_similarity(points, target_vertices[mirror[images]])
        if flipped_residual < SWITCH_RATIO * residual:
            return flipped, True
    return pose, False


@dataclass(frozen=True)
class ExtrinsicFit:
    """The source posed and deformed onto the target (:func:`extrinsic_fit`).

    Attributes
    ----------
    warp : NonRigidWarp, source frame -> target frame
    mirrored : bool, the pose follows the mirrored map (the intrinsic map swapped sides)
    fit : float, mean distance of the deformed source samples to the target's vertices,
        relative to ``size`` (how well the source explains the target)
    source_vertices : (n_source, 3) float64
    target_tree : cKDTree of the target's vertices
    """

    warp: NonRigidWarp
    mirrored: bool
    fit: float
    source_vertices: np.ndarray
    target_tree: cKDTree

    def deform(self, points: np.ndarray) -> np.ndarray:
        """Positions (source frame) carried by the deformation into the target frame."""
        return self.warp.apply(points)

    def nearest(self, points: np.ndarray) -> np.ndarray:
        """Target vertex nearest to each deformed source position, int64."""
        _, image = self.target_tree.query(self.warp.apply(points))
        return np.asarray(image, dtype=np.int64)

    def images(self, rows: np.ndarray) -> np.ndarray:
        """Target vertex of each source vertex ``rows``: nearest to the deformed source."""
        return self.nearest(self.source_vertices[rows])

    def deformed_source(self) -> np.ndarray:
        """Every source vertex, deformed onto the target, (n_source, 3)."""
        return self.warp.apply(self.source_vertices)


def coverage_samples(vertices: np.ndarray, count: int = 3000, seed: int = 0) -> np.ndarray:
    """The target points that pull the template back: ``count`` vertices, seeded (0: every
    call on the same mesh picks the same ones)."""
    rng = np.random.default_rng(seed)
    return vertices[rng.choice(len(vertices), min(int(count), len(vertices)), replace=False)]


def _pulling_points(
    target_vertices: np.ndarray, given: np.ndarray | None, coverage: float
) -> np.ndarray | None:
    if coverage <= 0:
        return None
    return coverage_samples(target_vertices) if given is None else given


def extrinsic_fit(
    fmap: np.ndarray,
    source: SpectralShape,
    source_vertices: np.ndarray,
    target: SpectralShape,
    target_vertices: np.ndarray,
    target_tree: cKDTree,
    size: float,
    *,
    mirror: np.ndarray | None = None,
    samples: int = 1000,
    widths: tuple[float, ...] = (0.2, 0.1, 0.05),
    coverage: float = 0.5,
    steps: int = 6,
    target_samples: np.ndarray | None = None,
) -> ExtrinsicFit:
    """Pose the source onto the target with ``fmap``'s correspondences, then deform it.

    The pose (:func:`oriented_pose`, mirrored when ``mirror`` is given and the map swaps
    sides) is refined by similarity ICP on every ZoomOut sample of the source, then the first
    ``samples`` of them steer a smooth non-rigid ICP (Gaussian widths ``widths``, fractions
    of ``size``).

    Parameters
    ----------
    fmap : (k_target, k_source) refined functional map source -> target
    source, target : SpectralShape
    source_vertices, target_vertices : (n, 3) float64, any unit (the same for both)
    target_tree : cKDTree of ``target_vertices``
    size : float, the length unit (the specimens' square-root area)
    mirror : (n_target,) int, the target's mirror vertex map; None: not symmetric
    samples : int, centres of the non-rigid deformation (its cost is cubic in them)
    widths : tuple of float
    coverage : float, weight of the target's points (:func:`coverage_samples`) pulling the template
        (:func:`nonrigid_icp`'s ``back_weight``); 0: one-way closest points
    steps : int, closest-point updates per width (:func:`nonrigid_icp`'s ``steps_per_width``)
    target_samples : (m, 3) float, the target points that pull back; None: drawn here by
        :func:`coverage_samples` (a caller mapping many templates onto one target draws them
        once and passes them)
    """
    source_vertices = np.asarray(source_vertices, dtype=np.float64)
    target_vertices = np.asarray(target_vertices, dtype=np.float64)
    pose, mirrored = oriented_pose(fmap, source, source_vertices, target, target_vertices, mirror)
    points = source_vertices[source.samples.samples]
    pose = similarity_icp(points, target_tree, target_vertices, pose)
    # The pose uses every sample; the smooth deformation, whose cost is cubic in the
    # number of centres, a subset of them.
    warp = nonrigid_icp(
        points[: int(samples)],
        target_tree,
        target_vertices,
        pose,
        size=size,
        widths=tuple(widths),
        steps_per_width=int(steps),
        target_samples=_pulling_points(target_vertices, target_samples, coverage),
        back_weight=float(coverage),
    )
    fit = float(np.mean(target_tree.query(warp.apply(points))[0])) / size
    return ExtrinsicFit(warp, mirrored, fit, source_vertices, target_tree)
