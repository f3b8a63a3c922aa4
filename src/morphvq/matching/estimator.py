"""Landmark a target from landmarked templates: one functional map per (template, target) pair.

Per pair (:class:`~.spectral.SpectralMatcher`): regularised functional map from descriptor
coefficients, ZoomOut on vertex samples, then the point map evaluated only at the template
vertices the landmark transfer needs (landmark neighbourhoods). On symmetric bones the map's
orientation is checked and the template posed and deformed onto the target
(:mod:`.extrinsic`). The template estimates are then combined robustly with a spread per
landmark and placed on the surface (:mod:`.placement`). Everything per template is computed
once in ``fit``.

Parallel execution lives in the workflow layer (:mod:`morphvq.executor`): an estimator is
a pure function of its parameters, the templates and one target.

Why one module of about 510 lines: one estimator: its parameters, fit, predict and the extrinsic step; the spectral matcher, placement, transfer and combination live in their own modules.
"""

from __future__ import annotations

import dataclasses
import logging
from collections.abc import Sequence
from dataclasses import dataclass

import numpy as np

from ..errors import NotFittedError
from ..geometry.mesh_check import specimen_size
from .base import ParamsMixin
from .combine import (
    _check_method,
    estimate_outliers,
    flag_outliers,
    suspicious_template_landmarks,
)
from .extrinsic import coverage_samples, extrinsic_fit
from .placement import SURFACE_MODES, place_on_surface, project_estimates
from .quality import orthogonality_error, quality_weights
from .specimen import Specimen
from .spectral import SpectralMatcher, SpectralShape
from .surface import MeshSurface
from .symmetry import choose_orientation, mirror_vertex_map
from .transfer import FineSurface, TemplateLandmarks, check_transfer, transfer_landmarks

__all__ = ["LandmarkTransfer", "LandmarkPrediction", "LeaveOneOutResult", "Specimen"]

logger = logging.getLogger(__name__)


@dataclass(frozen=True)
class LandmarkPrediction:
    """Landmarks of one target with their uncertainty and the per-template evidence.

    Attributes
    ----------
    points_mm : (L, 3) float64, on the target surface, target frame
    spread_mm : (L,) float64, median distance of the template estimates to ``points_mm``
    estimates : (T, L, 3) float64, one row per template used (NaN for excluded templates)
    template_names : tuple of str, the T templates
    map_error : (T,) float64, orthogonality error of each final map (NaN if excluded)
    template_flags : (T, L) bool, estimates far from the consensus
    mirrored : (T,) bool, maps whose left and right were swapped back (see ``symmetry``)
    """

    points_mm: np.ndarray
    spread_mm: np.ndarray
    estimates: np.ndarray
    template_names: tuple[str, ...]
    map_error: np.ndarray
    template_flags: np.ndarray
    mirrored: np.ndarray | None = None


@dataclass(frozen=True)
class LeaveOneOutResult:
    """Every template landmarked from all the others.

    Attributes
    ----------
    points_mm : (S, L, 3) float64
    spread_mm : (S, L) float64
    estimates : (S, S, L, 3) float64, [target, template]; NaN on the diagonal
    template_flags : (S, S, L) bool, [target, template, landmark]
    landmark_flags : (S, L) bool, abnormal spread of that landmark on that specimen
    specimen_flags : (S,) bool, abnormal spreads overall
    suspicious : (S, L) bool, template landmarks that are outliers for most targets
    map_error : (S, S) float64, [target, template] orthogonality error; NaN on the diagonal
    names : tuple of str
    """

    points_mm: np.ndarray
    spread_mm: np.ndarray
    estimates: np.ndarray
    template_flags: np.ndarray
    landmark_flags: np.ndarray
    specimen_flags: np.ndarray
    suspicious: np.ndarray
    map_error: np.ndarray
    names: tuple[str, ...]


@dataclass(frozen=True)
class _Side:
    """A shape as the estimator uses it: its spectral side plus its surface geometry."""

    spectral: SpectralShape
    vertices_mm: np.ndarray
    surface: MeshSurface
    mirror: np.ndarray | None = None  # (n,) mirror vertex of each vertex; None: not symmetric
    pulling: np.ndarray | None = None  # target points that pull templates back (extrinsic step)
    fine: FineSurface | None = None  # full resolution, for the last local ICP (targets)


