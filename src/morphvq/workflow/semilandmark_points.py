"""Where the semilandmarks of ``morphvq semilandmarks`` sit on the first reference.

Either evenly spread over the surface (`farthest_point_sampling`) or along one or several
Slicer curves (`read_curve_points`, `resample_polyline`), with the slider tables geomorph's
``gpagen`` needs to slide them (`curve_sliders`, `sliders_for_curves`).
"""

from __future__ import annotations

import json
import logging
from collections.abc import Sequence
from dataclasses import dataclass
from pathlib import Path

import numpy as np

from ..errors import ConfigError
from ..io.landmarks import read_landmarks
from ..matching.surface import MeshSurface

__all__ = [
    "CurvePart",
    "ReferencePoints",
    "curve_sliders",
    "farthest_point_sampling",
    "read_curve_points",
    "reference_points",
    "resample_polyline",
    "sliders_for_curves",
]

logger = logging.getLogger(__name__)

DEFAULT_POINTS = 500  # surface semilandmarks when --points is not given


def farthest_point_sampling(
    vertices: np.ndarray, n_points: int, *, start: int | None = None
) -> np.ndarray:
    """(n_points,) int64 vertex indices, each the farthest from those already chosen.

    Greedy farthest-point sampling spreads the points evenly over the surface (every vertex
    is within about one spacing of a chosen one), unlike random vertices that clump where the
    mesh is finer. Deterministic: it starts at ``start`` or at the vertex farthest from the
    centroid.

    Raises
    ------
    ValueError
        ``n_points`` below 1 or above the number of vertices.
    """
    vertices = np.asarray(vertices, dtype=np.float64)
    n_points = int(n_points)
    if not 1 <= n_points <= len(vertices):
        raise ValueError(f"n_points must be between 1 and {len(vertices)} vertices, got {n_points}")
    if start is None:
        start = int(np.argmax(((vertices - vertices.mean(axis=0)) ** 2).sum(axis=1)))
    chosen = np.empty(n_points, dtype=np.int64)
    chosen[0] = start
    distance = ((vertices - vertices[start]) ** 2).sum(axis=1)
    for i in range(1, n_points):
        chosen[i] = int(np.argmax(distance))
        distance = np.minimum(distance, ((vertices - vertices[chosen[i]]) ** 2).sum(axis=1))
    return chosen


@dataclass(frozen=True)
class CurvePart:
    """One curve of a curve run: its file, how many semilandmarks it gave, whether closed."""

    source: str
    n_points: int
    closed: bool = False


@dataclass(frozen=True)
class ReferencePoints:
    """Where the semilandmarks sit on the (first) reference and how geomorph should slide them.

    ``kind`` is ``"surface"`` (slide on the surface, ``surfaces=``) or ``"curve"`` (slide along
    each curve through its points in order, ``curves=``). ``curves`` lists the curves in the
    order their points were concatenated; ``closed`` and ``source`` describe a run of exactly
    one curve (several curves: ``closed`` is False and ``source`` None, see ``curves``).
    ``vertices`` holds the sampled vertex indices, or None for points read from a file.
    """

    positions: np.ndarray
    kind: str
    closed: bool = False
    vertices: np.ndarray | None = None
    source: str | None = None
    curves: tuple[CurvePart, ...] = ()


_CURVE_TYPES = {"curve": False, "closedcurve": True}


def read_curve_points(path: str | Path) -> tuple[np.ndarray, bool]:
    """(n, 3) LPS control points of a Slicer curve markups file, and whether it is closed.

    A ``.mrk.json`` of type ``Curve`` or ``ClosedCurve`` is read directly; any other landmark
    file (``.fcsv``, a fiducial ``.mrk.json``) is read as an open curve through its points in
    order.

    Raises
    ------
    ConfigError
        Unreadable file, or fewer than 2 points.
    """
    path = Path(path)
    points, closed = None, False
    if path.name.lower().endswith(".json"):
        try:
            document = json.loads(path.read_text(encoding="utf-8-sig"))
        except (OSError, json.JSONDecodeError) as error:
            raise ConfigError(f"{path}: cannot read the curve ({error})") from None
        for markup in document.get("markups", []) if isinstance(document, dict) else []:
            kind = str(markup.get("type", "")).lower() if isinstance(markup, dict) else ""
            if kind in _CURVE_TYPES:
                closed = _CURVE_TYPES[kind]
                try:
                    rows = [cp["position"] for cp in markup.get("controlPoints") or []]
                    points = np.asarray(rows, dtype=np.float64).reshape(-1, 3)
                except (KeyError, TypeError, ValueError):
                    raise ConfigError(f"{path}: a curve control point has no position") from None
                if str(markup.get("coordinateSystem", "LPS")).upper() == "RAS":
                    points = points * [-1.0, -1.0, 1.0]
                break
    if points is None:
        from ..errors import LandmarkError

        try:
            points = read_landmarks(path).to_frame("LPS").points
        except LandmarkError as error:
            raise ConfigError(str(error)) from None
    if len(points) < 2 or not np.isfinite(points).all():
        raise ConfigError(f"{path}: a curve needs at least 2 finite points, found {len(points)}")
    return points, closed


