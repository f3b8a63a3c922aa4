"""morphvq.visualisation: headless PNG figures of meshes, maps, landmarks and errors."""

from .boxplots import landmark_boxplot_figure, method_colors
from .overlay import landmark_overlay_figure, uncertainty_figure
from .render import (
    MeshView,
    coordinate_colors,
    correspondence_figure,
    render_mesh,
    view_rotation,
)

__all__ = [
    "MeshView",
    "coordinate_colors",
    "correspondence_figure",
    "landmark_boxplot_figure",
    "landmark_overlay_figure",
    "method_colors",
    "render_mesh",
    "uncertainty_figure",
    "view_rotation",
]
