"""Geometry: mesh checks and repair, spectral operators, descriptors, synthetic specimens.

Pure numpy/scipy functions on arrays.
"""

from .batch import PrecomputeOutcome, precompute_operators
from .cache import CACHE_FORMAT_VERSION, OperatorCache, operator_cache_key
from .decimate import decimate_to_vertices
from .descriptors import wks
from .from_labels import mesh_from_labels, taubin_smooth
from .gradients import tangent_frames, vertex_gradient_operators
from .laplacian import cotan_laplacian, face_areas, laplacian_and_mass, lumped_mass
from .mesh_check import MeshReport, check_mesh
from .operators import ShapeOperators
from .precompute import compute_operators, normalize_unit_area
from .repair import PreparedMesh, Repair, RepairResult, prepare_mesh, repair_mesh
from .spectral import generalized_eigenpairs
from .synthetic import (
    SyntheticDataset,
    SyntheticSpecimen,
    make_specimen,
    make_specimens,
    write_synthetic_dataset,
)

__all__ = [
    "CACHE_FORMAT_VERSION",
    "MeshReport",
    "OperatorCache",
    "PrecomputeOutcome",
    "PreparedMesh",
    "Repair",
    "RepairResult",
    "ShapeOperators",
    "SyntheticDataset",
    "SyntheticSpecimen",
    "check_mesh",
    "compute_operators",
    "cotan_laplacian",
    "decimate_to_vertices",
    "face_areas",
    "generalized_eigenpairs",
    "laplacian_and_mass",
    "lumped_mass",
    "make_specimen",
    "make_specimens",
    "mesh_from_labels",
    "normalize_unit_area",
    "operator_cache_key",
    "precompute_operators",
    "prepare_mesh",
    "repair_mesh",
    "tangent_frames",
    "taubin_smooth",
    "vertex_gradient_operators",
    "wks",
    "write_synthetic_dataset",
]
