"""Landmark a target from landmarked templates: one functional map per (template, target) pair.

Per pair: regularised functional map from descriptor coefficients (``n_basis``), ZoomOut on
vertex samples up to ``zoomout_to``, then the point map evaluated only at the template vertices
the landmark transfer needs (landmark neighbourhoods), landmarks transferred and the template
estimates combined robustly with a spread per landmark. Everything per template (coefficients,
samples, landmark neighbourhoods) is computed once in ``fit``.

Speed: BLAS threading on tiny matrices is slow on a shared machine; ``leave_one_out(n_jobs=2)``
runs one single-threaded process per core, which is the fast way to landmark many targets.
"""

from __future__ import annotations

import dataclasses
import logging
import multiprocessing as mp
import os
from collections.abc import Sequence
from concurrent.futures import ProcessPoolExecutor
from concurrent.futures.process import BrokenProcessPool
from dataclasses import dataclass

import numpy as np

from ..errors import NotFittedError
from ..geometry.mesh_check import specimen_size
from ..parallel import worker_initializer
from .combine import (
    _check_method,
    combine_estimates,
    estimate_outliers,
    flag_outliers,
    suspicious_template_landmarks,
)
from .extrinsic import nonrigid_icp, robust_similarity, similarity_icp
from .fmap_solvers import descriptor_coefficients, solve_regularized_fmaps
from .pointmaps import fmap_to_p2p, nearest_neighbors
from .quality import orthogonality_error, quality_weights
from .surface import MeshSurface
from .symmetry import SWITCH_RATIO, choose_orientation, find_mirror
from .transfer import TemplateLandmarks, check_transfer, transfer_landmarks
from .zoomout import SampledBasis, sample_vertices, zoomout_sampled, zoomout_schedule

__all__ = ["LandmarkTransfer", "LandmarkPrediction", "LeaveOneOutResult"]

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
    """What a shape contributes to any pair, as template or as target."""

    coefs: np.ndarray  # (n_basis, d)
    evals: np.ndarray  # (n_basis,)
    evecs: np.ndarray  # (n, zoomout_to) float32
    sqnorm: np.ndarray  # (n,) squared row norms of evecs
    samples: SampledBasis
    vertices_mm: np.ndarray
    surface: MeshSurface
    mirror: np.ndarray | None = None  # (n,) mirror vertex of each vertex; None: not symmetric


