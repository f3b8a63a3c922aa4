"""Landmarks drawn on their mesh: ground truth against estimates, and per-landmark uncertainty.

Estimates sit a tenth of a millimetre from the truth on a specimen a dozen millimetres long, so
whole-shape views cannot separate them; :func:`landmark_overlay_figure` therefore adds one zoomed
inset per landmark (the paper's figure 8 insets), each with its own millimetre scale.
"""

from __future__ import annotations

import os
from collections.abc import Sequence
from pathlib import Path

import numpy as np

from ..evaluation.metrics import display_label
from ._figure import _new_figure, _save_png
from .render import MeshView, render_mesh

__all__ = ["landmark_overlay_figure", "uncertainty_figure"]

# Paper figure 8: ground truth blue, ours green, MALPACA red.
_STYLES = {
    "truth": dict(color="#1f5fd6", marker="o", size=46),
    "ours": dict(color="#2ca02c", marker="^", size=46),
    "other": dict(color="#d62728", marker="s", size=34),
}
_GLYPHS = {"^": "\u25b2", "s": "\u25a0", "o": "\u25cf"}


def _check_points(points: np.ndarray, n: int | None, name: str) -> np.ndarray:
    points = np.asarray(points, dtype=np.float64)
    if points.ndim != 2 or points.shape[1] != 3 or (n is not None and len(points) != n):
        expected = f"({n}, 3)" if n is not None else "(n, 3)"
        raise ValueError(f"{name} must be {expected} landmark coordinates, got {points.shape}")
    return points


def _draw_sets(ax, view: MeshView, sets, labels, visible, *, lines: bool, annotate: bool):
    """Scatter each (name, points, style) set; hidden points hollow and faint."""
    truth_cam = view.project(sets[0][1])
    for _, points, style in sets:
        cam = view.project(points)
        if lines and style is not _STYLES["truth"]:
            for start, end in zip(truth_cam, cam, strict=True):
                ax.plot(
                    [start[0], end[0]], [start[1], end[1]], color=style["color"], lw=0.8, zorder=3
                )
        for mask, alpha, face in ((visible, 1.0, style["color"]), (~visible, 0.35, "none")):
            if np.any(mask):
                ax.scatter(
                    cam[mask, 0],
                    cam[mask, 1],
                    s=style["size"],
                    marker=style["marker"],
                    facecolors=face,
                    edgecolors=style["color"] if face == "none" else "black",
                    linewidths=0.6 if face != "none" else 1.0,
                    alpha=alpha,
                    zorder=4,
                )
    if annotate:
        for k in np.flatnonzero(visible):
            ax.annotate(
                labels[k],
                truth_cam[k, :2],
                xytext=(5, 5),
                textcoords="offset points",
                fontsize=9,
                fontweight="bold",
                zorder=5,
                bbox=dict(boxstyle="round,pad=0.15", fc="white", ec="none", alpha=0.7),
            )


