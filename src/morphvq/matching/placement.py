"""Where combined landmark estimates end up: on the target surface, offset from it, or free.

Experts place some landmarks just beyond a thin edge or inside a notch, a consistent
distance off the surface; others sit on it. Each template's landmarks carry their signed
offset from the template surface (``TemplateLandmarks.surface_offset_mm``), and the surface
mode (:data:`SURFACE_MODES`) decides what to do with it.
"""

from __future__ import annotations

from collections.abc import Callable
from dataclasses import dataclass

import numpy as np

from ..registry import Registry
from .combine import combine_estimates
from .surface import MeshSurface

__all__ = ["SURFACE_MODES", "Placement", "SurfaceMode", "place_on_surface", "project_estimates"]


@dataclass(frozen=True)
class Placement:
    """What a surface mode may use to place the combined points."""

    surface: MeshSurface
    offsets: np.ndarray  # (U, L) signed surface offsets of the used templates' landmarks
    free: np.ndarray  # (T, L, 3) template estimates before projection
    combine: str
    weights: np.ndarray  # (T,)
    loose_offset_std: float  # mesh units


@dataclass(frozen=True)
class SurfaceMode:
    """``place(points, spread, placement) -> (points, spread)``; whether estimates are
    projected onto the surface before they are combined."""

    place: Callable[[np.ndarray, np.ndarray, Placement], tuple[np.ndarray, np.ndarray]]
    projects_estimates: bool = True


SURFACE_MODES = Registry("surface mode")


def _offset(points, spread, placement: Placement):
    points, where, _ = placement.surface.project(points)
    normals = placement.surface.face_normals(where.face)
    return points + np.median(placement.offsets, axis=0)[:, None] * normals, spread


def _auto(points, spread, placement: Placement):
    points, spread = _offset(points, spread, placement)
    # Landmarks whose offset from the surface varies between templates are not "on the
    # surface plus a fixed offset": keep the local fits' own placement.
    loose = placement.offsets.std(axis=0) > placement.loose_offset_std
    if loose.any():
        free_points, free_spread = combine_estimates(
            placement.free, placement.combine, placement.weights
        )
        points[loose] = free_points[loose]
        spread[loose] = free_spread[loose]
    return points, spread


SURFACE_MODES.register(
    "auto", "offset, except landmarks whose template offsets vary (left free)", SurfaceMode(_auto)
)
SURFACE_MODES.register(
    "offset",
    "projected, then moved along the normal by the templates' median offset",
    SurfaceMode(_offset),
)
SURFACE_MODES.register(
    "project",
    "projected onto the target surface",
    SurfaceMode(lambda points, spread, placement: (placement.surface.project(points)[0], spread)),
)
SURFACE_MODES.register(
    "free",
    "wherever the local fits put them (offsets and noise of the fits included)",
    SurfaceMode(lambda points, spread, placement: (points, spread), projects_estimates=False),
)


def project_estimates(
    estimates: np.ndarray, used: np.ndarray, surface: MeshSurface, mode: str, transfer: str
) -> np.ndarray:
    """Template estimates ``(T, L, 3)`` projected onto the surface (unless the mode keeps
    them free, or the transfer already put them on vertices)."""
    if transfer == "vertex" or not SURFACE_MODES[mode].projects_estimates:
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
    mode : a name in :data:`SURFACE_MODES`
    combine : a name in ``combine.COMBINERS``
    weights : (T,) float, template weights
    loose_offset_std : float
        "auto": landmarks whose offsets vary more than this (standard deviation, mesh
        units) are left free.

    Returns
    -------
    points : (L, 3) float64
    spread : (L,) float64, median distance of the estimates to the point
    """
    strategy = SURFACE_MODES[mode]
    points, spread = combine_estimates(estimates, combine, weights)
    placement = Placement(surface, offsets, free, combine, weights, loose_offset_std)
    return strategy.place(points, spread, placement)
