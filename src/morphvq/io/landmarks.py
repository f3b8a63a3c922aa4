"""Landmark sets and their file formats (Slicer .fcsv and .mrk.json, CSV, TPS, Morphologika)."""

from __future__ import annotations

from dataclasses import dataclass, field

import numpy as np

from ..errors import LandmarkError

__all__ = ["LandmarkSet"]

_FRAMES = ("LPS", "RAS")


@dataclass(frozen=True)
class LandmarkSet:
    """Ordered landmarks of one specimen.

    Attributes
    ----------
    points : (n_landmarks, 3) float64
        Coordinates in ``coordinate_system`` (millimetres in the real data).
    labels : tuple of str
        One label per landmark (Slicer's ``label`` column); row order is the landmark identity.
    descriptions : tuple of str
        One description per landmark; ``"Semi"`` marks a semilandmark (Slicer convention).
    coordinate_system : {"LPS", "RAS"}
    name : str
        Specimen identifier.
    source : str or None
        File it was read from, for error messages.
    """

    points: np.ndarray
    labels: tuple[str, ...]
    descriptions: tuple[str, ...] = field(default=())
    coordinate_system: str = "LPS"
    name: str = ""
    source: str | None = None

    def __post_init__(self) -> None:
        where = self.source or self.name or "landmarks"
        points = np.array(self.points, dtype=np.float64)
        if points.ndim != 2 or points.shape[1] != 3:
            raise LandmarkError(f"{where}: points must be (n, 3), got shape {points.shape}")
        if not np.all(np.isfinite(points)):
            bad = np.flatnonzero(~np.all(np.isfinite(points), axis=1)) + 1
            raise LandmarkError(f"{where}: non-finite coordinates in landmark row(s) {bad.tolist()}")
        labels = tuple(str(label) for label in self.labels)
        if len(labels) != len(points):
            raise LandmarkError(f"{where}: {len(labels)} labels for {len(points)} points")
        descriptions = tuple(str(d) for d in self.descriptions) or ("",) * len(points)
        if len(descriptions) != len(points):
            raise LandmarkError(f"{where}: {len(descriptions)} descriptions for {len(points)} points")
        if self.coordinate_system not in _FRAMES:
            raise LandmarkError(
                f"{where}: coordinate system {self.coordinate_system!r} is not LPS or RAS"
            )
        points.setflags(write=False)
        object.__setattr__(self, "points", points)
        object.__setattr__(self, "labels", labels)
        object.__setattr__(self, "descriptions", descriptions)

    def __len__(self) -> int:
        return len(self.points)

    @property
    def is_semilandmark(self) -> np.ndarray:
        """(n_landmarks,) bool: rows whose description is ``"Semi"``."""
        return np.array([d.strip().lower() == "semi" for d in self.descriptions], dtype=bool)

    def to_frame(self, coordinate_system: str) -> LandmarkSet:
        """The same landmarks expressed in ``coordinate_system`` (LPS <-> RAS negates x and y)."""
        if coordinate_system not in _FRAMES:
            raise LandmarkError(f"coordinate system {coordinate_system!r} is not LPS or RAS")
        if coordinate_system == self.coordinate_system:
            return self
        flipped = self.points * np.array([-1.0, -1.0, 1.0])
        return self.with_points(flipped, coordinate_system=coordinate_system)

    def with_points(self, points: np.ndarray, **changes) -> LandmarkSet:
        """A copy with new coordinates (same labels/descriptions unless overridden)."""
        kwargs = dict(
            points=points,
            labels=self.labels,
            descriptions=self.descriptions,
            coordinate_system=self.coordinate_system,
            name=self.name,
            source=self.source,
        )
        kwargs.update(changes)
        return LandmarkSet(**kwargs)
