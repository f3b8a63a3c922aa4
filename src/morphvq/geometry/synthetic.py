"""Synthetic mandible-like specimens with exactly known landmarks.

The real benchmark data may not be redistributed, so the demo and the end-to-end tests need
specimens whose correspondence is known by construction. Each specimen is the zero level set
of a smooth union of tapered capsules and ellipsoids (a body, an incisor, coronoid, condylar
and angular processes, a lateral ridge) with its own random proportions. It is meshed by
marching cubes on a grid with a jittered origin and decimated, so no two specimens share a
triangulation, then placed in a random rigid pose. Landmarks are found on the implicit
surface itself (a ray from a skeleton point, root-found to the zero level set) from the
specimen's own parameters, so they are the same anatomical points on every specimen.

Why one module of about 570 lines: the synthetic specimen generator (shape, landmarks, posing) behind the demo and the tests.
"""

from __future__ import annotations

import logging
import os
import re
from concurrent.futures import ProcessPoolExecutor
from dataclasses import dataclass, field
from pathlib import Path

import numpy as np
from scipy.optimize import brentq
from scipy.sparse import coo_matrix
from scipy.sparse.csgraph import connected_components
from scipy.spatial.transform import Rotation

from ..io.landmarks import LandmarkSet

__all__ = [
    "LANDMARK_NAMES",
    "SyntheticDataset",
    "SyntheticSpecimen",
    "make_specimen",
    "make_specimens",
    "write_synthetic_dataset",
]

logger = logging.getLogger(__name__)

LANDMARK_NAMES = (
    "incisor_tip",
    "incisor_dorsal",
    "coronoid_tip",
    "coronoid_anterior_border",
    "condyle_posterior",
    "condyle_lateral_pole",
    "condyle_medial_pole",
    "angular_tip",
    "sigmoid_notch",
    "angular_notch",
    "body_ventral",
    "ridge_lateral",
    "body_medial",
)

_LENGTH_MM = 12.0  # a mouse mandible is 10-15 mm long
_TEMPLATE_SCALE = 0.8  # template units -> mm (the template is ~15 units long)
_BLEND = 0.2  # soft-min radius in template units: the fillet where parts meet
_CUTOFF = 8.0 * _BLEND  # a primitive this far away no longer shapes the surface
_GRID_SPACING_MM = 0.1  # marching-cubes cell at 2,000 vertices; thinnest tip is ~0.2 mm
_NAME_PATTERN = re.compile(r"^synth_(\d+)$")

# Processes: base point, length, elevation and lateral tilt (degrees), radii base/tip and
# the mediolateral flattening of the cross-section (plate-like processes have < 1).
_PROCESSES = {
    "incisor_proximal": ((2.0, 0.0, -0.1), 2.8, 160.0, 0.0, 0.65, 0.5, 1.0),
    "incisor_distal": (None, 2.2, 135.0, -8.0, 0.5, 0.3, 1.0),
    "coronoid": ((7.6, 0.6, 0.15), 3.4, 78.0, 4.0, 0.8, 0.22, 0.5),
    "condylar": ((8.2, 0.4, 0.0), 4.4, 35.0, -6.0, 0.6, 0.45, 0.6),
    "angular": ((7.8, -0.7, 0.1), 3.4, -20.0, 10.0, 0.65, 0.3, 0.55),
}
# Ellipsoids: centre (None = at the condylar tip) and semi-axes.
_ELLIPSOIDS = {
    "body": ((4.5, 0.0, 0.0), (4.0, 1.4, 0.75)),
    "ridge": ((5.0, 0.9, 0.35), (2.6, 0.55, 0.5)),
    "condyle_head": (None, (0.55, 0.45, 0.85)),
}


