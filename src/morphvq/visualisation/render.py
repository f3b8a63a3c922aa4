"""Headless pictures of triangle meshes: orthographic, Lambert-shaded, depth-sorted polygons.

The mesh is turned into a camera frame taken from the principal axes of its vertices (largest
spread horizontal, second vertical, smallest along the line of sight), so an elongated specimen is
seen broadside whatever its scan pose. Faces are drawn far to near as a 2-D ``PolyCollection``
(painter's algorithm), which keeps the aspect ratio exact and lets landmark markers be tested
against the surface for occlusion.
"""

from __future__ import annotations

import os
from dataclasses import dataclass
from pathlib import Path

import numpy as np

from ..io.mesh_arrays import validate_mesh_arrays
from ._figure import _new_figure, _save_png

__all__ = [
    "MeshView",
    "coordinate_colors",
    "correspondence_figure",
    "render_mesh",
    "view_rotation",
]

_SIDES = ("front", "back")
_BASE_COLOR = (0.86, 0.80, 0.70)
_LIGHT = np.array([0.35, 0.45, 1.0]) / np.linalg.norm([0.35, 0.45, 1.0])


def view_rotation(vertices: np.ndarray, side: str = "front") -> np.ndarray:
    """Camera rotation from the principal axes of ``vertices`` (broadside view).

    Parameters
    ----------
    vertices : (n_vertices, 3) float64
    side : {"front", "back"}
        ``"back"`` turns the shape 180 degrees about the vertical axis to show the other face.

    Returns
    -------
    (3, 3) float64
        Proper rotation whose rows are the screen x, screen y and towards-viewer axes. Axis
        signs are fixed by the skewness of the projections, so the same anatomy faces the same
        way across specimens in different scan poses.
    """
    if side not in _SIDES:
        raise ValueError(f"side must be one of {_SIDES}, got {side!r}")
    vertices = np.asarray(vertices, dtype=np.float64)
    centred = vertices - vertices.mean(axis=0)
    _, eigenvectors = np.linalg.eigh(centred.T @ centred)
    axes = eigenvectors[:, ::-1].T.copy()
    for row in range(2):
        if np.mean((centred @ axes[row]) ** 3) < 0:
            axes[row] = -axes[row]
    axes[2] = np.cross(axes[0], axes[1])
    if side == "back":
        axes[0], axes[2] = -axes[0], -axes[2]
    return axes


@dataclass(frozen=True)
class MeshView:
    """The camera of one rendered panel, to place markers consistently with the surface.

    Attributes
    ----------
    rotation : (3, 3) float64
        Rows are screen x, screen y and towards-viewer axes.
    center : (3,) float64
        World point shown at the screen origin.
    triangles : (n_faces, 3, 3) float64
        Drawn triangles in camera coordinates (x, y, depth; larger depth is nearer).
    """

    rotation: np.ndarray
    center: np.ndarray
    triangles: np.ndarray

    def project(self, points: np.ndarray) -> np.ndarray:
        """(n, 3) camera coordinates of world ``points`` (x, y on screen; depth towards viewer)."""
        return (np.asarray(points, dtype=np.float64) - self.center) @ self.rotation.T

    def visible(self, points: np.ndarray, tolerance: float | None = None) -> np.ndarray:
        """(n,) bool: whether each point is in front of every drawn face covering it.

        ``tolerance`` (world units) defaults to 2 % of the shape's on-screen extent, so points
        on or slightly under the surface still count as visible.
        """
        cam = self.project(points)
        tri = self.triangles
        if tolerance is None:
            extent = np.ptp(tri[:, :, :2].reshape(-1, 2), axis=0).max()
            tolerance = 0.02 * float(extent)
        a, b, c = tri[:, 0], tri[:, 1], tri[:, 2]
        v0, v1 = b[:, :2] - a[:, :2], c[:, :2] - a[:, :2]
        det = v0[:, 0] * v1[:, 1] - v0[:, 1] * v1[:, 0]
        usable = np.abs(det) > 1e-18
        result = np.ones(len(cam), dtype=bool)
        for k, (x, y, depth) in enumerate(cam):
            dx, dy = x - a[:, 0], y - a[:, 1]
            with np.errstate(divide="ignore", invalid="ignore"):
                u = (dx * v1[:, 1] - dy * v1[:, 0]) / det
                v = (v0[:, 0] * dy - v0[:, 1] * dx) / det
            inside = usable & (u >= 0) & (v >= 0) & (u + v <= 1)
            if np.any(inside):
                surface = (1 - u - v) * a[:, 2] + u * b[:, 2] + v * c[:, 2]
                result[k] = bool(np.all(surface[inside] <= depth + tolerance))
        return result