def resample_polyline(points: np.ndarray, n_points: int, *, closed: bool = False) -> np.ndarray:
    """(n_points, 3) points evenly spaced by arc length along the polyline ``points``.

    An open curve keeps both ends; a closed one starts at the first point and does not repeat
    it.
    """
    points = np.asarray(points, dtype=np.float64)
    if closed:
        points = np.vstack([points, points[:1]])
    lengths = np.linalg.norm(np.diff(points, axis=0), axis=1)
    arc = np.concatenate([[0.0], np.cumsum(lengths)])
    if arc[-1] <= 0:
        raise ConfigError("the curve has zero length")
    wanted = np.linspace(0.0, arc[-1], int(n_points) + (1 if closed else 0))
    if closed:
        wanted = wanted[:-1]
    return np.stack([np.interp(wanted, arc, points[:, axis]) for axis in range(3)], axis=1)


def curve_sliders(n_fixed: int, n_points: int, *, closed: bool = False) -> np.ndarray:
    """(n_sliders, 3) 1-based ``before, slider, after`` rows for geomorph's ``curves=``.

    Semilandmarks are numbered after the ``n_fixed`` fixed landmarks, in curve order; the two
    ends of an open curve stay put (they have a neighbour on one side only).
    """
    index = n_fixed + 1 + np.arange(n_points)
    if closed:
        if n_points < 3:
            raise ConfigError("a closed curve needs at least 3 semilandmarks to slide")
        return np.stack([np.roll(index, 1), index, np.roll(index, -1)], axis=1)
    return np.stack([index[:-2], index[1:-1], index[2:]], axis=1).reshape(-1, 3)


def sliders_for_curves(n_fixed: int, curves: Sequence[CurvePart]) -> np.ndarray:
    """`curve_sliders` rows for several curves whose points follow each other in order.

    Each curve slides on its own: its rows only name its own points, the ends of each open
    curve stay put, and no row joins the last point of one curve to the first of the next.
    """
    rows, offset = [], n_fixed
    for part in curves:
        rows.append(curve_sliders(offset, part.n_points, closed=part.closed))
        offset += part.n_points
    return np.vstack(rows) if rows else np.empty((0, 3), dtype=np.int64)


def reference_points(
    mesh, n_points: int | None, curves: Sequence[str | Path] = ()
) -> ReferencePoints:
    """The semilandmarks on the first reference's prepared ``mesh``.

    Without ``curves``: ``n_points`` (default 500) farthest-point samples of its vertices.
    With curves: each curve's points (resampled to ``n_points`` each when given), projected
    onto the surface and concatenated in the order given.

    Raises
    ------
    ConfigError
        ``n_points`` out of range, or a curve unreadable or too short.
    """
    n_vertices = len(mesh.vertices)
    if not curves:
        n_points = DEFAULT_POINTS if n_points is None else int(n_points)
        if not 1 <= n_points <= n_vertices:
            raise ConfigError(
                f"--points {n_points}: choose between 1 and the reference's {n_vertices} vertices"
            )
        chosen = farthest_point_sampling(mesh.vertices, n_points)
        positions = np.asarray(mesh.vertices, dtype=np.float64)[chosen]
        return ReferencePoints(positions, "surface", vertices=chosen)
    if n_points is not None and int(n_points) < 2:
        raise ConfigError(f"--points {n_points}: a curve needs at least 2 points")
    controls, parts = [], []
    for curve in curves:
        control, closed = read_curve_points(curve)
        if n_points is not None:
            control = resample_polyline(control, int(n_points), closed=closed)
        if closed and len(control) < 3:
            raise ConfigError(f"{curve}: a closed curve needs at least 3 semilandmarks to slide")
        controls.append(control)
        parts.append(CurvePart(str(curve), len(control), closed))
    positions, _, distance = MeshSurface(mesh.vertices, mesh.faces).project(np.vstack(controls))
    start = 0
    for part in parts:
        logger.info(
            "%s: %d curve points, at most %.3g from the reference surface",
            part.source,
            part.n_points,
            float(distance[start : start + part.n_points].max()),
        )
        start += part.n_points
    if len(parts) == 1:
        only = parts[0]
        return ReferencePoints(
            positions, "curve", closed=only.closed, source=only.source, curves=tuple(parts)
        )
    return ReferencePoints(positions, "curve", curves=tuple(parts))
