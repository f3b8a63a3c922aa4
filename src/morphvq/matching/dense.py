"""Dense correspondence reference -> target that keeps left and right on symmetric bones.

The spectral matcher's dense maps are intrinsic: on a bilaterally symmetric bone (a skull)
they may send the reference's left side to the target's right. Dense correspondence gets the
treatment landmarking gets (:mod:`.symmetry`, :mod:`.extrinsic`): the target's mirror map is
found once (``symmetry="auto"``); with ``extrinsic`` on (``"auto"``: when the target is
symmetric) the reference is posed on the target with the map's correspondences, mirrored when
that fits clearly better, and deformed onto it (:func:`~.extrinsic.extrinsic_fit`), and the
correspondence is read off the deformed reference. With a mirror and ``extrinsic="off"`` only
the orientation is checked, and the intrinsic map is mirrored when it swaps sides. On a bone
without a mirror symmetry (a hemi-mandible) and ``extrinsic="auto"``, the map is the intrinsic
one, unchanged.

Both directions come from the same correspondence: :meth:`DenseCorrespondence.images`
(reference vertices -> target vertices, what carrying points needs) and
:meth:`DenseCorrespondence.p2p_to_reference` (a reference vertex per target vertex, what
``morphvq correspond`` writes).
"""

from __future__ import annotations

from dataclasses import dataclass

import numpy as np
from scipy.spatial import cKDTree

from .extrinsic import ExtrinsicFit, extrinsic_fit, oriented_pose
from .pointmaps import fmap_to_p2p
from .spectral import SpectralMatcher, SpectralShape
from .symmetry import mirror_vertex_map

__all__ = ["DenseSettings", "DenseCorrespondence", "dense_correspondence"]


@dataclass(frozen=True)
class DenseSettings:
    """The symmetry and extrinsic options of a dense correspondence.

    Attributes
    ----------
    symmetry : {"auto", "off"}
        "auto": look for the target's mirror symmetry (:func:`~.symmetry.find_mirror`).
    extrinsic : {"auto", "on", "off"}
        Pose and deform the reference onto the target; "auto": when the target is symmetric.
    samples : int
        Reference samples steering the non-rigid deformation.
    widths : tuple of float
        Deformation scales, coarse to fine, as fractions of the size.
    coverage : float
        Weight of the target's samples pulling the reference (0: one-way closest points).
    steps : int
        Closest-point updates per deformation width.
    """

    symmetry: str = "auto"
    extrinsic: str = "auto"
    samples: int = 1000
    widths: tuple[float, ...] = (0.2, 0.1, 0.05)
    coverage: float = 0.5
    steps: int = 6

    def __post_init__(self) -> None:
        if self.symmetry not in ("auto", "off"):
            raise ValueError(f"symmetry={self.symmetry!r} is not one of 'auto', 'off'")
        if self.extrinsic not in ("auto", "on", "off"):
            raise ValueError(f"extrinsic={self.extrinsic!r} is not one of 'auto', 'on', 'off'")
        object.__setattr__(self, "widths", tuple(float(w) for w in self.widths))

    @classmethod
    def from_config(cls, config) -> DenseSettings:
        """The settings of a :class:`morphvq.config.LandmarkConfig` (the ones landmarking uses)."""
        return cls(
            symmetry=config.symmetry,
            extrinsic=config.extrinsic,
            samples=int(config.extrinsic_samples),
            widths=tuple(config.extrinsic_widths),
            coverage=float(config.extrinsic_coverage),
            steps=int(config.extrinsic_steps),
        )

    def mirror(self, vertices: np.ndarray, seed: int) -> np.ndarray | None:
        """The target's mirror vertex map, or None (not symmetric, or ``symmetry="off"``)."""
        return mirror_vertex_map(vertices, self.symmetry, seed)

    def refines(self, mirror: np.ndarray | None) -> bool:
        """Whether the extrinsic step runs for a target with this mirror map."""
        return self.extrinsic == "on" or (self.extrinsic == "auto" and mirror is not None)

    def params(self) -> dict:
        """JSON-able, for cache keys and indexes."""
        return {
            "symmetry": self.symmetry,
            "extrinsic": self.extrinsic,
            "samples": int(self.samples),
            "widths": list(self.widths),
            "coverage": self.coverage,
            "steps": self.steps,
        }


