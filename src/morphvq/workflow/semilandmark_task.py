"""The per-specimen task of ``morphvq semilandmarks`` and its result files.

`semilandmark_target` runs on any executor worker: it loads one specimen from the work
folder (mesh, operators, descriptors), carries the semilandmarks from every reference with the
sides shared in the `SemilandmarkJob`, combines the estimates, and writes
``OUT/targets/<id>.npz`` atomically with a key of the settings, references, points and the
specimen's prepared input. A result with the same key is never computed twice (resume).
"""

from __future__ import annotations

import hashlib
import json
import time
from collections.abc import Sequence
from dataclasses import dataclass
from pathlib import Path

import numpy as np

from ..atomic import atomic_path
from ..matching.dense import DenseSettings, dense_correspondence
from ..matching.spectral import SpectralMatcher, SpectralShape
from .descriptors import DescriptorSource
from .layout import OutputLayout
from .semilandmark_carry import carry_points, surface_median
from .workdir import WorkDir

__all__ = [
    "SemilandmarkJob",
    "SpecimenOutcome",
    "read_result",
    "result_path",
    "semilandmark_target",
    "specimen_key",
]

RESULT_VERSION = 2  # bump when a per-specimen result changes meaning: old ones are recomputed
_RESULT_KIND = "semilandmarks"  # tells these files from `morphvq landmark`'s targets/ files


@dataclass(frozen=True)
class SemilandmarkJob:
    """What every specimen's task shares (sent once to each worker).

    ``reference_points[i]`` is reference ``i``'s copy of the semilandmarks: the first
    reference's own points, carried once to each other reference. ``dense`` keeps left and
    right apart on symmetric bones (:mod:`morphvq.matching.dense`); ``reference_sizes`` are
    the length unit of its deformation.
    """

    matcher: SpectralMatcher
    dense: DenseSettings
    reference_sizes: tuple[float, ...]
    work_dir: str
    out_dir: str
    model_path: str | None
    seed: int
    settings_key: str
    references: tuple[str, ...]
    reference_sides: tuple[SpectralShape, ...]
    reference_vertices: tuple[np.ndarray, ...]
    reference_points: tuple[np.ndarray, ...]


@dataclass(frozen=True)
class SpecimenOutcome:
    """What a task sends back: small, whatever the number of points."""

    specimen: str
    reused: bool


def carry_between(
    matcher,
    dense: DenseSettings,
    source_side,
    source_vertices,
    source_size: float,
    positions,
    target_side,
    target_mesh,
    mirror,
):
    """``positions`` on the source shape, carried onto the target's surface.

    ``mirror`` is the target's mirror map (``dense.mirror(...)``, found once per target):
    on a symmetric target the source is posed and deformed onto it, so points keep their side.
    """
    fmap = matcher.fmaps([source_side], target_side)[0]
    correspondence = dense_correspondence(
        fmap,
        source_side,
        source_vertices,
        target_side,
        target_mesh.vertices,
        source_size,
        mirror=mirror,
        settings=dense,
    )
    return carry_points(
        source_vertices,
        positions,
        correspondence.images,
        target_mesh.vertices,
        target_mesh.faces,
    )


def specimen_key(settings_key: str, specimen: str, cache_key: str) -> str:
    """Key of one specimen's result: the run's settings key, the id and its prepared input."""
    text = json.dumps([RESULT_VERSION, settings_key, specimen, cache_key])
    return hashlib.sha256(text.encode()).hexdigest()[:24]


def result_path(out_dir: str | Path, specimen: str) -> Path:
    """``OUT/targets/<id>.npz`` (the layout's per-target result name)."""
    return OutputLayout(Path(out_dir)).target_result(specimen)


def read_result(path: Path, key: str, fields: Sequence[str] = ()) -> dict | None:
    """``fields`` of a specimen's stored result, or None when absent, unreadable or stale."""
    try:
        with np.load(path, allow_pickle=False) as stored:
            if str(stored["kind"]) != _RESULT_KIND or str(stored["key"]) != key:
                return None
            return {name: stored[name] for name in fields}
    except (OSError, ValueError, KeyError):
        return None


def _place(job: SemilandmarkJob, work: WorkDir, specimen: str):
    """(points, spread) of one specimen: every reference's estimate, combined."""
    mesh = work.mesh(specimen)
    if specimen in job.references:
        own = job.references.index(specimen)
        side = job.reference_sides[own]
        estimates = [job.reference_points[own]]
    else:
        own = None
        operators = work.operators(specimen)
        source = DescriptorSource(work, job.model_path)  # reads the cache the main process filled
        side = job.matcher.shape(operators, source.get(specimen, operators), job.seed)
        del operators
        estimates = []
    sources = [i for i in range(len(job.references)) if i != own]
    mirror = job.dense.mirror(mesh.vertices, job.seed) if sources else None  # once per target
    for i in sources:
        estimates.append(
            carry_between(
                job.matcher,
                job.dense,
                job.reference_sides[i],
                job.reference_vertices[i],
                job.reference_sizes[i],
                job.reference_points[i],
                side,
                mesh,
                mirror,
            )
        )
    if own == 0:  # the first reference's points define the set; the others only score it
        points = job.reference_points[0]
        distance = [np.linalg.norm(e - points, axis=1) for e in estimates[1:]]
        spread = np.median(distance, axis=0) if distance else np.full(len(points), np.nan)
        return points, spread
    return surface_median(np.stack(estimates), mesh.vertices, mesh.faces)


def semilandmark_target(job: SemilandmarkJob, specimen: str) -> SpecimenOutcome:
    """Semilandmarks of one specimen, written to ``OUT/targets/<id>.npz``; skipped if there.

    Pure in the work folder and the job, so it runs the same on any worker (local process or
    Dask) that sees the work and output folders.
    """
    work = WorkDir(job.work_dir).load()
    key = specimen_key(job.settings_key, specimen, work.prepared_record(specimen).cache_key)
    path = result_path(job.out_dir, specimen)
    if read_result(path, key) is not None:
        return SpecimenOutcome(specimen, True)
    started = time.perf_counter()
    points, spread = _place(job, work, specimen)
    seconds = time.perf_counter() - started
    with atomic_path(path, suffix=".npz") as tmp:
        with open(tmp, "wb") as handle:
            np.savez_compressed(
                handle,
                kind=np.asarray(_RESULT_KIND),
                key=np.asarray(key),
                specimen=np.asarray(specimen),
                points=np.asarray(points, dtype=np.float64),
                spread=np.asarray(spread, dtype=np.float64),
                seconds=np.asarray(seconds),
            )
    return SpecimenOutcome(specimen, False)
