"""Per-mesh spectral precomputation: one pure function of (vertices, faces, settings).

Being pure, it parallelises trivially over a process pool (or a Dask cluster) and caches by
content: see :mod:`morphvq.geometry.cache`.
"""

from __future__ import annotations

import logging
import time

import numpy as np
import scipy.sparse as sp

from ..config import ShapeSettings
from ..errors import MeshError
from ..io.mesh_arrays import validate_mesh_arrays
from .gradients import tangent_frames, vertex_gradient_operators
from .laplacian import face_areas, laplacian_and_mass
from .operators import ShapeOperators
from .spectral import generalized_eigenpairs

__all__ = ["compute_operators", "normalize_unit_area"]

logger = logging.getLogger(__name__)


def normalize_unit_area(
    vertices: np.ndarray, faces: np.ndarray
) -> tuple[np.ndarray, np.ndarray, float]:
    """Centre at the vertex mean and scale to unit surface area.

    Returns
    -------
    vertices_normalized : (n, 3) float64
    center : (3,) float64
    scale : float
        ``vertices_normalized = (vertices - center) * scale``.
    """
    center = vertices.mean(axis=0)
    area = float(face_areas(vertices, faces).sum())
    if not np.isfinite(area) or area <= 0:
        raise MeshError(f"mesh has zero or non-finite surface area ({area}); run `morphvq prepare`")
    scale = 1.0 / np.sqrt(area)
    return (vertices - center) * scale, center, scale


def compute_operators(
    vertices: np.ndarray,
    faces: np.ndarray,
    settings: ShapeSettings = ShapeSettings(),
    source: str | None = None,
) -> ShapeOperators:
    """Every spectral operator of one mesh (see :class:`ShapeOperators`).

    Parameters
    ----------
    vertices : (n_vertices, 3) float64, in the mesh's own frame (mm)
    faces : (n_faces, 3) int64
    settings : ShapeSettings
    source : str, optional
        Name used in error messages.

    Raises
    ------
    MeshError
        If the arrays are malformed or hold NaN/inf coordinates
        (:func:`~morphvq.io.mesh_arrays.validate_mesh_arrays`), or the mesh is degenerate so
        that the eigenproblem cannot be solved.
    """
    where = source or "mesh"
    # Zero-area faces are tolerated (the cotangent weights clamp them); NaN/inf coordinates are
    # not, they would spread through every operator.
    vertices, faces = validate_mesh_arrays(vertices, faces, where, allow_repeated=True)
    started = time.perf_counter()
    vertices_normalized, center, scale = normalize_unit_area(vertices, faces)
    stiffness, mass = laplacian_and_mass(vertices_normalized, faces, settings.laplacian)
    if np.any(mass <= 0):
        raise MeshError(
            f"{where}: {int(np.sum(mass <= 0))} vertices have no incident area; "
            "run `morphvq prepare` to drop unreferenced vertices"
        )
    try:
        evals, evecs = generalized_eigenpairs(
            stiffness, mass, settings.n_basis, settings.eigen_shift
        )
        frames = tangent_frames(vertices_normalized, faces)
        grad_x, grad_y = vertex_gradient_operators(vertices_normalized, faces, frames)
        complex_evals, complex_evecs, spectral_gradient = _complex_spectrum(
            vertices_normalized, faces, mass, grad_x, grad_y, settings
        )
    except (RuntimeError, ValueError, ArithmeticError) as exc:
        raise MeshError(
            f"{where}: spectral decomposition failed ({exc}); the mesh is probably not a "
            "clean manifold: run `morphvq prepare` (or set laplacian='robust')"
        ) from exc
    real = np.float32 if settings.dtype == "float32" else np.float64
    cplx = np.complex64 if settings.dtype == "float32" else np.complex128
    operators = ShapeOperators(
        vertices_normalized=vertices_normalized.astype(real),
        faces=faces,
        center=center,
        scale=float(scale),
        mass=mass.astype(real),
        laplacian=stiffness.astype(real).tocsr(),
        evals=evals.astype(real),
        evecs=evecs.astype(real),
        frames=frames.astype(real),
        grad_x=grad_x.astype(real),
        grad_y=grad_y.astype(real),
        complex_evals=complex_evals.astype(real),
        complex_evecs=complex_evecs.astype(cplx),
        spectral_gradient=spectral_gradient.astype(cplx),
    )
    logger.debug("%s: operators in %.2f s", where, time.perf_counter() - started)
    return operators


def _complex_spectrum(vertices, faces, mass, grad_x, grad_y, settings: ShapeSettings):
    """Connection-Laplacian eigenbasis and the gradient expressed in it."""
    import potpourri3d as pp3d

    solver = pp3d.MeshVectorHeatSolver(vertices, faces)
    connection = solver.get_connection_laplacian().tocsc()
    complex_evals, complex_evecs = generalized_eigenpairs(
        connection, mass, settings.n_complex_basis, settings.eigen_shift
    )
    gradient = sp.csr_matrix(grad_x, dtype=np.complex128) + 1j * sp.csr_matrix(grad_y)
    # pinv of a mass-orthonormal basis is Psi^H M.
    projector = (complex_evecs.conj() * mass[:, None]).T
    spectral_gradient = np.asarray((gradient.T @ projector.T).T)
    return complex_evals, complex_evecs, spectral_gradient
