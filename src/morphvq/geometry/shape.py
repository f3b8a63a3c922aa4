"""The ``Shape`` object: one immutable mesh whose operators are computed lazily and cached."""

from __future__ import annotations

import functools
from dataclasses import dataclass, field
from pathlib import Path

import numpy as np
import scipy.sparse as sp

from ..config import ShapeSettings
from ..errors import MeshError
from .descriptors import wks
from .operators import ShapeOperators
from .precompute import compute_operators, normalize_unit_area

__all__ = ["Shape", "SpectralBasis"]


@dataclass(frozen=True)
class SpectralBasis:
    """Laplace-Beltrami eigenpairs with the mass they are orthonormal against."""

    evals: np.ndarray
    evecs: np.ndarray
    mass: np.ndarray


@dataclass(frozen=True)
class Shape:
    """A triangle mesh in its own frame (mm), validated once at construction.

    Properties (``operators``, ``basis``, ``wks`` ...) are computed on first use and cached on
    the object; since the inputs never change nothing needs invalidating.

    Examples
    --------
    >>> import trimesh
    >>> sphere = trimesh.creation.icosphere(subdivisions=2)
    >>> shape = Shape(sphere.vertices, sphere.faces, name="sphere")
    >>> shape.n_vertices
    162
    """

    vertices: np.ndarray
    faces: np.ndarray
    name: str = ""
    source: str | None = None
    settings: ShapeSettings = field(default_factory=ShapeSettings)

    def __post_init__(self) -> None:
        vertices = np.array(self.vertices, dtype=np.float64)
        faces = np.array(self.faces, dtype=np.int64)
        where = self.source or self.name or "shape"
        if vertices.ndim != 2 or vertices.shape[1] != 3:
            raise MeshError(f"{where}: vertices must be (n, 3), got {vertices.shape}")
        if faces.ndim != 2 or faces.shape[1] != 3:
            raise MeshError(f"{where}: faces must be (m, 3) triangles, got {faces.shape}")
        if not np.all(np.isfinite(vertices)):
            raise MeshError(f"{where}: non-finite vertex coordinates; run `morphvq prepare`")
        if len(faces) and (faces.min() < 0 or faces.max() >= len(vertices)):
            raise MeshError(
                f"{where}: face indices must lie in [0, {len(vertices) - 1}], "
                f"found [{faces.min()}, {faces.max()}]"
            )
        vertices.setflags(write=False)
        faces.setflags(write=False)
        object.__setattr__(self, "vertices", vertices)
        object.__setattr__(self, "faces", faces)

    @classmethod
    def from_file(cls, path: str | Path, settings: ShapeSettings = ShapeSettings()) -> Shape:
        """Read a mesh file (see :func:`morphvq.io.read_mesh`) into a Shape."""
        from ..io.meshes import read_mesh

        mesh = read_mesh(path)
        return cls(
            mesh.vertices, mesh.faces, name=Path(path).stem, source=str(path), settings=settings
        )

    @property
    def n_vertices(self) -> int:
        return len(self.vertices)

    @functools.cached_property
    def operators(self) -> ShapeOperators:
        return compute_operators(self.vertices, self.faces, self.settings, source=self.source)

    @property
    def mass(self) -> np.ndarray:
        return _read_only(self.operators.mass)

    @property
    def laplacian(self) -> sp.csr_matrix:
        return self.operators.laplacian

    @property
    def basis(self) -> SpectralBasis:
        ops = self.operators
        return SpectralBasis(_read_only(ops.evals), _read_only(ops.evecs), _read_only(ops.mass))

    @property
    def gradients(self) -> tuple[sp.csr_matrix, sp.csr_matrix]:
        return self.operators.grad_x, self.operators.grad_y

    @functools.cached_property
    def wks(self) -> np.ndarray:
        ops = self.operators
        values = wks(ops.evals, ops.evecs, self.settings.n_wks, self.settings.wks_variance_factor)
        return _read_only(values)

    def centered(self) -> Shape:
        """A copy translated so the vertex mean is at the origin."""
        return self._with_vertices(self.vertices - self.vertices.mean(axis=0))

    def scaled_to_unit_area(self) -> Shape:
        """A copy centred and scaled to unit surface area (the frame operators live in)."""
        normalized, _, _ = normalize_unit_area(self.vertices, self.faces)
        return self._with_vertices(normalized)

    def _with_vertices(self, vertices: np.ndarray) -> Shape:
        return Shape(vertices, self.faces, self.name, self.source, self.settings)


def _read_only(array: np.ndarray) -> np.ndarray:
    view = np.asarray(array).view()
    view.setflags(write=False)
    return view
