"""Shape-space pictures: PC scatter with names, variance explained, mean shape and PC extremes.

A user checks a landmark run here first: a mislandmarked specimen sits apart in the scatter and
is drawn in red, and the PC extremes show what the main axis of variation means anatomically.
"""

from __future__ import annotations

import os
from collections.abc import Mapping, Sequence
from pathlib import Path

import numpy as np

from ._figure import _new_figure, _save_png

__all__ = ["pc_scatter_figure", "shape_configurations_figure", "variance_explained_figure"]

_NORMAL = "#4e79a7"
_FLAGGED = "#d62728"
_SHAPE_COLORS = ("#222222", "#4e79a7", "#f28e2b", "#59a14f", "#b07aa1")
_MAX_LABELLED = 40  # more landmark labels than this (dense semilandmarks) are not written
# Orthographic views of an (x, y, z) configuration: which two axes each panel shows.
_VIEWS = (("x", "y", 0, 1), ("x", "z", 0, 2), ("y", "z", 1, 2))


def pc_scatter_figure(
    path: str | os.PathLike,
    scores: np.ndarray,
    names: Sequence[str],
    *,
    flagged: np.ndarray | None = None,
    variance_ratio: np.ndarray | None = None,
    components: tuple[int, int] = (0, 1),
    figsize: tuple[float, float] = (7.5, 6.5),
    dpi: float = 120,
) -> Path:
    """PC scores of every specimen, labelled by name, flagged specimens in red.

    Parameters
    ----------
    path : path-like
        Output PNG, written atomically.
    scores : (n_specimens, n_components) float64
        With a single component the second axis is drawn at 0.
    names : sequence of str
    flagged : (n_specimens,) bool, optional
    variance_ratio : (n_components,) float64, optional
        Shown as percentages in the axis labels.
    components : (int, int)
        0-based components on the x and y axes.

    Returns
    -------
    Path

    Raises
    ------
    ValueError
        If ``names`` or ``flagged`` do not match the rows of ``scores``.
    """
    scores = np.asarray(scores, dtype=np.float64)
    if scores.ndim != 2 or len(names) != len(scores):
        raise ValueError(f"{len(names)} names for scores of shape {scores.shape}")
    flagged = np.zeros(len(scores), bool) if flagged is None else np.asarray(flagged, bool)
    if flagged.shape != (len(scores),):
        raise ValueError(f"flagged must be ({len(scores)},) bool, got {flagged.shape}")
    first, second = components
    x = scores[:, first]
    y = scores[:, second] if second < scores.shape[1] else np.zeros(len(scores))
    figure = _new_figure(figsize, dpi)
    axes = figure.add_subplot(1, 1, 1)
    axes.axhline(0, color="#cccccc", linewidth=0.8, zorder=0)
    axes.axvline(0, color="#cccccc", linewidth=0.8, zorder=0)
    colors = np.where(flagged, _FLAGGED, _NORMAL)
    axes.scatter(x, y, c=colors.tolist(), s=36, edgecolors="white", linewidths=0.5, zorder=2)
    for name, xi, yi, bad in zip(names, x, y, flagged, strict=True):
        axes.annotate(
            str(name),
            (xi, yi),
            xytext=(4, 3),
            textcoords="offset points",
            fontsize=7,
            color=_FLAGGED if bad else "#333333",
            fontweight="bold" if bad else "normal",
        )

    def label(index: int) -> str:
        if variance_ratio is None or index >= len(variance_ratio):
            return f"PC{index + 1}"
        return f"PC{index + 1} ({100 * variance_ratio[index]:.1f}%)"

    axes.set_xlabel(label(first))
    axes.set_ylabel(label(second))
    title = "Shape space (Procrustes coordinates)"
    if flagged.any():
        title += f": {int(flagged.sum())} flagged (red)"
    axes.set_title(title)
    figure.tight_layout()
    return _save_png(figure, path)


def variance_explained_figure(
    path: str | os.PathLike,
    variance_ratio: np.ndarray,
    *,
    max_components: int = 15,
    figsize: tuple[float, float] = (7.5, 4.0),
    dpi: float = 120,
) -> Path:
    """Bars of the variance each PC explains, with the cumulative share as a line."""
    ratio = np.asarray(variance_ratio, dtype=np.float64)[:max_components]
    index = np.arange(1, len(ratio) + 1)
    figure = _new_figure(figsize, dpi)
    axes = figure.add_subplot(1, 1, 1)
    axes.bar(index, 100 * ratio, color=_NORMAL)
    axes.plot(index, 100 * np.cumsum(ratio), color="#f28e2b", marker="o", label="cumulative")
    axes.set_xticks(index)
    axes.set_xticklabels([f"PC{i}" for i in index], fontsize=8)
    axes.set_ylabel("% of shape variance")
    axes.set_ylim(0, 105)
    axes.legend(loc="center right", fontsize=8)
    axes.set_title("Variance explained")
    figure.tight_layout()
    return _save_png(figure, path)


def shape_configurations_figure(
    path: str | os.PathLike,
    shapes: Mapping[str, np.ndarray],
    *,
    labels: Sequence[str] | None = None,
    figsize: tuple[float, float] = (13.0, 4.6),
    dpi: float = 120,
) -> Path:
    """Landmark configurations (e.g. mean and PC1 extremes) in three orthographic views.

    The first entry of ``shapes`` is the reference (drawn black, labelled); thin lines join
    each further configuration's landmarks to the reference's, like displacement vectors.

    Parameters
    ----------
    path : path-like
    shapes : mapping of str to (n_landmarks, 3) float64
        One to five configurations in a shared frame, keyed by legend name.
    labels : sequence of str, optional
        Landmark labels written next to the reference's points (up to 40 landmarks).

    Returns
    -------
    Path

    Raises
    ------
    ValueError
        If there are no shapes, more than five, or they differ in landmark count.
    """
    from matplotlib.collections import LineCollection

    arrays = {name: np.asarray(points, dtype=np.float64) for name, points in shapes.items()}
    if not 1 <= len(arrays) <= len(_SHAPE_COLORS):
        raise ValueError(f"draw 1 to {len(_SHAPE_COLORS)} configurations, got {len(arrays)}")
    if len({points.shape for points in arrays.values()}) != 1:
        raise ValueError("configurations differ in landmark count")
    reference = next(iter(arrays.values()))
    figure = _new_figure(figsize, dpi)
    for panel, (x_name, y_name, i, j) in enumerate(_VIEWS, start=1):
        axes = figure.add_subplot(1, len(_VIEWS), panel)
        for k, (name, points) in enumerate(arrays.items()):
            color = _SHAPE_COLORS[k]
            if k:
                segments = np.stack([reference[:, [i, j]], points[:, [i, j]]], axis=1)
                axes.add_collection(LineCollection(segments, colors=color, linewidths=0.8))
            axes.scatter(
                points[:, i],
                points[:, j],
                s=(22 if k == 0 else 14) if len(reference) <= _MAX_LABELLED else 4,
                color=color,
                label=name,
            )
        if labels is not None and len(labels) <= _MAX_LABELLED:
            for text, point in zip(labels, reference, strict=True):
                axes.annotate(
                    str(text),
                    (point[i], point[j]),
                    xytext=(3, 3),
                    textcoords="offset points",
                    fontsize=6,
                )
        axes.set_aspect("equal", adjustable="datalim")
        axes.set_xlabel(x_name)
        axes.set_ylabel(y_name)
        axes.set_title(f"{x_name}-{y_name} view", fontsize=10)
        if panel == 1:
            axes.legend(fontsize=7, loc="best")
    figure.tight_layout()
    return _save_png(figure, path)
