"""``morphvq semilandmarks``: dense pseudo-landmarks on a reference, carried to every specimen.

Sparse landmarks miss the shape between them; evenly spaced points on the reference surface,
carried through the same functional maps that place the landmarks, give every specimen the
same dense set in correspondence (written with description ``"Semi"``, as Slicer marks
semilandmarks), ready for GPA or geomorph's sliding.
"""

from __future__ import annotations

import json
import logging
import time
from collections.abc import Callable, Sequence
from dataclasses import dataclass
from pathlib import Path

import numpy as np

from ..atomic import ensure_writable_folder, write_text_atomic
from ..config import LandmarkConfig, config_to_dict
from ..errors import ConfigError
from ..io.landmarks import LandmarkSet, write_mrk_json
from ..matching.surface import MeshSurface
from .correspond import matcher_from_config
from .descriptors import DescriptorSource
from .evaluate import load_predictions
from .workdir import WorkDir

__all__ = ["SemilandmarkSummary", "carry_points", "farthest_point_sampling", "semilandmark_workdir"]

logger = logging.getLogger(__name__)

SEMI = "Semi"  # Slicer's description of a semilandmark
N_NEIGHBOURS = 7  # reference vertices around each point whose images locate it on the target


@dataclass(frozen=True)
class SemilandmarkSummary:
    """Where `semilandmark_workdir` wrote the points, and how long each specimen took."""

    out_dir: Path
    reference: str
    reference_vertices: np.ndarray
    specimens: tuple[str, ...]
    seconds_per_specimen: float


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


def _local_similarity(source: np.ndarray, target: np.ndarray, weights: np.ndarray):
    """Per row, the similarity (centre, scale, rotation) taking ``source`` onto ``target``.

    ``source`` and ``target`` are (q, k, 3), ``weights`` (q, k) in {0, 1}; reflections are
    excluded, so a patch is never mirrored.
    """
    w = weights[..., None] / weights.sum(axis=1)[:, None, None]
    source_centre = (w * source).sum(axis=1)
    target_centre = (w * target).sum(axis=1)
    a = (source - source_centre[:, None]) * np.sqrt(w)
    b = (target - target_centre[:, None]) * np.sqrt(w)
    u, singular, vt = np.linalg.svd(np.einsum("qki,qkj->qij", a, b))
    flip = np.sign(np.linalg.det(u @ vt))
    flip[flip == 0] = 1.0
    d = np.ones((len(a), 3))
    d[:, 2] = flip
    rotation = np.einsum("qij,qj,qjk->qik", u, d, vt)
    scale = (singular * d).sum(axis=1) / np.maximum((a**2).sum(axis=(1, 2)), 1e-300)
    return source_centre, target_centre, scale, rotation


def carry_points(
    reference_vertices: np.ndarray,
    point_vertices: np.ndarray,
    images: Callable[[np.ndarray], np.ndarray],
    target_vertices: np.ndarray,
    target_faces: np.ndarray,
    n_neighbours: int = N_NEIGHBOURS,
) -> np.ndarray:
    """(n_points, 3) positions on the target surface of reference vertices ``point_vertices``.

    Each point's ``n_neighbours`` nearest reference vertices are mapped with ``images``
    (reference vertex indices -> target vertex indices); a local similarity fitted to those
    pairs (refitted once without matches far off the fit) carries the point, and the result
    is projected onto the target triangles. A vertex-to-vertex map thus places points between
    target vertices, a rigid motion is followed exactly, and a single stray match is ignored.
    """
    from scipy.spatial import cKDTree

    reference_vertices = np.asarray(reference_vertices, dtype=np.float64)
    target_vertices = np.asarray(target_vertices, dtype=np.float64)
    point_vertices = np.asarray(point_vertices, dtype=np.int64)
    k = int(min(max(n_neighbours, 3), len(reference_vertices)))
    _, neighbours = cKDTree(reference_vertices).query(reference_vertices[point_vertices], k=k)
    neighbours = np.asarray(neighbours).reshape(len(point_vertices), k)
    matched = np.asarray(images(neighbours.reshape(-1))).reshape(neighbours.shape)
    source, target = reference_vertices[neighbours], target_vertices[matched]
    weights = np.ones(neighbours.shape)
    for _ in range(2):
        fit = _local_similarity(source, target, weights)
        moved = _apply(fit, source)
        residual = np.linalg.norm(moved - target, axis=2)
        typical = np.median(residual, axis=1, keepdims=True)
        keep = residual <= 3.0 * typical + 1e-12
        if keep.sum(axis=1).min() < 3:
            break
        weights = keep.astype(np.float64)
    estimate = _apply(fit, reference_vertices[point_vertices][:, None])[:, 0]
    positions, _, _ = MeshSurface(target_vertices, target_faces).project(estimate)
    return positions


