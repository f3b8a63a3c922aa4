"""Semilandmarks drawn on their surface, coloured by the per-point spread of the estimates."""

from __future__ import annotations

import os
from pathlib import Path

import numpy as np

from ._figure import _new_figure, _save_png
from .render import render_mesh

__all__ = ["semilandmark_figure"]


def semilandmark_figure(
    path: str | os.PathLike,
    vertices: np.ndarray,
    faces: np.ndarray,
    points: np.ndarray,
    spread_mm: np.ndarray | None = None,
    *,
    vmax: float | None = None,
    title: str | None = None,
    figsize: tuple[float, float] = (12.0, 5.0),
    dpi: float = 100,
) -> Path:
    """Front and back views of the mesh with the points on it, coloured by ``spread_mm``.

    Parameters
    ----------
    path : path-like
        Output PNG, written atomically.
    vertices : (n_vertices, 3) float64
    faces : (n_faces, 3) int64
    points : (n_points, 3) float64
        Same frame as ``vertices``.
    spread_mm : (n_points,) float64, optional
        Per-point spread (mesh units); NaN or omitted draws the points in one colour.
    vmax : float, optional
        Top of the colour scale (shared between pictures); the 95th percentile by default.
    title : str, optional

    Raises
    ------
    ValueError
        ``points`` not (n, 3) or ``spread_mm`` not (n,).
    """
    points = np.asarray(points, dtype=np.float64)
    if points.ndim != 2 or points.shape[1] != 3:
        raise ValueError(f"points must be (n, 3), got {points.shape}")
    n = len(points)
    spread = np.full(n, np.nan) if spread_mm is None else np.asarray(spread_mm, dtype=np.float64)
    if spread.shape != (n,):
        raise ValueError(f"spread_mm must be ({n},), got {spread.shape}")
    coloured = bool(np.isfinite(spread).any())
    if coloured and vmax is None:
        vmax = float(np.percentile(spread[np.isfinite(spread)], 95))
    vmax = vmax if vmax and vmax > 0 else 1.0
    size = float(np.clip(4000.0 / max(n, 1), 4.0, 40.0))

    figure = _new_figure(figsize, dpi)
    grid = figure.add_gridspec(1, 2, left=0.01, right=0.88 if coloured else 0.99, wspace=0.05)
    scatter = None
    for column, side in enumerate(("front", "back")):
        ax = figure.add_subplot(grid[0, column])
        view = render_mesh(ax, vertices, faces, side=side)
        cam = view.project(points)
        visible = view.visible(points)
        if coloured:
            scatter = ax.scatter(
                cam[visible, 0],
                cam[visible, 1],
                c=np.nan_to_num(spread[visible], nan=0.0),
                s=size,
                cmap="viridis",
                vmin=0.0,
                vmax=vmax,
                edgecolors="black",
                linewidths=0.3,
                zorder=4,
            )
        else:
            ax.scatter(
                cam[visible, 0],
                cam[visible, 1],
                s=size,
                color="#1f5fd6",
                edgecolors="black",
                linewidths=0.3,
                zorder=4,
            )
        ax.set_title(f"{side} ({int(visible.sum())} of {n} points visible)", fontsize=10)
    if scatter is not None:
        colorbar_ax = figure.add_axes((0.91, 0.15, 0.015, 0.7))
        figure.colorbar(scatter, cax=colorbar_ax, label="spread of the estimates (mm)")
    if title:
        figure.suptitle(title, fontsize=12)
    return _save_png(figure, path)