def _cluster_decimate(
    vertices: np.ndarray, faces: np.ndarray, colors: np.ndarray, max_faces: int
) -> tuple[np.ndarray, np.ndarray, np.ndarray]:
    """Vertex-clustering decimation on a growing grid until at most ``max_faces`` remain."""
    edges = vertices[faces[:, [1, 2, 0]]] - vertices[faces]
    cell = float(np.linalg.norm(edges, axis=2).mean()) * np.sqrt(len(faces) / max_faces)
    while True:
        keys = np.floor((vertices - vertices.min(axis=0)) / cell).astype(np.int64)
        _, cluster, counts = np.unique(keys, axis=0, return_inverse=True, return_counts=True)
        cluster = cluster.ravel()
        new_vertices = np.zeros((len(counts), 3))
        new_colors = np.zeros((len(counts), colors.shape[1]))
        np.add.at(new_vertices, cluster, vertices)
        np.add.at(new_colors, cluster, colors)
        new_vertices /= counts[:, None]
        new_colors /= counts[:, None]
        new_faces = cluster[faces]
        keep = (
            (new_faces[:, 0] != new_faces[:, 1])
            & (new_faces[:, 1] != new_faces[:, 2])
            & (new_faces[:, 0] != new_faces[:, 2])
        )
        new_faces = new_faces[keep]
        _, first = np.unique(np.sort(new_faces, axis=1), axis=0, return_index=True)
        new_faces = new_faces[np.sort(first)]
        if len(new_faces) <= max_faces:
            return new_vertices, new_faces, new_colors
        cell *= 1.25


def render_mesh(
    ax,
    vertices: np.ndarray,
    faces: np.ndarray,
    vertex_colors: np.ndarray | None = None,
    *,
    rotation: np.ndarray | None = None,
    side: str = "front",
    center: np.ndarray | None = None,
    window: tuple[float, float, float, float] | None = None,
    ambient: float = 0.35,
    max_faces: int = 30_000,
    source: str | os.PathLike | None = None,
) -> MeshView:
    """Draw a shaded mesh on a 2-D matplotlib ``Axes`` and return the camera used.

    Parameters
    ----------
    ax : matplotlib.axes.Axes
        Ordinary 2-D axes; aspect is set equal and the frame hidden.
    vertices : (n_vertices, 3) float64
    faces : (n_faces, 3) int64
    vertex_colors : (n_vertices, 3) float64 in [0, 1], optional
        Per-vertex RGB, averaged per face; a bone colour when omitted.
    rotation : (3, 3) float64, optional
        Camera rotation; by default :func:`view_rotation` of ``vertices`` for ``side``.
    side : {"front", "back"}
        Used when ``rotation`` is not given.
    center : (3,) float64, optional
        World point at the screen origin; the vertex centroid by default.
    window : (x_min, x_max, y_min, y_max), optional
        Screen-space crop (world units); only faces near it are drawn (zoomed insets).
    ambient : float
        Light that reaches faces turned away from the lamp, in [0, 1].
    max_faces : int
        Meshes with more faces are decimated by vertex clustering first, for speed.
    source : str or path, optional
        File the mesh came from, named in error messages.

    Returns
    -------
    MeshView
        Camera and drawn triangles, for :meth:`MeshView.project` and :meth:`MeshView.visible`.

    Raises
    ------
    MeshError
        A :class:`ValueError` subclass: malformed arrays or NaN/inf coordinates (see
        :func:`~morphvq.io.mesh_arrays.validate_mesh_arrays`; zero-area faces are drawn).
    ValueError
        ``vertex_colors`` of the wrong shape.
    """
    from matplotlib.collections import PolyCollection

    vertices, faces = validate_mesh_arrays(vertices, faces, source, allow_repeated=True)
    if vertex_colors is None:
        colors = np.tile(_BASE_COLOR, (len(vertices), 1))
    else:
        colors = np.clip(np.asarray(vertex_colors, dtype=np.float64)[:, :3], 0.0, 1.0)
        if colors.shape != (len(vertices), 3):
            raise ValueError(f"vertex_colors must be ({len(vertices)}, 3), got {colors.shape}")
    if rotation is None:
        rotation = view_rotation(vertices, side)
    center = vertices.mean(axis=0) if center is None else np.asarray(center, dtype=np.float64)
    if window is None and len(faces) > max_faces:
        vertices, faces, colors = _cluster_decimate(vertices, faces, colors, max_faces)
    cam = (vertices - center) @ np.asarray(rotation, dtype=np.float64).T
    tri = cam[faces]
    if window is not None:
        x_min, x_max, y_min, y_max = window
        pad = 0.25 * max(x_max - x_min, y_max - y_min)
        lo, hi = tri[:, :, :2].min(axis=1), tri[:, :, :2].max(axis=1)
        near = (
            (hi[:, 0] >= x_min - pad)
            & (lo[:, 0] <= x_max + pad)
            & (hi[:, 1] >= y_min - pad)
            & (lo[:, 1] <= y_max + pad)
        )
        tri, faces = tri[near], faces[near]
    normals = np.cross(tri[:, 1] - tri[:, 0], tri[:, 2] - tri[:, 0])
    lengths = np.linalg.norm(normals, axis=1, keepdims=True)
    normals = normals / np.where(lengths > 0, lengths, 1.0)
    # Two-sided Lambert: independent of the mesh's winding convention.
    shade = ambient + (1.0 - ambient) * np.abs(normals @ _LIGHT)
    face_colors = colors[faces].mean(axis=1) * shade[:, None]
    order = np.argsort(tri[:, :, 2].mean(axis=1))
    collection = PolyCollection(
        tri[order, :, :2],
        facecolors=face_colors[order],
        edgecolors=face_colors[order],
        linewidths=0.25,
        antialiaseds=False,
    )
    ax.add_collection(collection)
    if window is None:
        lo, hi = cam[:, :2].min(axis=0), cam[:, :2].max(axis=0)
        pad = 0.04 * float((hi - lo).max())
        ax.set_xlim(lo[0] - pad, hi[0] + pad)
        ax.set_ylim(lo[1] - pad, hi[1] + pad)
    else:
        ax.set_xlim(window[0], window[1])
        ax.set_ylim(window[2], window[3])
    ax.set_aspect("equal")
    ax.set_axis_off()
    return MeshView(rotation=np.asarray(rotation, dtype=np.float64), center=center, triangles=tri)


