"""Functional maps, point maps, landmark transfer and robust combination (pure numpy)."""

from .combine import (
    COMBINE_METHODS,
    OutlierFlags,
    combine_estimates,
    estimate_outliers,
    flag_outliers,
    suspicious_template_landmarks,
)
from .estimator import LandmarkPrediction, LandmarkTransfer, LeaveOneOutResult
from .fmap_solvers import (
    descriptor_coefficients,
    resolvent_mask,
    solve_regularized_fmap,
    solve_regularized_fmaps,
)
from .pointmaps import (
    fmap_embeddings,
    fmap_to_p2p,
    nearest_neighbors,
    p2p_to_fmap,
    query_p2p,
    query_p2p_12,
)
from .quality import bijectivity_error, orthogonality_error, quality_weights
from .surface import MeshSurface, SurfacePoint, closest_point_on_triangles
from .transfer import TRANSFERS, TemplateLandmarks, transfer_landmarks, weighted_rigid_fit
from .zoomout import SampledBasis, sample_vertices, zoomout, zoomout_sampled, zoomout_schedule

__all__ = [
    "COMBINE_METHODS",
    "LandmarkPrediction",
    "LandmarkTransfer",
    "LeaveOneOutResult",
    "MeshSurface",
    "OutlierFlags",
    "SampledBasis",
    "SurfacePoint",
    "TRANSFERS",
    "TemplateLandmarks",
    "bijectivity_error",
    "closest_point_on_triangles",
    "combine_estimates",
    "descriptor_coefficients",
    "estimate_outliers",
    "flag_outliers",
    "fmap_embeddings",
    "fmap_to_p2p",
    "nearest_neighbors",
    "orthogonality_error",
    "p2p_to_fmap",
    "quality_weights",
    "query_p2p",
    "query_p2p_12",
    "resolvent_mask",
    "sample_vertices",
    "solve_regularized_fmap",
    "solve_regularized_fmaps",
    "suspicious_template_landmarks",
    "transfer_landmarks",
    "weighted_rigid_fit",
    "zoomout",
    "zoomout_sampled",
    "zoomout_schedule",
]
