"""Reading and writing meshes and landmarks, and pairing them by specimen.

This is the package's boundary: everything read here is validated once, and every failure is
a :class:`~morphvq.errors.MeshError` or :class:`~morphvq.errors.LandmarkError` naming the file
and the fix, so later layers can trust their inputs.
"""

from .landmark_tables import (
    read_landmark_csv,
    read_landmark_csv_columns,
    read_morphologika,
    read_tps,
    write_landmark_csv,
    write_morphologika,
    write_tps,
)
from .landmarks import (
    MARKUPS_SCHEMA_URL,
    LandmarkSet,
    check_landmark_count,
    read_fcsv,
    read_landmarks,
    read_mrk_json,
    write_fcsv,
    write_landmarks,
    write_mrk_json,
)
from .meshes import (
    SUPPORTED_MESH_EXTENSIONS,
    MeshData,
    read_mesh,
    validate_mesh_arrays,
    write_mesh,
)
from .specimens import (
    LANDMARK_EXTENSIONS,
    Pairing,
    find_landmark_files,
    find_meshes,
    pair_specimens,
    specimen_id,
)
from .volumes import LabelVolume, override_frame, read_label_volume

__all__ = [
    "LabelVolume",
    "override_frame",
    "read_label_volume",
    "LANDMARK_EXTENSIONS",
    "MARKUPS_SCHEMA_URL",
    "SUPPORTED_MESH_EXTENSIONS",
    "LandmarkSet",
    "MeshData",
    "Pairing",
    "check_landmark_count",
    "find_landmark_files",
    "find_meshes",
    "pair_specimens",
    "read_fcsv",
    "read_landmark_csv",
    "read_landmark_csv_columns",
    "read_landmarks",
    "read_mesh",
    "read_morphologika",
    "read_mrk_json",
    "read_tps",
    "specimen_id",
    "validate_mesh_arrays",
    "write_fcsv",
    "write_landmark_csv",
    "write_landmarks",
    "write_mesh",
    "write_morphologika",
    "write_mrk_json",
    "write_tps",
]