def landmark_overlay_figure(
    path: str | os.PathLike,
    vertices: np.ndarray,
    faces: np.ndarray,
    truth: np.ndarray,
    ours: np.ndarray,
    other: np.ndarray | None = None,
    labels: Sequence[str] | None = None,
    *,
    names: tuple[str, str, str] = ("ground truth", "ours", "other"),
    lines: bool = True,
    zoom_mm: float | None = 0.8,
    title: str | None = None,
    figsize: tuple[float, float] = (15.0, 10.0),
    dpi: float = 110,
) -> Path:
    """Ground truth, our estimates and optionally another method's on one mesh (paper figure 8).

    Two whole-shape views (front and back) are drawn; a landmark hidden by the surface in a view
    is drawn hollow and faint there. With ``zoom_mm`` a grid of insets follows, one per
    landmark, centred on the truth and ``2 * zoom_mm`` wide, titled with each estimate's
    euclidean error.

    Parameters
    ----------
    path : path-like
        Output PNG, written atomically.
    vertices : (n_vertices, 3) float64
    faces : (n_faces, 3) int64
    truth, ours : (n_landmarks, 3) float64
        Same frame as ``vertices``.
    other : (n_landmarks, 3) float64, optional
        A second method's estimates (e.g. MALPACA).
    labels : sequence of str, optional
        Landmark labels; ``1..n`` by default. Numeric labels are shown as ``LM<n>``.
    names : (str, str, str)
        Legend names for truth, ours and other.
    lines : bool
        Draw a segment from each truth point to each estimate.
    zoom_mm : float or None
        Half-width of the per-landmark insets in mesh units; ``None`` omits them.
    title : str, optional
    figsize, dpi
        Image size in inches and dots per inch (pixels = figsize * dpi).

    Returns
    -------
    Path
        ``path``.

    Raises
    ------
    ValueError
        If the landmark arrays do not have matching (n, 3) shapes.
    """
    truth = _check_points(truth, None, "truth")
    n = len(truth)
    ours = _check_points(ours, n, "ours")
    sets = [(names[0], truth, _STYLES["truth"]), (names[1], ours, _STYLES["ours"])]
    if other is not None:
        sets.append((names[2], _check_points(other, n, "other"), _STYLES["other"]))
    labels = [str(k + 1) for k in range(n)] if labels is None else [str(x) for x in labels]
    if len(labels) != n:
        raise ValueError(f"{len(labels)} labels for {n} landmarks")
    shown = [display_label(label) for label in labels]

    figure = _new_figure(figsize, dpi)
    n_inset_cols = 7
    n_inset_rows = int(np.ceil(n / n_inset_cols)) if zoom_mm else 0
    grid = figure.add_gridspec(
        1 + n_inset_rows,
        n_inset_cols,
        height_ratios=[2.4] + [1.0] * n_inset_rows,
        left=0.02,
        right=0.98,
        top=0.92 if title else 0.95,
        bottom=0.03,
        hspace=0.35,
        wspace=0.08,
    )
    half = n_inset_cols // 2
    views, visibility = [], []
    panels = (("front", slice(0, half + 1)), ("back", slice(half + 1, None)))
    for side, span in panels:
        ax = figure.add_subplot(grid[0, span])
        view = render_mesh(ax, vertices, faces, side=side)
        visible = view.visible(truth)
        _draw_sets(ax, view, sets, shown, visible, lines=lines, annotate=True)
        ax.set_title(side, fontsize=11)
        views.append(view)
        visibility.append(visible)
    from matplotlib.lines import Line2D

    handles = [
        Line2D([], [], ls="", marker=s["marker"], color=s["color"], mec="black", ms=8)
        for _, _, s in sets
    ]
    figure.legend(
        handles,
        [name for name, _, _ in sets],
        loc="upper left",
        ncol=len(sets),
        fontsize=11,
        frameon=False,
    )
    if zoom_mm:
        for k in range(n):
            side = 0 if visibility[0][k] or not visibility[1][k] else 1
            view = views[side]
            x, y, _ = view.project(truth[k : k + 1])[0]
            ax = figure.add_subplot(grid[1 + k // n_inset_cols, k % n_inset_cols])
            window = (x - zoom_mm, x + zoom_mm, y - zoom_mm, y + zoom_mm)
            inset_view = render_mesh(
                ax, vertices, faces, rotation=view.rotation, center=view.center, window=window
            )
            mask = np.zeros(n, dtype=bool)
            mask[k] = True
            one = [(name, pts[mask], style) for name, pts, style in sets]
            _draw_sets(
                ax, inset_view, one, [shown[k]], np.ones(1, bool), lines=lines, annotate=False
            )
            errors = " ".join(
                f"{_GLYPHS[style['marker']]}{np.linalg.norm(pts[k] - truth[k]):.2f}"
                for _, pts, style in sets[1:]
            )
            ax.set_title(
                f"{shown[k]} ({'front' if side == 0 else 'back'}): {errors} mm", fontsize=8
            )
            bar = zoom_mm / 2
            ax.plot(
                [x + zoom_mm * 0.4, x + zoom_mm * 0.4 + bar], [y - zoom_mm * 0.85] * 2, "k-", lw=2
            )
            ax.text(
                x + zoom_mm * 0.4 + bar / 2,
                y - zoom_mm * 0.8,
                f"{bar:g} mm",
                ha="center",
                fontsize=7,
            )
    if title:
        figure.suptitle(title, fontsize=13)
    return _save_png(figure, path)


def uncertainty_figure(
    path: str | os.PathLike,
    vertices: np.ndarray,
    faces: np.ndarray,
    landmarks: np.ndarray,
    spread_mm: np.ndarray,
    labels: Sequence[str] | None = None,
    *,
    flagged: np.ndarray | None = None,
    title: str | None = None,
    figsize: tuple[float, float] = (14.0, 5.5),
    dpi: float = 110,
) -> Path:
    """Landmarks on their mesh, coloured and sized by their uncertainty; flagged ones ringed.

    Parameters
    ----------
    path : path-like
        Output PNG, written atomically.
    vertices : (n_vertices, 3) float64
    faces : (n_faces, 3) int64
    landmarks : (n_landmarks, 3) float64
        Estimated positions, same frame as ``vertices``.
    spread_mm : (n_landmarks,) float64
        Uncertainty of each landmark (e.g. spread of the transferred estimates), mesh units.
    labels : sequence of str, optional
    flagged : (n_landmarks,) bool, optional
        Landmarks to mark with a red ring.
    title : str, optional
    figsize, dpi
        Image size in inches and dots per inch.

    Returns
    -------
    Path
        ``path``.

    Raises
    ------
    ValueError
        If the shapes of ``landmarks``, ``spread_mm``, ``labels`` or ``flagged`` disagree.
    """
    landmarks = _check_points(landmarks, None, "landmarks")
    n = len(landmarks)
    spread = np.asarray(spread_mm, dtype=np.float64)
    if spread.shape != (n,):
        raise ValueError(f"spread_mm must be ({n},), got {spread.shape}")
    flagged = np.zeros(n, dtype=bool) if flagged is None else np.asarray(flagged, dtype=bool)
    if flagged.shape != (n,):
        raise ValueError(f"flagged must be ({n},) bool, got {flagged.shape}")
    labels = [str(k + 1) for k in range(n)] if labels is None else [str(x) for x in labels]
    if len(labels) != n:
        raise ValueError(f"{len(labels)} labels for {n} landmarks")
    shown = [display_label(label) for label in labels]
    finite = spread[np.isfinite(spread)]
    vmax = float(finite.max()) if finite.size and finite.max() > 0 else 1.0
    sizes = 30 + 170 * np.clip(np.nan_to_num(spread, nan=vmax) / vmax, 0, 1)

    figure = _new_figure(figsize, dpi)
    grid = figure.add_gridspec(1, 2, left=0.01, right=0.88, wspace=0.08)
    scatter = None
    for column, side in enumerate(("front", "back")):
        ax = figure.add_subplot(grid[0, column])
        view = render_mesh(ax, vertices, faces, side=side)
        cam = view.project(landmarks)
        visible = view.visible(landmarks)
        scatter = ax.scatter(
            cam[visible, 0],
            cam[visible, 1],
            c=spread[visible],
            s=sizes[visible],
            cmap="plasma",
            vmin=0.0,
            vmax=vmax,
            edgecolors="black",
            linewidths=0.6,
            zorder=4,
        )
        ring = visible & flagged
        ax.scatter(
            cam[ring, 0],
            cam[ring, 1],
            s=sizes[ring] * 2.5,
            facecolors="none",
            edgecolors="red",
            linewidths=2.0,
            zorder=5,
        )
        for k in np.flatnonzero(visible):
            text = f"{shown[k]} {spread[k]:.2f}" + (" !" if flagged[k] else "")
            ax.annotate(
                text,
                cam[k, :2],
                xytext=(6, 6),
                textcoords="offset points",
                fontsize=8,
                color="red" if flagged[k] else "black",
                zorder=6,
                bbox=dict(boxstyle="round,pad=0.15", fc="white", ec="none", alpha=0.7),
            )
        ax.set_title(side, fontsize=11)
    colorbar_ax = figure.add_axes((0.92, 0.15, 0.015, 0.7))
    figure.colorbar(scatter, cax=colorbar_ax, label="uncertainty (mm)")
    if title:
        figure.suptitle(title, fontsize=13)
    return _save_png(figure, path)