class LandmarkTransfer:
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
        local_radius: float = 0.081,
        max_neighbors: int = 32,
        combine: str = "median",
        n_templates: int = 0,
        outlier_z: float = 3.5,
        outlier_min: float = 0.027,
        random_state: int = 0,
        surface: str = "auto",
        free_offset_spread: float = 0.0054,
        patch_radius: float = 0.054,
        symmetry: str = "auto",
        extrinsic: str = "auto",
        preselect: int = 0,
        extrinsic_samples: int = 1000,
        extrinsic_widths: tuple = (0.2, 0.1, 0.05),
        rank_by_fit: bool = True,
        extrinsic_keep: float = 0.5,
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
        self.symmetry = symmetry
        self.extrinsic = extrinsic
        self.preselect = preselect
        self.extrinsic_samples = extrinsic_samples
        self.extrinsic_widths = extrinsic_widths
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
            symmetry=config.symmetry,
            extrinsic=config.extrinsic,
            preselect=config.preselect,
            extrinsic_keep=config.extrinsic_keep,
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
    def _k_final(self) -> int:
        return max(int(self.n_basis), int(self.zoomout_to))

    def _sizes(self) -> list[int]:
        return zoomout_schedule(int(self.n_basis), self._k_final(), int(self.zoomout_step))

    def _side(
        self, operators, vertices_mm, faces, descriptors, seed: int, as_target: bool = False
    ) -> _Side:
        k_final = self._k_final()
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
        mirror = None
        if as_target and self.symmetry == "auto":
            found = find_mirror(vertices_mm, random_state=seed)
            mirror = None if found is None else found.vertex_map
        return _Side(
            mirror=mirror,
            coefs=descriptor_coefficients(evecs, operators.mass, descriptors, int(self.n_basis)),
            evals=np.asarray(operators.evals[: int(self.n_basis)], dtype=np.float64),
            evecs=evecs,
            sqnorm=np.einsum("nk,nk->n", evecs, evecs),
            samples=SampledBasis.build(evecs, samples, self._sizes()),
            vertices_mm=np.asarray(vertices_mm, dtype=np.float64),
            surface=MeshSurface(vertices_mm, faces),
        )

    def fit(
        self,
        template_operators: Sequence,
        template_vertices_mm: Sequence[np.ndarray],
        template_faces: Sequence[np.ndarray],
        template_landmarks: Sequence,
        template_descriptors: Sequence[np.ndarray] | None = None,
    ) -> LandmarkTransfer:
        """Precompute everything per template.

        Parameters
        ----------
        template_operators : sequence of ShapeOperators
        template_vertices_mm : sequence of (n_i, 3) float, each mesh's own frame
        template_faces : sequence of (f_i, 3) int
        template_landmarks : sequence of LandmarkSet (same landmark count), same frame
        template_descriptors : sequence of (n_i, d) float, optional
            Learned per-vertex features; ``None`` uses WKS (the untrained pipeline).

        Returns
        -------
        self

        Raises
        ------
        ValueError
            For mismatched lengths, landmark counts or an invalid option.
        """
        check_transfer(self.transfer)
        _check_method(self.combine)
        if self.surface not in _SURFACES:
            raise ValueError(
                f"surface={self.surface!r} is not one of {', '.join(map(repr, _SURFACES))}"
            )
        n = len(template_operators)
        lengths = {len(template_vertices_mm), len(template_faces), len(template_landmarks), n}
        if template_descriptors is not None:
            lengths.add(len(template_descriptors))
        if len(lengths) != 1 or n < 1:
            raise ValueError(f"need one mesh, landmark set and descriptor per template ({lengths})")
        counts = {len(lm) for lm in template_landmarks}
        if len(counts) != 1:
            raise ValueError(f"templates have different landmark counts: {sorted(counts)}")
        descriptors = template_descriptors or [None] * n
        if self.symmetry not in ("auto", "off"):
            raise ValueError(f"symmetry={self.symmetry!r} is not one of 'auto', 'off'")
        if self.extrinsic not in ("auto", "on", "off"):
            raise ValueError(f"extrinsic={self.extrinsic!r} is not one of 'auto', 'on', 'off'")
        self.size_ = float(
            np.median(
                [
                    specimen_size(v, f)
                    for v, f in zip(template_vertices_mm, template_faces, strict=True)
                ]
            )
        )
        self.sides_ = [
            self._side(ops, v, f, d, int(self.random_state) + i)
            for i, (ops, v, f, d) in enumerate(
                zip(
                    template_operators,
                    template_vertices_mm,
                    template_faces,
                    descriptors,
                    strict=True,
                )
            )
        ]
        self.templates_ = [
            TemplateLandmarks.build(
                v,
                f,
                lm.points,
                self.local_radius * self.size_,
                self.max_neighbors,
                self.random_state,
                patch_radius_mm=self.patch_radius * self.size_,
            )
            for v, f, lm in zip(
                template_vertices_mm, template_faces, template_landmarks, strict=True
            )
        ]
        self.template_names_ = tuple(
            lm.name or f"template_{i}" for i, lm in enumerate(template_landmarks)
        )
        self.labels_ = tuple(template_landmarks[0].labels)
        self.n_landmarks_ = counts.pop()
        return self

    def _extrinsic_images(
        self, index: int, target: _Side, fmap: np.ndarray, sqnorm
    ) -> tuple[np.ndarray, bool, float]:
        """Target vertices of the template's query vertices after posing and deforming it.

        Also returns the deformed template's fit: mean distance of its samples to the target
        surface relative to the size, a measure of how well this template explains the target.
        """
        side, template = self.sides_[index], self.templates_[index]
        k2, k1 = fmap.shape
        samples = side.samples.samples
        images = nearest_neighbors(side.evecs[samples, :k1] @ fmap.T, target.evecs[:, :k2], sqnorm)
        source = side.vertices_mm[samples]
        pose, residual = robust_similarity(source, target.vertices_mm[images])
        mirrored = False
        if target.mirror is not None:
            flipped, flipped_residual = robust_similarity(
                source, target.vertices_mm[target.mirror[images]]
            )
            if flipped_residual < SWITCH_RATIO * residual:
                pose, mirrored = flipped, True
        tree = target.surface.tree
        pose = similarity_icp(source, tree, target.vertices_mm, pose)
        # The pose uses every sample; the smooth deformation, whose cost is cubic in the
        # number of centres, a subset of them.
        warp = nonrigid_icp(
            source[: int(self.extrinsic_samples)],
            tree,
            target.vertices_mm,
            pose,
            size=self.size_,
            widths=tuple(self.extrinsic_widths),
        )
        fit = float(np.mean(tree.query(warp.apply(source))[0])) / self.size_
        _, image = tree.query(warp.apply(side.vertices_mm[template.query_vertices]))
        return np.asarray(image, dtype=np.int64), mirrored, fit

    def _spectral_ranking(self, target: _Side, templates: np.ndarray) -> np.ndarray:
        """Order of ``templates`` by distance of log-spectra to the target's (cheap, O(k))."""

        def log_spectrum(evals: np.ndarray) -> np.ndarray:
            return np.log(np.maximum(evals[1:], 1e-12))

        reference = log_spectrum(target.evals)
        distance = [
            np.mean(np.abs(log_spectrum(self.sides_[i].evals) - reference)) for i in templates
        ]
        return np.argsort(distance, kind="stable")

    def _as_target(self, index: int) -> _Side:
        """A template's side with what a target needs too (its mirror map)."""
        side = self.sides_[index]
        if self.symmetry != "auto" or side.mirror is not None:
            return side
        found = find_mirror(side.vertices_mm, random_state=int(self.random_state) + index)
        return side if found is None else dataclasses.replace(side, mirror=found.vertex_map)

    def _check_fitted(self) -> None:
        if not hasattr(self, "sides_"):
            raise NotFittedError("LandmarkTransfer is not fitted yet: call fit(templates...) first")

    # --------------------------------------------------------------- inference
    def _pair_fmaps(self, target: _Side, templates: np.ndarray) -> list[np.ndarray]:
        coefs = np.stack([self.sides_[i].coefs for i in templates])
        evals = np.stack([self.sides_[i].evals for i in templates])
        initial = solve_regularized_fmaps(
            coefs, target.coefs, evals, target.evals, self.fmap_lambda, self.resolvent_gamma
        )
        sizes = self._sizes()
        return [
            zoomout_sampled(fmap, self.sides_[i].samples, target.samples, sizes)
            for i, fmap in zip(templates, initial, strict=True)
        ]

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
        for i, fmap in zip(used, self._pair_fmaps(target, used), strict=True):
            template = self.templates_[i]
            k2, k1 = fmap.shape
            sqnorm = target.sqnorm if k2 == target.evecs.shape[1] else None
            if extrinsic:
                image, mirrored[i], fit = self._extrinsic_images(i, target, fmap, sqnorm)
            else:
                rows = self.sides_[i].evecs[template.query_vertices, :k1] @ fmap.T
                image = nearest_neighbors(rows, target.evecs[:, :k2], sqnorm)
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
                target_tree=target.surface.tree if self.transfer == "local_icp" else None,
            )
            # With the extrinsic refinement, the deformed template's fit ranks templates.
            map_error[i] = fit if extrinsic and self.rank_by_fit else orthogonality_error(fmap)
        free = estimates.copy()  # where the local fits put them, before any projection
        if self.transfer != "vertex" and self.surface != "free":
            flat = estimates[used].reshape(-1, 3)
            estimates[used] = target.surface.project(flat)[0].reshape(len(used), -1, 3)
        keep = int(self.n_templates) if int(self.n_templates) > 0 else used.size
        if extrinsic and self.extrinsic_keep < 1.0:
            keep = min(keep, max(1, int(round(self.extrinsic_keep * used.size))))
        if keep < used.size:
            worst = used[np.argsort(map_error[used])[keep:]]
            estimates[worst] = np.nan
            free[worst] = np.nan
        weights = np.nan_to_num(quality_weights(np.nan_to_num(map_error, nan=np.inf)), nan=0.0)
        points, spread = combine_estimates(estimates, self.combine, weights)
        if self.surface != "free":
            points, where, _ = target.surface.project(points)
            if self.surface in ("offset", "auto"):
                offsets = np.stack([self.templates_[i].surface_offset_mm for i in used])
                normals = target.surface.face_normals(where.face)
                points = points + np.median(offsets, axis=0)[:, None] * normals
            if self.surface == "auto":
                # Landmarks whose offset from the surface varies between templates are not
                # "on the surface plus a fixed offset": keep the local fits' own placement.
                loose = offsets.std(axis=0) > self.free_offset_spread * self.size_
                if loose.any():
                    free_points, free_spread = combine_estimates(free, self.combine, weights)
                    points[loose] = free_points[loose]
                    spread[loose] = free_spread[loose]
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

    def predict(
        self,
        target_operators,
        target_vertices_mm: np.ndarray,
        target_faces: np.ndarray,
        target_descriptors: np.ndarray | None = None,
        exclude=None,
        return_details: bool = False,
    ):
        """Landmarks of one target.

        Parameters
        ----------
        target_operators : ShapeOperators
        target_vertices_mm : (n, 3) float, the target mesh's own frame
        target_faces : (f, 3) int
        target_descriptors : (n, d) float, optional (``None``: WKS, as in ``fit``)
        exclude : int or sequence of int, optional
            Templates to leave out (the target itself, for leave-one-out).
        return_details : bool
            Return the whole :class:`LandmarkPrediction` instead of ``(points_mm, spread_mm)``.

        Raises
        ------
        NotFittedError
            Before ``fit``.
        """
        self._check_fitted()
        side = self._side(
            target_operators,
            target_vertices_mm,
            target_faces,
            target_descriptors,
            int(self.random_state) + 7919,
            as_target=True,
        )
        prediction = self._predict_side(side, exclude)
        return prediction if return_details else (prediction.points_mm, prediction.spread_mm)

    def predict_many(self, targets: Sequence[tuple], n_jobs: int = 1) -> list[LandmarkPrediction]:
        """Detailed predictions for many targets, optionally over worker processes.

        Parameters
        ----------
        targets : sequence of (operators, vertices_mm, faces, descriptors, exclude)
            ``exclude`` is the template index of the target itself (leave-one-out) or None.
        n_jobs : int
            Single-threaded worker processes (BLAS threads thrash on the small products).

        Returns
        -------
        list of LandmarkPrediction, in input order
        """
        self._check_fitted()
        if n_jobs <= 1 or len(targets) < 2:
            return [_predict_target(self, target) for target in targets]
        chunks = [list(c) for c in np.array_split(np.arange(len(targets)), n_jobs) if len(c)]
        saved = {k: os.environ.get(k) for k in _THREAD_VARIABLES}
        os.environ.update({k: "1" for k in _THREAD_VARIABLES})
        try:
            try:
                with ProcessPoolExecutor(
                    len(chunks), mp_context=mp.get_context("spawn"), initializer=worker_initializer
                ) as pool:
                    parts = pool.map(
                        _predict_chunk,
                        [self] * len(chunks),
                        [[targets[i] for i in c] for c in chunks],
                    )
                    return [p for part in parts for p in part]
            except BrokenProcessPool:
                logger.warning(
                    "worker processes could not start (a script calling morphvq needs an "
                    "`if __name__ == '__main__':` guard); landmarking in this process instead"
                )
                return [_predict_target(self, target) for target in targets]
        finally:
            for key, value in saved.items():
                if value is None:
                    os.environ.pop(key, None)
                else:
                    os.environ[key] = value

    def dense_maps(
        self, template_index: int, target_operators, target_descriptors=None
    ) -> tuple[np.ndarray, np.ndarray]:
        """Refined ``fmap_12`` (template -> target) and the dense ``p2p_21`` (target -> template).

        Returns
        -------
        fmap_12 : (k, k) float32
        p2p_21 : (n_target,) int64, a template vertex for every target vertex
        """
        self._check_fitted()
        target = self._side(
            target_operators,
            target_operators.vertices_normalized,
            target_operators.faces,
            target_descriptors,
            int(self.random_state),
        )
        fmap = self._pair_fmaps(target, np.array([template_index]))[0]
        return fmap, fmap_to_p2p(fmap, self.sides_[template_index].evecs, target.evecs)

    def leave_one_out(self, n_jobs: int = 1) -> LeaveOneOutResult:
        """Landmark every template from all the others, flag abnormal spreads and templates.

        ``n_jobs > 1`` splits the targets over that many single-threaded worker processes.
        """
        self._check_fitted()
        n = len(self.sides_)
        if n < 2:
            raise ValueError("leave-one-out needs at least two templates")
        if n_jobs == 1:
            predictions = [self._predict_side(self._as_target(t), t) for t in range(n)]
        else:
            chunks = [c for c in np.array_split(np.arange(n), n_jobs) if len(c)]
            saved = {k: os.environ.get(k) for k in _THREAD_VARIABLES}
            os.environ.update({k: "1" for k in _THREAD_VARIABLES})
            try:
                with ProcessPoolExecutor(
                    len(chunks), mp_context=mp.get_context("spawn"), initializer=worker_initializer
                ) as pool:
                    parts = pool.map(_leave_out_chunk, [self] * len(chunks), chunks)
                    predictions = [p for part in parts for p in part]
            finally:
                for key, value in saved.items():
                    os.environ.pop(key, None) if value is None else os.environ.__setitem__(
                        key, value
                    )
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


_SURFACES = ("auto", "offset", "project", "free")
_THREAD_VARIABLES = ("OPENBLAS_NUM_THREADS", "OMP_NUM_THREADS", "MKL_NUM_THREADS")


def _leave_out_chunk(estimator: LandmarkTransfer, targets: np.ndarray) -> list[LandmarkPrediction]:
    return [estimator._predict_side(estimator._as_target(t), int(t)) for t in targets]


def _predict_target(estimator: LandmarkTransfer, target: tuple) -> LandmarkPrediction:
    operators, vertices_mm, faces, descriptors, exclude = target
    return estimator.predict(
        operators, vertices_mm, faces, descriptors, exclude, return_details=True
    )


def _predict_chunk(estimator: LandmarkTransfer, targets: list) -> list[LandmarkPrediction]:
    return [_predict_target(estimator, target) for target in targets]