class LandmarkTransfer(ParamsMixin):
    """Place landmarks on targets from landmarked templates through functional maps.

    Parameters
    ----------
    n_basis : int
        Eigenfunctions of the initial regularised map.
    fmap_lambda, resolvent_gamma : float
        Regulariser weight and resolvent exponent.
    zoomout_to : int
        Final basis size of ZoomOut (``<= n_basis`` disables it).
    zoomout_step : int
    zoomout_samples : int
        Vertices sampled on each shape for ZoomOut (0: all).
    transfer : {"vertex", "barycentric", "local_rigid", "local_icp"}
    local_radius, patch_radius : float
        Neighbourhood of the local rigid fit and patch of the local ICP, as fractions of the
        specimen size (the templates' median square root of surface area, ``size_``), so
        that the same specimens in metres, millimetres or micrometres give the same result.
    max_neighbors : int
        Neighbourhood vertices per landmark used by the local rigid fit.
    combine : {"median", "geometric_median", "trimmed_mean", "weighted_median"}
    n_templates : int
        0 uses every template; otherwise the ones with the least distorted maps.
    outlier_z : float
    outlier_min : float
        Template estimates closer than this (fraction of the size) are never flagged.
    random_state : int
    surface : {"auto", "offset", "project", "free"}
        Where estimates end up. "project": on the target surface; "free": wherever the local
        fits put them (carrying each template landmark's offset from its surface, and the fits'
        noise); "offset": projected, then moved along the target normal by the templates'
        median signed offset, so landmarks that experts place just beyond a thin edge or in a
        notch keep that offset while the others stay on the surface; "auto": "offset", except
        for landmarks whose template offsets vary by more than ``free_offset_spread``
        (standard deviation), which are left "free".
    free_offset_spread : float
        Fraction of the specimen size.
    symmetry : {"auto", "off"}
        "auto": on targets with a mirror symmetry, maps that swap left and right are detected
        and mirrored back (:mod:`.symmetry`).
    extrinsic : {"auto", "on", "off"}
        Pose and deform the template onto the target with the map's correspondences, then
        read the landmark neighbourhoods' images off the deformed template
        (:mod:`.extrinsic`). "auto": on bilaterally symmetric bones (where intrinsic maps
        fail most), off otherwise. Templates are then ranked by how well the deformed
        template fits the target, and the best ``extrinsic_keep`` fraction is combined.
        ``extrinsic_samples``, ``extrinsic_widths``, ``extrinsic_coverage`` (how strongly
        the target's samples pull the template, 0: one-way) and ``extrinsic_steps`` are
        :func:`.extrinsic_fit`'s.
    preselect : int
        0 maps every template; otherwise only the ``preselect`` templates whose spectra
        (unit-area Laplacian eigenvalues) are closest to the target's, so the cost per target
        is bounded whatever the number of templates.
    """

    def __init__(
        self,
        n_basis: int = 35,
        fmap_lambda: float = 100.0,
        resolvent_gamma: float = 0.5,
        zoomout_to: int = 100,
        zoomout_step: int = 5,
        zoomout_samples: int = 1000,
        transfer: str = "local_icp",
        local_radius: float = 0.0814,
        max_neighbors: int = 32,
        combine: str = "median",
        n_templates: int = 0,
        outlier_z: float = 3.5,
        outlier_min: float = 0.0271,
        random_state: int = 0,
        surface: str = "auto",
        free_offset_spread: float = 0.00543,
        patch_radius: float = 0.0543,
        fine_patch_radius: float = 0.0272,
        fine_icp_iterations: int = 20,
        symmetry: str = "auto",
        extrinsic: str = "auto",
        preselect: int = 0,
        extrinsic_samples: int = 1000,
        extrinsic_widths: tuple = (0.2, 0.1, 0.05),
        extrinsic_coverage: float = 0.5,
        extrinsic_steps: int = 6,
        rank_by_fit: bool = True,
        extrinsic_keep: float = 0.3,
    ) -> None:
        self.n_basis = n_basis
        self.fmap_lambda = fmap_lambda
        self.resolvent_gamma = resolvent_gamma
        self.zoomout_to = zoomout_to
        self.zoomout_step = zoomout_step
        self.zoomout_samples = zoomout_samples
        self.transfer = transfer
        self.local_radius = local_radius
        self.patch_radius = patch_radius
        self.fine_patch_radius = fine_patch_radius
        self.fine_icp_iterations = fine_icp_iterations
        self.symmetry = symmetry
        self.extrinsic = extrinsic
        self.preselect = preselect
        self.extrinsic_samples = extrinsic_samples
        self.extrinsic_widths = extrinsic_widths
        self.extrinsic_coverage = extrinsic_coverage
        self.extrinsic_steps = extrinsic_steps
        self.rank_by_fit = rank_by_fit
        self.extrinsic_keep = extrinsic_keep
        self.max_neighbors = max_neighbors
        self.combine = combine
        self.n_templates = n_templates
        self.outlier_z = outlier_z
        self.outlier_min = outlier_min
        self.random_state = random_state
        self.surface = surface
        self.free_offset_spread = free_offset_spread

    @classmethod
    def from_config(cls, config) -> LandmarkTransfer:
        """Build from a :class:`morphvq.config.LandmarkConfig`."""
        return cls(
            n_basis=config.n_fmap_basis,
            fmap_lambda=config.fmap_lambda,
            resolvent_gamma=config.resolvent_gamma,
            zoomout_to=config.zoomout_to,
            zoomout_step=config.zoomout_step,
            zoomout_samples=config.zoomout_samples,
            transfer=config.transfer,
            local_radius=config.local_radius,
            patch_radius=config.patch_radius,
            fine_patch_radius=config.fine_patch_radius,
            fine_icp_iterations=config.fine_icp_iterations,
            symmetry=config.symmetry,
            extrinsic=config.extrinsic,
            preselect=config.preselect,
            extrinsic_keep=config.extrinsic_keep,
            extrinsic_samples=config.extrinsic_samples,
            extrinsic_widths=tuple(config.extrinsic_widths),
            extrinsic_coverage=config.extrinsic_coverage,
            extrinsic_steps=config.extrinsic_steps,
            rank_by_fit=config.rank_by_fit,
            max_neighbors=config.max_neighbors,
            combine=config.combine,
            n_templates=config.n_templates,
            outlier_z=config.outlier_z,
            outlier_min=config.outlier_min,
            random_state=config.random_state,
            surface=config.surface,
            free_offset_spread=config.free_offset_spread,
        )

    # ------------------------------------------------------------------ fitting
    def matcher(self) -> SpectralMatcher:
        """The spectral matcher these parameters describe."""
        return SpectralMatcher(
            n_basis=self.n_basis,
            fmap_lambda=self.fmap_lambda,
            resolvent_gamma=self.resolvent_gamma,
            zoomout_to=self.zoomout_to,
            zoomout_step=self.zoomout_step,
            zoomout_samples=self.zoomout_samples,
        )

    def _side(self, specimen: Specimen, seed: int, as_target: bool = False) -> _Side:
        mirror = mirror_vertex_map(specimen.vertices, self.symmetry, seed) if as_target else None
        vertices = np.asarray(specimen.vertices, dtype=np.float64)
        return _Side(
            spectral=self.matcher_.shape(specimen.operators, specimen.descriptors, seed),
            vertices_mm=vertices,
            surface=MeshSurface(specimen.vertices, specimen.faces),
            mirror=mirror,
            pulling=self._pulling(vertices) if as_target else None,
            fine=self._fine_surface(specimen) if as_target else None,
        )

    def _fine(self, specimen: Specimen) -> np.ndarray | None:
        """The specimen's full-resolution vertices when the last local ICP uses them."""
        if specimen.fine_vertices is None or int(self.fine_icp_iterations) <= 0:
            return None
        return np.asarray(specimen.fine_vertices, dtype=np.float64)

    def _fine_surface(self, specimen: Specimen) -> FineSurface | None:
        vertices = self._fine(specimen)
        if vertices is None or specimen.fine_faces is None:
            return None
        return FineSurface.from_mesh(vertices, specimen.fine_faces)

    def _pulling(self, vertices: np.ndarray) -> np.ndarray | None:
        """The target's points that pull every template back, drawn once per target."""
        return coverage_samples(vertices) if float(self.extrinsic_coverage) > 0 else None

    def _check_params(self) -> None:
        check_transfer(self.transfer)
        _check_method(self.combine)
        SURFACE_MODES.check(self.surface)
        if self.symmetry not in ("auto", "off"):
            raise ValueError(f"symmetry={self.symmetry!r} is not one of 'auto', 'off'")
        if self.extrinsic not in ("auto", "on", "off"):
            raise ValueError(f"extrinsic={self.extrinsic!r} is not one of 'auto', 'on', 'off'")

    def fit(self, templates: Sequence[Specimen]) -> LandmarkTransfer:
        """Precompute everything per template.

        Parameters
        ----------
        templates : sequence of Specimen
            Each with ``landmarks`` (same count for all) in its mesh's frame, and optional
            learned ``descriptors`` (None: WKS, the untrained pipeline).

        Returns
        -------
        self

        Raises
        ------
        ValueError
            No template, a template without landmarks, differing landmark counts, or an
            invalid option.
        """
        self._check_params()
        templates = list(templates)
        if not templates:
            raise ValueError("need at least one template")
        missing = [t.name for t in templates if t.landmarks is None]
        if missing:
            raise ValueError(f"templates without landmarks: {', '.join(missing)}")
        counts = {len(t.landmarks) for t in templates}
        if len(counts) != 1:
            raise ValueError(f"templates have different landmark counts: {sorted(counts)}")
        self.matcher_ = self.matcher()
        self.size_ = float(np.median([specimen_size(t.vertices, t.faces) for t in templates]))
        self.sides_ = [
            self._side(template, int(self.random_state) + i) for i, template in enumerate(templates)
        ]
        self.templates_ = [
            TemplateLandmarks.build(
                template.vertices,
                template.faces,
                template.landmarks.points,
                self.local_radius * self.size_,
                self.max_neighbors,
                self.random_state,
                patch_radius_mm=self.patch_radius * self.size_,
                fine_vertices_mm=self._fine(template),
                fine_patch_radius_mm=self.fine_patch_radius * self.size_,
            )
            for template in templates
        ]
        self.template_names_ = tuple(
            t.name or t.landmarks.name or f"template_{i}" for i, t in enumerate(templates)
        )
        self.labels_ = tuple(templates[0].landmarks.labels)
        self.n_landmarks_ = counts.pop()
        return self

    def _extrinsic_images(
        self, index: int, target: _Side, fmap: np.ndarray
    ) -> tuple[np.ndarray, bool, float]:
        """Target vertices of the template's query vertices after posing and deforming it.

        Also returns whether the pose is mirrored and the deformed template's fit (mean
        distance of its samples to the target surface relative to the size, a measure of how
        well this template explains the target).
        """
        side, template = self.sides_[index], self.templates_[index]
        result = extrinsic_fit(
            fmap,
            side.spectral,
            side.vertices_mm,
            target.spectral,
            target.vertices_mm,
            target.surface.tree,
            self.size_,
            mirror=target.mirror,
            samples=int(self.extrinsic_samples),
            widths=tuple(self.extrinsic_widths),
            coverage=float(self.extrinsic_coverage),
            steps=int(self.extrinsic_steps),
            target_samples=target.pulling,
        )
        image = result.images(template.query_vertices)
        return image, result.mirrored, result.fit

    def _spectral_ranking(self, target: _Side, templates: np.ndarray) -> np.ndarray:
        """Order of ``templates`` by distance of log-spectra to the target's (cheap, O(k))."""

        def log_spectrum(evals: np.ndarray) -> np.ndarray:
            return np.log(np.maximum(evals[1:], 1e-12))

        reference = log_spectrum(target.spectral.evals)
        distance = [
            np.mean(np.abs(log_spectrum(self.sides_[i].spectral.evals) - reference))
            for i in templates
        ]
        return np.argsort(distance, kind="stable")

    def _as_target(self, index: int) -> _Side:
        """A template's side with what a target needs too (its mirror map)."""
        side = self.sides_[index]
        if side.pulling is None:
            side = dataclasses.replace(side, pulling=self._pulling(side.vertices_mm))
        if self.symmetry != "auto" or side.mirror is not None:
            return side
        mirror = mirror_vertex_map(side.vertices_mm, self.symmetry, int(self.random_state) + index)
        return side if mirror is None else dataclasses.replace(side, mirror=mirror)

    def _check_fitted(self) -> None:
        if not hasattr(self, "sides_"):
            raise NotFittedError("LandmarkTransfer is not fitted yet: call fit(templates) first")

    # --------------------------------------------------------------- inference
    def _predict_side(self, target: _Side, exclude) -> LandmarkPrediction:
        n_all = len(self.sides_)
        excluded = set() if exclude is None else {int(e) for e in np.atleast_1d(exclude)}
        used = np.array([i for i in range(n_all) if i not in excluded], dtype=np.int64)
        if used.size == 0:
            raise ValueError("every template is excluded")
        if 0 < int(self.preselect) < used.size:
            used = used[self._spectral_ranking(target, used)[: int(self.preselect)]]
        estimates = np.full((n_all, self.n_landmarks_, 3), np.nan)
        map_error = np.full(n_all, np.nan)
        mirrored = np.zeros(n_all, dtype=bool)
        extrinsic = self.extrinsic == "on" or (
            self.extrinsic == "auto" and target.mirror is not None
        )
        fmaps = self.matcher_.fmaps([self.sides_[i].spectral for i in used], target.spectral)
        for i, fmap in zip(used, fmaps, strict=True):
            template = self.templates_[i]
            if extrinsic:
                image, mirrored[i], fit = self._extrinsic_images(i, target, fmap)
            else:
                image = self.matcher_.images(
                    fmap, self.sides_[i].spectral, target.spectral, template.query_vertices
                )
            if target.mirror is not None and not extrinsic:
                at_landmarks = image[template.local_index(template.nearest_vertex)]
                if choose_orientation(
                    template.landmarks_mm,
                    target.vertices_mm[at_landmarks],
                    target.vertices_mm[target.mirror[at_landmarks]],
                ):
                    image = target.mirror[image]
                    mirrored[i] = True
            estimates[i] = transfer_landmarks(
                template,
                target.vertices_mm[image],
                self.transfer,
                target_tree=target.surface.tree,
                fine=target.fine,
                fine_iterations=int(self.fine_icp_iterations),
            )
            # With the extrinsic refinement, the deformed template's fit ranks templates.
            map_error[i] = fit if extrinsic and self.rank_by_fit else orthogonality_error(fmap)
        free = estimates.copy()  # where the local fits put them, before any projection
        estimates = project_estimates(estimates, used, target.surface, self.surface, self.transfer)
        keep = int(self.n_templates) if int(self.n_templates) > 0 else used.size
        if extrinsic and self.extrinsic_keep < 1.0:
            keep = min(keep, max(1, int(round(self.extrinsic_keep * used.size))))
        if keep < used.size:
            worst = used[np.argsort(map_error[used])[keep:]]
            estimates[worst] = np.nan
            free[worst] = np.nan
        weights = np.nan_to_num(quality_weights(np.nan_to_num(map_error, nan=np.inf)), nan=0.0)
        offsets = np.stack([self.templates_[i].surface_offset_mm for i in used])
        points, spread = place_on_surface(
            estimates,
            free,
            offsets,
            target.surface,
            self.surface,
            self.combine,
            weights,
            loose_offset_std=self.free_offset_spread * self.size_,
        )
        flags, _ = estimate_outliers(
            estimates, points, self.outlier_z, self.outlier_min * self.size_
        )
        return LandmarkPrediction(
            points_mm=points,
            spread_mm=spread,
            estimates=estimates,
            template_names=self.template_names_,
            map_error=map_error,
            template_flags=flags,
            mirrored=mirrored,
        )

    def predict(self, target: Specimen, exclude=None) -> LandmarkPrediction:
        """Landmarks of one target, with their uncertainty and the per-template evidence.

        Parameters
        ----------
        target : Specimen
            Its descriptors must be of the kind the templates were fitted with.
        exclude : int or sequence of int, optional
            Templates to leave out (the target itself, for leave-one-out).

        Raises
        ------
        NotFittedError
            Before ``fit``.
        """
        self._check_fitted()
        side = self._side(target, int(self.random_state) + 7919, as_target=True)
        return self._predict_side(side, exclude)

    def leave_one_out(self) -> LeaveOneOutResult:
        """Landmark every template from all the others, flag abnormal spreads and templates.

        Serial: for many templates, run :meth:`predict` per target on an executor
        (``morphvq.workflow.landmark`` does). The fitted templates keep no full-resolution
        surface (it would travel with the estimator to every worker), so this stops at the
        prepared resolution; :meth:`predict` with the template as target does not.
        """
        self._check_fitted()
        n = len(self.sides_)
        if n < 2:
            raise ValueError("leave-one-out needs at least two templates")
        predictions = [self._predict_side(self._as_target(t), t) for t in range(n)]
        spread = np.stack([p.spread_mm for p in predictions])
        template_flags = np.stack([p.template_flags for p in predictions])
        outliers = flag_outliers(spread, self.outlier_z)
        return LeaveOneOutResult(
            points_mm=np.stack([p.points_mm for p in predictions]),
            spread_mm=spread,
            estimates=np.stack([p.estimates for p in predictions]),
            template_flags=template_flags,
            landmark_flags=outliers.landmark,
            specimen_flags=outliers.specimen,
            suspicious=suspicious_template_landmarks(template_flags),
            map_error=np.stack([p.map_error for p in predictions]),
            names=self.template_names_,
        )