@dataclass(frozen=True)
class SyntheticSpecimen:
    """One synthetic specimen: its own mesh, its exact landmarks and how it was made.

    Attributes
    ----------
    name : str
        ``synth_<index>``, also the landmark set's name.
    vertices : (n_vertices, 3) float64
        Millimetres, after ``pose``.
    faces : (n_faces, 3) int64
        Outward-oriented triangles of a closed genus-0 manifold.
    landmarks : LandmarkSet
        Labels ``"1"``..``"13"`` in the order of `LANDMARK_NAMES`, on the implicit surface.
    pose : (4, 4) float64
        Rigid transform (rotation, translation) applied to the un-posed specimen; identity
        when ``pose=False``.
    parameters : dict
        Shape parameters in template units, the scale to mm, the mirror flag and the grid.
    """

    name: str
    vertices: np.ndarray
    faces: np.ndarray
    landmarks: LandmarkSet
    pose: np.ndarray
    parameters: dict = field(repr=False)

    def unposed(self) -> SyntheticSpecimen:
        """The same specimen moved back to its template frame (pose = identity)."""
        rotation, translation = self.pose[:3, :3], self.pose[:3, 3]
        vertices = (self.vertices - translation) @ rotation
        points = (self.landmarks.points - translation) @ rotation
        return SyntheticSpecimen(
            self.name,
            _read_only(vertices),
            self.faces,
            self.landmarks.with_points(points),
            _read_only(np.eye(4)),
            self.parameters,
        )


@dataclass(frozen=True)
class SyntheticDataset:
    """Where `write_synthetic_dataset` put the files, and the specimen names in order."""

    mesh_dir: Path
    landmark_dir: Path
    names: tuple[str, ...]


def _read_only(array: np.ndarray) -> np.ndarray:
    array = np.ascontiguousarray(array)
    array.setflags(write=False)
    return array


def _direction(elevation_deg: float, tilt_deg: float) -> np.ndarray:
    elevation, tilt = np.radians(elevation_deg), np.radians(tilt_deg)
    return np.array(
        [np.cos(elevation) * np.cos(tilt), np.sin(elevation) * np.cos(tilt), np.sin(tilt)]
    )


def _draw_parameters(rng: np.random.Generator, variation: float) -> dict:
    """Perturb the template like intra-species variation (a few % to ~10 %)."""

    def jitter(sigma: float, size: int | None = None) -> np.ndarray | float:
        # Truncated at 2 sigma so no draw can make processes touch (which would add a handle).
        return variation * sigma * np.clip(rng.standard_normal(size), -2.0, 2.0)

    processes = {}
    for name, (base, length, elevation, tilt, radius_base, radius_tip, flat) in _PROCESSES.items():
        if base is None:  # the distal incisor continues the proximal one
            start = processes["incisor_proximal"]["end"]
        else:
            start = np.asarray(base) + jitter(0.08, 3)
        length = length * (1.0 + jitter(0.06))
        axis = _direction(elevation + jitter(4.0), tilt + jitter(2.0))
        processes[name] = {
            "start": start,
            "end": start + length * axis,
            "radius_start": radius_base * (1.0 + jitter(0.05)),
            "radius_end": radius_tip * (1.0 + jitter(0.05)),
            "flatten": flat * (1.0 + jitter(0.04)),
        }
    ellipsoids = {}
    for name, (center, radii) in _ELLIPSOIDS.items():
        if center is None:
            center = processes["condylar"]["end"]
        else:
            center = np.asarray(center) + jitter(0.08, 3)
        ellipsoids[name] = {"center": center, "radii": np.asarray(radii) * (1.0 + jitter(0.05, 3))}
    scale = _TEMPLATE_SCALE * (1.0 + jitter(0.03))
    return {"processes": processes, "ellipsoids": ellipsoids, "scale": float(scale)}


def _cone_distance(points: np.ndarray, part: dict) -> np.ndarray:
    """Pseudo-distance to a tapered capsule with a flattened cross-section."""
    axis = part["end"] - part["start"]
    relative = points - part["start"]
    t = np.clip(relative @ (axis / (axis @ axis)), 0.0, 1.0)
    offset = relative - t[:, None] * axis
    offset[:, 2] /= part["flatten"]
    radius = part["radius_start"] + (part["radius_end"] - part["radius_start"]) * t
    return np.sqrt(np.einsum("ij,ij->i", offset, offset)) - radius


def _ellipsoid_distance(points: np.ndarray, part: dict) -> np.ndarray:
    """Approximate distance to an ellipsoid (exact on its axes, >= 0.45x elsewhere)."""
    scaled = (points - part["center"]) / part["radii"]
    k0 = np.sqrt(np.einsum("ij,ij->i", scaled, scaled))
    scaled /= part["radii"]
    k1 = np.maximum(np.sqrt(np.einsum("ij,ij->i", scaled, scaled)), 1e-12)
    return k0 * (k0 - 1.0) / k1