def _apply(fit, points: np.ndarray) -> np.ndarray:
    source_centre, target_centre, scale, rotation = fit
    offsets = np.einsum("qki,qij->qkj", points - source_centre[:, None], rotation)
    return target_centre[:, None] + scale[:, None, None] * offsets


def semilandmark_workdir(
    work_dir: str | Path,
    reference: str,
    out_dir: str | Path,
    *,
    n_points: int = 500,
    model_path: str | Path | None = None,
    targets: Sequence[str] | None = None,
    fixed_dir: str | Path | None = None,
    config: LandmarkConfig = LandmarkConfig(),
    progress: Callable[[str], None] | None = None,
) -> SemilandmarkSummary:
    """Sample ``n_points`` on the reference's prepared mesh and carry them to every target.

    Writes ``OUT/<id>.mrk.json`` per specimen (the reference included): labels ``S1``..``SN``
    with description ``"Semi"``, after the specimen's fixed landmarks from ``fixed_dir``
    (a ``morphvq landmark`` output folder) when given; and ``OUT/semilandmarks.json`` with the
    reference vertex of every point and the settings.

    Raises
    ------
    ConfigError
        The reference is not prepared, ``n_points`` is not between 1 and its vertex count,
        or a specimen has no fixed landmarks in ``fixed_dir``.
    """
    work = WorkDir(work_dir).load()
    record = work.record(reference)
    if record is None or not record.ok:
        raise ConfigError(f"{work.root}: reference specimen {reference!r} is not prepared")
    out_dir = ensure_writable_folder(out_dir, "output folder (--out)")
    fixed = load_predictions(fixed_dir) if fixed_dir is not None else None
    target_ids = [t for t in (targets or work.specimen_ids()) if t != reference]
    if fixed is not None:
        missing = [s for s in [reference, *target_ids] if s not in fixed]
        if missing:
            raise ConfigError(
                f"{fixed_dir}: no fixed landmarks for {', '.join(missing[:5])}; "
                "landmark them first or leave out --fixed"
            )
    source = DescriptorSource(work, model_path)
    matcher = matcher_from_config(config)
    seed = int(config.random_state)
    reference_mesh = work.mesh(reference)
    reference_ops = work.operators(reference)
    reference_side = matcher.shape(reference_ops, source.get(reference, reference_ops), seed)
    if not 1 <= int(n_points) <= len(reference_mesh.vertices):
        raise ConfigError(
            f"--points {n_points}: choose between 1 and the reference's "
            f"{len(reference_mesh.vertices)} vertices"
        )
    chosen = farthest_point_sampling(reference_mesh.vertices, n_points)
    labels = tuple(f"S{i + 1}" for i in range(len(chosen)))

    def write(specimen: str, points: np.ndarray) -> None:
        all_points, all_labels, descriptions = points, labels, (SEMI,) * len(labels)
        if fixed is not None:
            own = fixed[specimen].to_frame("LPS")  # mesh coordinates are LPS coordinates
            all_points = np.vstack([own.points, points])
            all_labels = own.labels + labels
            descriptions = own.descriptions + descriptions
        landmarks = LandmarkSet(all_points, all_labels, descriptions, name=specimen)
        write_mrk_json(out_dir / f"{specimen}.mrk.json", landmarks)

    write(reference, np.asarray(reference_mesh.vertices, dtype=np.float64)[chosen])
    started = time.perf_counter()
    for target in target_ids:
        operators = work.operators(target)
        side = matcher.shape(operators, source.get(target, operators), seed)
        fmap = matcher.fmaps([reference_side], side)[0]
        mesh = work.mesh(target)
        points = carry_points(
            reference_mesh.vertices,
            chosen,
            lambda rows, fmap=fmap, side=side: matcher.images(fmap, reference_side, side, rows),
            mesh.vertices,
            mesh.faces,
        )
        write(target, points)
        if progress:
            progress(target)
    seconds = (time.perf_counter() - started) / max(len(target_ids), 1)
    index = {
        "reference": reference,
        "n_points": len(chosen),
        "reference_vertices": chosen.tolist(),
        "targets": target_ids,
        "descriptors": source.name,
        "fixed_landmarks": str(fixed_dir) if fixed_dir is not None else None,
        "seconds_per_specimen": seconds,
        "config": config_to_dict(config),
    }
    write_text_atomic(out_dir / "semilandmarks.json", json.dumps(index, indent=1) + "\n")
    logger.info("%d semilandmarks on %d specimens", len(chosen), len(target_ids) + 1)
    return SemilandmarkSummary(out_dir, reference, chosen, (reference, *target_ids), seconds)
