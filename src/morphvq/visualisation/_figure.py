"""Headless figure plumbing shared by the plotting modules (private).

Figures are built on matplotlib's Agg canvas directly instead of through ``pyplot``: no global
backend switch, no figure registry to leak, and rendering works on machines without a display.
"""

from __future__ import annotations

import os
from pathlib import Path

from ..atomic import atomic_path

__all__: list[str] = []


def _new_figure(figsize: tuple[float, float], dpi: float):
    """A matplotlib ``Figure`` attached to an Agg canvas (imports matplotlib lazily)."""
    try:
        from matplotlib.backends.backend_agg import FigureCanvasAgg
        from matplotlib.figure import Figure
    except ImportError as exc:  # pragma: no cover - matplotlib is a core dependency
        raise ImportError("morphvq figures need matplotlib: pip install 'matplotlib>=3.7'") from exc
    figure = Figure(figsize=figsize, dpi=dpi)
    FigureCanvasAgg(figure)
    return figure


def _save_png(figure, path: str | os.PathLike) -> Path:
    """Write ``figure`` as a PNG atomically at its own size and dpi; returns the path."""
    final = Path(path)
    if final.suffix.lower() != ".png":
        raise ValueError(f"{final}: figures are written as PNG; give a path ending in .png")
    with atomic_path(final) as tmp:
        figure.savefig(tmp, format="png", dpi=figure.dpi)
    return final