def _parts(parameters: dict) -> list[tuple]:
    """(distance function, part, bounding-box low, high, margin factor) of each primitive."""
    parts = []
    for part in parameters["processes"].values():
        reach = max(part["radius_start"], part["radius_end"])
        ends = np.stack([part["start"], part["end"]])
        parts.append((_cone_distance, part, ends.min(0) - reach, ends.max(0) + reach, 1.0))
    for part in parameters["ellipsoids"].values():
        low, high = part["center"] - part["radii"], part["center"] + part["radii"]
        parts.append((_ellipsoid_distance, part, low, high, 2.5))
    return parts


def _soft_union(distances: np.ndarray) -> np.ndarray:
    """Soft minimum (log-sum-exp) over axis 0: a smooth union whose fillets keep one surface."""
    nearest = distances.min(axis=0)
    return nearest - _BLEND * np.log(np.exp(-(distances - nearest) / _BLEND).sum(axis=0))


def _field(points: np.ndarray, parameters: dict) -> np.ndarray:
    """Implicit function in template units: negative inside, zero on the bone surface."""
    points = np.asarray(points, dtype=np.float64)
    return _soft_union(
        np.stack([distance(points, part) for distance, part, *_ in _parts(parameters)])
    )


def _field_on_grid(axes: list[np.ndarray], parameters: dict) -> np.ndarray:
    """`_field` on a regular grid, evaluating each primitive only near its bounding box.

    Beyond ``_CUTOFF`` a primitive changes the soft minimum by < 1e-3 template units (well
    under the marching-cubes error); only the sign matters there, so it is left out.
    """
    shape = tuple(len(a) for a in axes)
    blocks = []
    for distance, part, low, high, margin in _parts(parameters):
        span = [
            slice(
                int(np.searchsorted(a, lo - margin * _CUTOFF)),
                int(np.searchsorted(a, hi + margin * _CUTOFF, side="right")),
            )
            for a, lo, hi in zip(axes, low, high, strict=True)
        ]
        sub = np.stack(
            np.meshgrid(*(a[s] for a, s in zip(axes, span, strict=True)), indexing="ij"), axis=-1
        )
        values = distance(sub.reshape(-1, 3), part).reshape(sub.shape[:3])
        blocks.append((tuple(span), values))
    nearest = np.full(shape, np.inf)
    for span, values in blocks:
        np.minimum(nearest[span], values, out=nearest[span])
    total = np.zeros(shape)
    for span, values in blocks:
        total[span] += np.exp(-(values - nearest[span]) / _BLEND)
    with np.errstate(divide="ignore", invalid="ignore"):
        field = nearest - _BLEND * np.log(total)
    return np.where(np.isfinite(field), field, _CUTOFF)


def _landmark_rays(parameters: dict) -> tuple[np.ndarray, np.ndarray]:
    """Skeleton origins (inside) and directions whose first exit defines each landmark."""
    proc, ell = parameters["processes"], parameters["ellipsoids"]

    def axis(name: str) -> np.ndarray:
        vector = proc[name]["end"] - proc[name]["start"]
        return vector / np.linalg.norm(vector)

    def midpoint(name: str) -> np.ndarray:
        return 0.5 * (proc[name]["start"] + proc[name]["end"])

    def perpendicular(name: str, toward: np.ndarray) -> np.ndarray:
        along = axis(name)
        normal = toward - (toward @ along) * along
        return normal / np.linalg.norm(normal)

    def bisector(first: str, second: str) -> np.ndarray:
        vector = axis(first) + axis(second)
        return vector / np.linalg.norm(vector)

    x, y, z = np.eye(3)
    head, body = ell["condyle_head"]["center"], ell["body"]["center"]
    rays = [
        (proc["incisor_distal"]["end"], axis("incisor_distal")),
        (midpoint("incisor_proximal"), perpendicular("incisor_proximal", y)),
        (proc["coronoid"]["end"], axis("coronoid")),
        (midpoint("coronoid"), perpendicular("coronoid", -x)),
        (head, axis("condylar")),
        (head, z),
        (head, -z),
        (proc["angular"]["end"], axis("angular")),
        (
            0.5 * (proc["coronoid"]["start"] + proc["condylar"]["start"]),
            bisector("coronoid", "condylar"),
        ),
        (
            0.5 * (proc["condylar"]["start"] + proc["angular"]["start"]),
            bisector("condylar", "angular"),
        ),
        (body, -y),
        (ell["ridge"]["center"], z),
        (body - 1.0 * x, -z),
    ]
    origins = np.array([origin for origin, _ in rays], dtype=np.float64)
    directions = np.array([direction for _, direction in rays], dtype=np.float64)
    return origins, directions