def coordinate_colors(vertices: np.ndarray) -> np.ndarray:
    """(n_vertices, 3) RGB in [0, 1]: principal-axis coordinates, each rescaled to [0, 1]."""
    vertices = np.asarray(vertices, dtype=np.float64)
    cam = (vertices - vertices.mean(axis=0)) @ view_rotation(vertices).T
    span = np.ptp(cam, axis=0)
    return 0.1 + 0.85 * (cam - cam.min(axis=0)) / np.where(span > 0, span, 1.0)


def correspondence_figure(
    path: str | os.PathLike,
    source_vertices: np.ndarray,
    source_faces: np.ndarray,
    target_vertices: np.ndarray,
    target_faces: np.ndarray,
    p2p_target_to_source: np.ndarray,
    *,
    source_colors: np.ndarray | None = None,
    titles: tuple[str, str] = ("source", "target"),
    figsize: tuple[float, float] = (12.0, 6.5),
    dpi: float = 120,
) -> Path:
    """Picture of a point-to-point map: source coloured smoothly, colours pulled to the target.

    Same colours on both shapes mark corresponding regions (paper figure 3). Each shape is shown
    from both sides.

    Parameters
    ----------
    path : path-like
        Output PNG, written atomically.
    source_vertices, target_vertices : (n_source, 3), (n_target, 3) float64
    source_faces, target_faces : (m_source, 3), (m_target, 3) int64
    p2p_target_to_source : (n_target,) int64
        For each target vertex, its source vertex (the ``p2p_21`` convention, source = 1).
    source_colors : (n_source, 3) float64, optional
        Colours to transfer; by default :func:`coordinate_colors` of the source.
    titles : (str, str)
        Panel titles for source and target.
    figsize, dpi
        Image size in inches and dots per inch (pixels = figsize * dpi).

    Returns
    -------
    Path
        ``path``.

    Raises
    ------
    ValueError
        If the map has the wrong length or indexes outside the source.
    """
    p2p = np.asarray(p2p_target_to_source)
    n_source, n_target = len(source_vertices), len(target_vertices)
    if p2p.shape != (n_target,) or not np.issubdtype(p2p.dtype, np.integer):
        raise ValueError(
            f"p2p_target_to_source must be ({n_target},) integers (one source vertex per target "
            f"vertex), got shape {p2p.shape} dtype {p2p.dtype}"
        )
    if p2p.size and (p2p.min() < 0 or p2p.max() >= n_source):
        raise ValueError(f"p2p_target_to_source indexes outside the source's {n_source} vertices")
    colors = coordinate_colors(source_vertices) if source_colors is None else source_colors
    colors = np.asarray(colors, dtype=np.float64)
    figure = _new_figure(figsize, dpi)
    grid = figure.add_gridspec(
        2, 2, left=0.01, right=0.99, top=0.95, bottom=0.02, wspace=0.02, hspace=0.12
    )
    panels = [
        (source_vertices, source_faces, colors, titles[0]),
        (target_vertices, target_faces, colors[p2p], titles[1]),
    ]
    for column, (vertices, faces, vertex_colors, title) in enumerate(panels):
        for row, side in enumerate(_SIDES):
            ax = figure.add_subplot(grid[row, column])
            render_mesh(ax, vertices, faces, vertex_colors, side=side)
            ax.set_title(f"{title} ({side})", fontsize=11)
    return _save_png(figure, path)
