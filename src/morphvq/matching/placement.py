"""Where combined landmark estimates end up: on the target surface, offset from it, or free.

Experts place some landmarks just beyond a thin edge or inside a notch, a consistent
distance off the surface; others sit on it. Each template's landmarks carry their signed
offset from the template surface (``TemplateLandmarks.surface_offset_mm``), and the mode
decides what to do with it (see :data:`SURFACE_MODES`).
"""

from __future__ import annotations

import numpy as np

from .combine import combine_estimates
from .surface import MeshSurface

__all__ = ["SURFACE_MODES", "place_on_surface", "project_estimates"]

SURFACE_MODES: dict[str, str] = {
    "auto": "offset, except landmarks whose template offsets vary (those stay free)",
    "offset": "projected, then moved along the normal by the templates' median offset",
    "project": "projected onto the target surface",
    "free": "wherever the local fits put them (offset and noise of the fits included)",
}


def project_estimates(
    estimates: np.ndarray, used: np.ndarray, surface: MeshSurface, mode: str, transfer: str
) -> np.ndarray:
    """Template estimates ``(T, L, 3)`` projected onto the surface (except free/vertex ones)."""
    if transfer == "vertex" or mode == "free":
        return estimates
    projected = estimates.copy()
    flat = estimates[used].reshape(-1, 3)
    projected[used] = surface.project(flat)[0].reshape(len(used), -1, 3)
    return projected


def place_on_surface(
    estimates: np.ndarray,
    free: np.ndarray,
    offsets: np.ndarray,
    surface: MeshSurface,
    mode: str,
    combine: str,
    weights: np.ndarray,
    loose_offset_std: float,
) -> tuple[np.ndarray, np.ndarray]:
    """Combine template estimates robustly and place the result.

    Parameters
    ----------
    estimates : (T, L, 3) float, projected estimates (NaN rows for unused templates)
    free : (T, L, 3) float, the same before projection
    offsets : (U, L) float, signed surface offset of each used template's landmarks
    surface : MeshSurface of the target
    mode : one of :data:`SURFACE_MODES`
    combine : combination method (``combine.COMBINE_METHODS``)
    weights : (T,) float, template weights
    loose_offset_std : float
        "auto": landmarks whose offsets vary more than this (standard deviation, mesh
        units) are left free.

    Returns
    -------
    points : (L, 3) float64
    spread : (L,) float64, median distance of the estimates to the point
    """
    if mode not in SURFACE_MODES:
        raise ValueError(f"surface={mode!r} is not one of {', '.join(map(repr, SURFACE_MODES))}")
    points, spread = combine_estimates(estimates, combine, weights)
    if mode == "free":
        return points, spread
    points, where, _ = surface.project(points)
    if mode in ("offset", "auto"):
        normals = surface.face_normals(where.face)
        points = points + np.median(offsets, axis=0)[:, None] * normals
    if mode == "auto":
        # Landmarks whose offset from the surface varies between templates are not "on the
        # surface plus a fixed offset": keep the local fits' own placement.
        loose = offsets.std(axis=0) > loose_offset_std
        if loose.any():
            free_points, free_spread = combine_estimates(free, combine, weights)
            points[loose] = free_points[loose]
            spread[loose] = free_spread[loose]
    return points, spread