def _landmarks_template(parameters: dict) -> np.ndarray:
    """Root-find each ray's first crossing of the zero level set (template units)."""
    origins, directions = _landmark_rays(parameters)
    steps = np.arange(0.0, 6.0, 0.02)
    samples = origins[:, None, :] + steps[None, :, None] * directions[:, None, :]
    values = _field(samples.reshape(-1, 3), parameters).reshape(len(origins), len(steps))
    points = np.empty_like(origins)
    for row, (origin, direction) in enumerate(zip(origins, directions, strict=True)):
        outside = np.flatnonzero(values[row] > 0.0)
        if values[row, 0] >= 0.0 or outside.size == 0:
            raise RuntimeError(f"landmark {LANDMARK_NAMES[row]}: ray does not start inside")
        high = steps[outside[0]]

        def along(t: float, origin=origin, direction=direction) -> float:
            return float(_field((origin + t * direction)[None, :], parameters)[0])

        t = brentq(along, high - 0.02, high, xtol=1e-13, rtol=1e-15)
        points[row] = origin + t * direction
    return points


def _bounds(parameters: dict) -> tuple[np.ndarray, np.ndarray]:
    lows, highs = zip(*((low, high) for _, _, low, high, _ in _parts(parameters)), strict=True)
    margin = 2.0 * _BLEND + 0.3
    return np.min(lows, axis=0) - margin, np.max(highs, axis=0) + margin