@dataclass(frozen=True)
class DenseCorrespondence:
    """One reference -> target correspondence (:func:`dense_correspondence`).

    Attributes
    ----------
    fmap : (k_target, k_reference) the refined functional map reference -> target
    source, target : SpectralShape, the reference's and the target's spectral sides
    target_vertices : (n_target, 3) float64
    mirror : (n_target,) int64 or None, the target's mirror map
    mirrored : bool, the intrinsic map swapped sides and was mirrored back
    extrinsic : ExtrinsicFit or None, the posed and deformed reference (None: intrinsic)
    """

    fmap: np.ndarray
    source: SpectralShape
    target: SpectralShape
    target_vertices: np.ndarray
    mirror: np.ndarray | None
    mirrored: bool
    extrinsic: ExtrinsicFit | None

    @property
    def symmetric(self) -> bool:
        """The target has a mirror map (found, and ``symmetry`` not "off")."""
        return self.mirror is not None

    @property
    def refined(self) -> bool:
        """Read off the deformed reference (the extrinsic step ran)."""
        return self.extrinsic is not None

    @property
    def fit(self) -> float:
        """The deformed reference's fit to the target relative to the size; NaN if intrinsic."""
        return float("nan") if self.extrinsic is None else self.extrinsic.fit

    def images(self, rows: np.ndarray) -> np.ndarray:
        """Target vertex (int64) of each reference vertex ``rows``."""
        rows = np.asarray(rows, dtype=np.int64)
        if self.extrinsic is not None:
            return self.extrinsic.images(rows)
        image = SpectralMatcher.images(self.fmap, self.source, self.target, rows)
        return self.mirror[image] if self.mirrored else image

    def p2p_to_reference(self) -> np.ndarray:
        """Reference vertex (int64) of each target vertex.

        Intrinsic: the spectral point map (mirrored: of the target vertex's mirror image).
        Refined: the reference vertex nearest to each target vertex once the reference is
        deformed onto the target, so the two directions come from one deformation.
        """
        if self.extrinsic is not None:
            deformed = self.extrinsic.deformed_source()
            _, nearest = cKDTree(deformed).query(self.target_vertices)
            return np.asarray(nearest, dtype=np.int64)
        p2p = np.asarray(fmap_to_p2p(self.fmap, self.source.evecs, self.target.evecs))
        return p2p[self.mirror] if self.mirrored else p2p


def dense_correspondence(
    fmap: np.ndarray,
    source: SpectralShape,
    source_vertices: np.ndarray,
    target: SpectralShape,
    target_vertices: np.ndarray,
    size: float,
    *,
    mirror: np.ndarray | None = None,
    settings: DenseSettings = DenseSettings(),
    target_tree: cKDTree | None = None,
) -> DenseCorrespondence:
    """The correspondence of ``fmap`` (reference -> target), symmetric-aware.

    Parameters
    ----------
    fmap : (k_target, k_reference) refined functional map reference -> target
        (``SpectralMatcher.fmaps([source], target)[0]``)
    source, target : SpectralShape
    source_vertices, target_vertices : (n, 3) float, one unit for both
    size : float
        The length unit of the deformation widths: the reference's square-root area
        (:func:`morphvq.geometry.mesh_check.specimen_size`).
    mirror : (n_target,) int or None
        The target's mirror map (``settings.mirror(target_vertices, seed)``); None: not
        symmetric, the map is never mirrored.
    settings : DenseSettings
    target_tree : cKDTree of ``target_vertices``, built here when not given
    """
    source_vertices = np.asarray(source_vertices, dtype=np.float64)
    target_vertices = np.asarray(target_vertices, dtype=np.float64)
    mirror = None if mirror is None else np.asarray(mirror, dtype=np.int64)
    if settings.refines(mirror):
        fit = extrinsic_fit(
            fmap,
            source,
            source_vertices,
            target,
            target_vertices,
            cKDTree(target_vertices) if target_tree is None else target_tree,
            float(size),
            mirror=mirror,
            samples=int(settings.samples),
            widths=settings.widths,
            coverage=settings.coverage,
            steps=settings.steps,
        )
        return DenseCorrespondence(fmap, source, target, target_vertices, mirror, fit.mirrored, fit)
    mirrored = False
    if mirror is not None:
        _, mirrored = oriented_pose(fmap, source, source_vertices, target, target_vertices, mirror)
    return DenseCorrespondence(fmap, source, target, target_vertices, mirror, mirrored, None)
