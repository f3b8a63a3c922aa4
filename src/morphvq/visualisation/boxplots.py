"""Per-landmark error distributions of one to three methods side by side (paper figures 4-7)."""

from __future__ import annotations

import os
from collections.abc import Mapping
from pathlib import Path

import numpy as np

from ..evaluation.metrics import EvaluationResult, MethodComparison, compare_methods, display_label
from ._figure import _new_figure, _save_png

__all__ = ["landmark_boxplot_figure", "method_colors"]

# Paper figures 4-7: our model orange, MALPACA green; further methods blue and purple.
_OURS_PALETTE = ("#f28e2b", "#4e79a7", "#b07aa1")
_REFERENCE_COLOR = "#59a14f"
_REFERENCE_NAMES = ("malpaca",)


def method_colors(names: list[str]) -> dict[str, str]:
    """Colour per method name: MALPACA-like reference methods green, the others distinct."""
    colors, k = {}, 0
    for name in names:
        if any(ref in name.lower() for ref in _REFERENCE_NAMES):
            colors[name] = _REFERENCE_COLOR
        else:
            colors[name] = _OURS_PALETTE[k % len(_OURS_PALETTE)]
            k += 1
    return colors


def landmark_boxplot_figure(
    path: str | os.PathLike,
    results: Mapping[str, EvaluationResult] | MethodComparison,
    *,
    title: str | None = None,
    common_only: bool = True,
    colors: Mapping[str, str] | None = None,
    figsize: tuple[float, float] = (13.0, 5.5),
    dpi: float = 120,
) -> Path:
    """Boxplots of per-specimen RMSE for each landmark, methods side by side.

    Parameters
    ----------
    path : path-like
        Output PNG, written atomically.
    results : mapping of str to EvaluationResult, or MethodComparison
        One to three methods, keyed by display name; all must score the same landmarks.
    title : str, optional
    common_only : bool
        Restrict every method to the specimens all of them scored (a paired comparison), as
        :func:`~morphvq.evaluation.metrics.compare_methods` does. Ignored for a comparison.
    colors : mapping of str to str, optional
        Override :func:`method_colors`.
    figsize, dpi
        Image size in inches and dots per inch (pixels = figsize * dpi).

    Returns
    -------
    Path
        ``path``.

    Raises
    ------
    ValueError
        If there are no methods or more than three, or they score different landmarks.
    """
    from matplotlib.patches import Patch

    if isinstance(results, MethodComparison):
        methods = dict(results.results)
    elif common_only:
        methods = dict(compare_methods(results).results)
    else:
        methods = dict(results)
    if not 1 <= len(methods) <= 3:
        raise ValueError(f"boxplots compare 1 to 3 methods, got {len(methods)}")
    label_sets = {r.landmark_labels for r in methods.values()}
    if len({len(labels) for labels in label_sets}) != 1:
        raise ValueError("methods score different numbers of landmarks")
    labels = next(iter(methods.values())).landmark_labels
    palette = method_colors(list(methods))
    palette.update(colors or {})

    figure = _new_figure(figsize, dpi)
    ax = figure.add_subplot(1, 1, 1)
    n_methods, n_landmarks = len(methods), len(labels)
    width = 0.8 / n_methods
    handles = []
    for k, (name, result) in enumerate(methods.items()):
        offsets = np.arange(n_landmarks) + (k - (n_methods - 1) / 2) * width
        color = palette[name]
        ax.boxplot(
            [result.rmse_mm[:, j] for j in range(n_landmarks)],
            positions=offsets,
            widths=width * 0.85,
            patch_artist=True,
            boxprops=dict(facecolor=color, edgecolor="black", linewidth=0.8),
            medianprops=dict(color="black", linewidth=1.2),
            whiskerprops=dict(color="black", linewidth=0.8),
            capprops=dict(color="black", linewidth=0.8),
            flierprops=dict(
                marker="o", markerfacecolor="none", markeredgecolor=color, markersize=4
            ),
            manage_ticks=False,
        )
        handles.append(
            Patch(
                facecolor=color,
                edgecolor="black",
                label=f"{name} (n={result.n_specimens}, mean {result.mean_mm:.3f} mm)",
            )
        )
    ax.set_xticks(np.arange(n_landmarks))
    ax.set_xticklabels([display_label(label) for label in labels], fontsize=10)
    ax.set_xlim(-0.6, n_landmarks - 0.4)
    ax.set_ylim(bottom=0.0)
    ax.set_ylabel("RMSE (mm)", fontsize=11)
    ax.set_xlabel("landmark", fontsize=11)
    ax.grid(axis="y", alpha=0.3)
    ax.legend(handles=handles, loc="upper right", fontsize=10)
    ax.set_title(title or "Per-landmark RMSE (" + " vs ".join(methods) + ")", fontsize=12)
    figure.tight_layout()
    return _save_png(figure, path)