def _mesh_defects(vertices: np.ndarray, faces: np.ndarray) -> list[str]:
    """Reasons the mesh is not a closed, oriented, genus-0 single-component manifold."""
    defects = []
    if len(faces) == 0:
        return ["no faces"]
    corners = faces.ravel()
    if np.any(np.diff(np.sort(faces, axis=1), axis=1) == 0):
        defects.append("degenerate faces")
    n_vertices = len(vertices)
    origin, target = faces.ravel(), np.roll(faces, -1, axis=1).ravel()
    directed = origin.astype(np.int64) * n_vertices + target
    unique_directed, counts = np.unique(directed, return_counts=True)
    if np.any(counts > 1):
        defects.append("inconsistent orientation or non-manifold edges")
    twin = target.astype(np.int64) * n_vertices + origin
    position = np.searchsorted(unique_directed, twin).clip(0, len(unique_directed) - 1)
    if not np.array_equal(unique_directed[position], twin):
        defects.append("open boundary")
        return defects
    # Corners around one vertex linked across shared edges: one fan per vertex iff manifold.
    first_corner = np.empty(len(unique_directed), dtype=np.int64)
    first_corner[np.searchsorted(unique_directed, directed)] = np.arange(len(directed))
    twin_corner = first_corner[position]
    twin_next = 3 * (twin_corner // 3) + (twin_corner + 1) % 3  # corner of `origin` there
    n_corners = len(corners)
    graph = coo_matrix((np.ones(n_corners), (np.arange(n_corners), twin_next)), (n_corners,) * 2)
    n_fans = connected_components(graph, directed=False)[0]
    used = np.unique(corners)
    if n_fans != len(used):
        defects.append("non-manifold vertices")
    n_edges = len(unique_directed) // 2
    adjacency = coo_matrix((np.ones(len(origin)), (origin, target)), (n_vertices,) * 2)
    n_components = connected_components(adjacency, directed=False)[0] - (n_vertices - len(used))
    if n_components != 1:
        defects.append(f"{n_components} components")
    if len(used) - n_edges + len(faces) != 2:
        defects.append(f"Euler characteristic {len(used) - n_edges + len(faces)}, not 2")
    return defects


def _mesh(parameters: dict, rng: np.random.Generator, n_vertices: int) -> tuple:
    """Marching cubes on a jittered grid, then decimation to about ``n_vertices``."""
    import fast_simplification
    from skimage.measure import marching_cubes

    spacing = _GRID_SPACING_MM * min(1.0, np.sqrt(2000.0 / n_vertices)) / parameters["scale"]
    low, high = _bounds(parameters)
    low = low - rng.uniform(0.0, spacing, 3)  # a different grid, so a different triangulation
    axes = [np.arange(a, b + spacing, spacing) for a, b in zip(low, high, strict=True)]
    volume = _field_on_grid(axes, parameters)
    vertices, faces, _, _ = marching_cubes(volume, 0.0, spacing=(spacing,) * 3)
    vertices = vertices.astype(np.float64) + low
    faces = faces.astype(np.int64)
    if len(vertices) > n_vertices:
        vertices, faces = fast_simplification.simplify(
            vertices, faces, target_count=2 * n_vertices - 4
        )
        faces = faces.astype(np.int64)
    used, faces = np.unique(faces, return_inverse=True)
    vertices, faces = vertices[used], faces.reshape(-1, 3)
    a, b, c = (vertices[faces[:, i]] for i in range(3))
    if np.einsum("ij,ij->i", a, np.cross(b, c)).sum() < 0.0:  # inward: flip to outward
        faces = faces[:, ::-1]
    return vertices, np.ascontiguousarray(faces), spacing


def _random_pose(rng: np.random.Generator) -> np.ndarray:
    pose = np.eye(4)
    pose[:3, :3] = Rotation.random(random_state=rng).as_matrix()  # uniform on SO(3)
    pose[:3, 3] = rng.uniform(-20.0, 20.0, 3)
    return pose


def _specimen_index(index_or_name: int | str) -> int:
    if isinstance(index_or_name, str):
        match = _NAME_PATTERN.match(index_or_name)
        if match is None:
            raise ValueError(f"specimen name {index_or_name!r} is not of the form 'synth_000'")
        return int(match.group(1))
    index = int(index_or_name)
    if index < 0:
        raise ValueError(f"specimen index must be >= 0, got {index}")
    return index


def _seed(random_state: int | None) -> int:
    if random_state is None:
        entropy = int(np.random.SeedSequence().entropy)
        logger.info("random_state=None: drew entropy %d (pass it to reproduce)", entropy)
        return entropy
    if isinstance(random_state, np.random.Generator):
        return int(random_state.integers(2**63))
    return int(random_state)


def make_specimen(
    index_or_name: int | str,
    *,
    n_vertices: int = 2000,
    random_state: int | None = 0,
    pose: bool = True,
    variation: float = 1.0,
    mirror: bool = False,
) -> SyntheticSpecimen:
    """Make one synthetic specimen with its own shape, triangulation, pose and landmarks.

    The output depends only on ``(random_state, index)``: the shape, the meshing grid and the
    pose come from three independent streams, so ``pose=False`` gives the same specimen
    before its pose, and `make_specimens` can build specimens in any order or process.

    Parameters
    ----------
    index_or_name : int or str
        Specimen index, or its name ``"synth_007"``.
    n_vertices : int
        Approximate vertex count (within a few %); at least 500.
    random_state : int, numpy Generator or None
        Seed of the whole collection; None draws fresh entropy (logged).
    pose : bool
        Apply a random rotation and a translation of up to 20 mm; False leaves the
        specimen in its template frame (anterior -x, dorsal +y, lateral +z).
    variation : float
        Multiplier of the shape variation (0 gives the template's proportions).
    mirror : bool
        Reflect z before posing: the opposite-side mandible, for orientation tests.
        The faces stay outward-oriented and the landmark order is unchanged.

    Returns
    -------
    SyntheticSpecimen

    Raises
    ------
    ValueError
        For a bad index, name, ``n_vertices`` or ``variation``.
    RuntimeError
        If no clean closed genus-0 mesh results after several grid offsets.

    Examples
    --------
    >>> specimen = make_specimen(3, n_vertices=1000, random_state=1)
    >>> specimen.name, specimen.landmarks.points.shape
    ('synth_003', (13, 3))
    """
    index = _specimen_index(index_or_name)
    if int(n_vertices) < 500:
        raise ValueError(f"n_vertices must be at least 500, got {n_vertices}")
    if not 0.0 <= float(variation) <= 2.0:
        raise ValueError(f"variation must lie in [0, 2], got {variation}")
    shape_seed, mesh_seed, pose_seed = np.random.SeedSequence(
        _seed(random_state), spawn_key=(index,)
    ).spawn(3)
    parameters = _draw_parameters(np.random.default_rng(shape_seed), float(variation))
    scale = parameters["scale"]
    mesh_rng = np.random.default_rng(mesh_seed)
    for attempt in range(5):
        vertices, faces, spacing = _mesh(parameters, mesh_rng, int(n_vertices))
        defects = _mesh_defects(vertices, faces)
        if not defects:
            break
        logger.warning("synth_%03d attempt %d: %s; new grid", index, attempt, ", ".join(defects))
    else:
        raise RuntimeError(f"synth_{index:03d}: no clean mesh after 5 grids ({defects})")
    vertices = vertices * scale
    points = _landmarks_template(parameters) * scale
    if mirror:
        vertices[:, 2] *= -1.0
        points[:, 2] *= -1.0
        faces = np.ascontiguousarray(faces[:, ::-1])
    transform = _random_pose(np.random.default_rng(pose_seed)) if pose else np.eye(4)
    vertices = vertices @ transform[:3, :3].T + transform[:3, 3]
    points = points @ transform[:3, :3].T + transform[:3, 3]
    name = f"synth_{index:03d}"
    landmarks = LandmarkSet(
        points=points,
        labels=tuple(str(i + 1) for i in range(len(points))),
        descriptions=("",) * len(points),
        name=name,
    )
    parameters = dict(parameters, mirror=bool(mirror), grid_spacing_mm=float(spacing * scale))
    return SyntheticSpecimen(
        name, _read_only(vertices), _read_only(faces), landmarks, _read_only(transform), parameters
    )


def make_specimens(
    n_specimens: int = 10,
    *,
    n_vertices: int = 2000,
    random_state: int | None = 0,
    pose: bool = True,
    variation: float = 1.0,
    mirror: bool = False,
    n_jobs: int = 1,
) -> list[SyntheticSpecimen]:
    """Make specimens ``synth_000`` .. ``synth_<n-1>``; a prefix of any longer collection.

    Parameters are those of `make_specimen`; ``n_jobs > 1`` builds them in a process pool
    (the result is identical, since each specimen depends only on its seed and index).
    """
    if int(n_specimens) < 1:
        raise ValueError(f"n_specimens must be at least 1, got {n_specimens}")
    seed = _seed(random_state)
    options = dict(
        n_vertices=n_vertices, random_state=seed, pose=pose, variation=variation, mirror=mirror
    )
    indices = range(int(n_specimens))
    if n_jobs == 1:
        return [make_specimen(index, **options) for index in indices]
    workers = os.cpu_count() if n_jobs in (None, -1) else int(n_jobs)
    with ProcessPoolExecutor(max_workers=workers) as pool:
        futures = [pool.submit(make_specimen, index, **options) for index in indices]
        return [future.result() for future in futures]


def write_synthetic_dataset(
    out_dir: str | os.PathLike,
    n_specimens: int = 10,
    *,
    n_vertices: int = 2000,
    random_state: int | None = 0,
) -> SyntheticDataset:
    """Write posed specimens to disk in the real benchmark's folder layout.

    Meshes go to ``meshes/<name>_Model.ply`` and landmarks to
    ``landmarks/<name>_Landmarks_GT.fcsv``, so the demo and end-to-end tests run the same
    code path as on the real data, which may not be shared. Files are written atomically.
    """
    from ..io.landmarks import write_fcsv
    from ..io.meshes import write_mesh

    out_dir = Path(out_dir)
    mesh_dir, landmark_dir = out_dir / "meshes", out_dir / "landmarks"
    mesh_dir.mkdir(parents=True, exist_ok=True)
    landmark_dir.mkdir(parents=True, exist_ok=True)
    specimens = make_specimens(n_specimens, n_vertices=n_vertices, random_state=random_state)
    for specimen in specimens:
        write_mesh(mesh_dir / f"{specimen.name}_Model.ply", specimen.vertices, specimen.faces)
        write_fcsv(landmark_dir / f"{specimen.name}_Landmarks_GT.fcsv", specimen.landmarks)
    logger.info("wrote %d synthetic specimens to %s", len(specimens), out_dir)
    return SyntheticDataset(mesh_dir, landmark_dir, tuple(s.name for s in specimens))
