"""The record matching works on: one specimen's operators, mesh, descriptors and landmarks."""

from __future__ import annotations

from dataclasses import dataclass

import numpy as np

__all__ = ["Specimen"]


@dataclass(frozen=True)
class Specimen:
    """One shape, as templates and targets are given to the matchers.

    Attributes
    ----------
    name : str
    operators : ShapeOperators
        Spectral operators of the prepared mesh (``morphvq prepare``).
    vertices : (n, 3) float64, the mesh's own frame and unit
    faces : (f, 3) int64
    descriptors : (n, d) float, optional
        Per-vertex features (a trained network's); None: WKS from the operators.
    landmarks : LandmarkSet, optional
        In the mesh's frame; required of templates only.
    fine_vertices, fine_faces : (n_full, 3) float, (f_full, 3) int, optional
        The same surface before decimation (``prepare`` keeps it): the last local ICP
        fits landmark patches at this resolution. None: the prepared mesh is all there is.
    """

    name: str
    operators: object
    vertices: np.ndarray
    faces: np.ndarray
    descriptors: np.ndarray | None = None
    landmarks: object | None = None
    fine_vertices: np.ndarray | None = None
    fine_faces: np.ndarray | None = None

    @property
    def n_vertices(self) -> int:
        return len(self.vertices)
