"""Bilateral symmetry: find a bone's mirror plane, and undo maps that swap left and right.

Intrinsic descriptors (WKS, and anything learned from the Laplacian alone) cannot tell the two
sides of a symmetric bone apart, so a functional map between two skulls may send the left
side to the right one. Geometry can: a proper rigid motion never mirrors. Each target gets an
extrinsic self-map ``mirror`` (its reflection through its best symmetry plane, refined by ICP);
for every template, the map's landmark images and their mirrored images are compared with the
template's own configuration under a proper similarity transform, and the mirrored images are
used when they fit clearly better. Bones that are not symmetric (a hemi-mandible) get no mirror
and are left alone.
"""

from __future__ import annotations

from dataclasses import dataclass

import numpy as np
from scipy.spatial import cKDTree

__all__ = [
    "MirrorMap",
    "find_mirror",
    "mirror_vertex_map",
    "rigid_fit",
    "similarity_residual",
    "choose_orientation",
]

# A reflection whose ICP residual (median distance to the nearest vertex) is under this
# fraction of the RMS radius counts as a symmetry. Measured at 12k vertices: the 21 mouse
# skulls 0.019-0.023, the 103 hemi-mandibles 0.032-0.047 (a thin plate mirrored through
# itself is nearly, not quite, a symmetry); the threshold sits in the gap.
SYMMETRY_TOLERANCE = 0.027
# Mirrored images must fit the template configuration this much better to be used.
SWITCH_RATIO = 0.7


@dataclass(frozen=True)
class MirrorMap:
    """A bone's reflection onto itself.

    Attributes
    ----------
    vertex_map : (n,) int64, the mirror image (nearest vertex) of every vertex
    normal : (3,) float64, unit normal of the symmetry plane (before ICP refinement)
    residual : float, median distance of the mirrored surface to itself / RMS radius
    """

    vertex_map: np.ndarray
    normal: np.ndarray
    residual: float


def rigid_fit(source: np.ndarray, target: np.ndarray) -> tuple[np.ndarray, np.ndarray]:
    """Least-squares proper rotation and translation taking ``source`` onto ``target``."""
    mu_s, mu_t = source.mean(axis=0), target.mean(axis=0)
    u, _, vt = np.linalg.svd((source - mu_s).T @ (target - mu_t))
    d = np.sign(np.linalg.det(u @ vt))
    rotation = (u * np.array([1.0, 1.0, d])) @ vt  # applied as x @ rotation
    return rotation, mu_t - mu_s @ rotation


def find_mirror(
    vertices: np.ndarray,
    n_samples: int = 1500,
    iterations: int = 20,
    random_state: int = 0,
    tolerance: float = SYMMETRY_TOLERANCE,
) -> MirrorMap | None:
    """The best reflection of a surface onto itself, or None when it is not symmetric.

    Each principal axis is tried as the plane normal (through the centroid); the reflected
    samples are aligned to the surface by rigid ICP and the best-fitting plane wins.

    Parameters
    ----------
    vertices : (n, 3) float, any unit
    n_samples : int
        Vertices used for ICP (the final map covers every vertex).
    iterations : int
    random_state : int
    tolerance : float
        Largest relative residual (see :data:`SYMMETRY_TOLERANCE`) accepted as symmetric.
    """
    vertices = np.asarray(vertices, dtype=np.float64)
    center = vertices.mean(axis=0)
    centred = vertices - center
    radius = float(np.sqrt(np.mean(np.einsum("ij,ij->i", centred, centred))))
    if not np.isfinite(radius) or radius <= 0:
        return None
    rng = np.random.default_rng(random_state)
    pick = rng.permutation(len(vertices))[: min(n_samples, len(vertices))]
    coarse = centred[pick[: max(len(pick) // 3, 1)]]
    tree = cKDTree(centred)
    _, _, axes = np.linalg.svd(centred[pick], full_matrices=False)

    def icp(samples: np.ndarray, transform: tuple, steps: int) -> tuple[float, tuple]:
        for _ in range(steps):
            _, nearest = tree.query(samples @ transform[0] + transform[1])
            rotation, shift = rigid_fit(samples @ transform[0] + transform[1], centred[nearest])
            transform = (transform[0] @ rotation, transform[1] @ rotation + shift)
        distance, _ = tree.query(samples @ transform[0] + transform[1])
        return float(np.median(distance)) / radius, transform

    # A few coarse ICP steps per principal axis pick the plane; the winner is refined.
    trials = []
    for normal in axes:
        reflect = np.eye(3) - 2.0 * np.outer(normal, normal)
        trials.append((*icp(coarse, (reflect, np.zeros(3)), max(iterations // 3, 1)), normal))
    _, transform, normal = min(trials, key=lambda trial: trial[0])
    residual, (linear, shift) = icp(centred[pick], transform, iterations)
    if residual > tolerance:
        return None
    _, vertex_map = tree.query(centred @ linear + shift)
    return MirrorMap(np.asarray(vertex_map, dtype=np.int64), np.asarray(normal), residual)


def mirror_vertex_map(
    vertices: np.ndarray, symmetry: str = "auto", random_state: int = 0
) -> np.ndarray | None:
    """The mirror vertex of each vertex, or None: not symmetric, or ``symmetry`` "off".

    The one place that turns the ``symmetry`` option into a mirror map (landmarking and
    dense correspondence both ask it).
    """
    if symmetry != "auto":
        return None
    found = find_mirror(vertices, random_state=int(random_state))
    return None if found is None else found.vertex_map


def similarity_residual(source: np.ndarray, target: np.ndarray) -> np.ndarray:
    """RMS residual of the best proper similarity transform ``source -> target``, batched.

    Parameters
    ----------
    source : (L, 3) float
    target : (..., L, 3) float

    Returns
    -------
    (...,) float, in the units of ``target``
    """
    source = np.asarray(source, dtype=np.float64)
    target = np.asarray(target, dtype=np.float64)
    a = source - source.mean(axis=0)
    b = target - target.mean(axis=-2, keepdims=True)
    u, s, vt = np.linalg.svd(np.einsum("li,...lj->...ij", a, b))
    d = np.sign(np.linalg.det(u @ vt))
    s = s.copy()
    s[..., -1] *= d  # a proper rotation may not use the reflection
    trace = s.sum(axis=-1)
    sa = np.einsum("li,li->", a, a)
    sb = np.einsum("...li,...li->...", b, b)
    # min over scale and rotation of |c a R - b|^2 = sb - trace^2 / sa
    return np.sqrt(np.maximum(sb - trace**2 / max(sa, 1e-300), 0.0) / len(source))


def choose_orientation(
    template_points: np.ndarray,
    direct: np.ndarray,
    mirrored: np.ndarray,
    ratio: float = SWITCH_RATIO,
) -> bool:
    """True when the mirrored landmark images explain the template clearly better."""
    residuals = similarity_residual(template_points, np.stack([direct, mirrored]))
    return bool(residuals[1] < ratio * residuals[0])
