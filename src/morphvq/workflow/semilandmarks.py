"""``morphvq semilandmarks``: dense pseudo-landmarks on a reference, carried to every specimen.

Sparse landmarks miss the shape between them; evenly spaced points on the reference surface,
carried through the same functional maps that place the landmarks, give every specimen the
same dense set in correspondence (written with description ``"Semi"``, as Slicer marks
semilandmarks), ready for GPA or geomorph's sliding.

The output folder uses the ``mrk/`` and ``tables/`` names of a ``morphvq landmark`` folder
(:mod:`morphvq.workflow.layout`), so the same readers (``evaluate``, ``shape-space``, SlicerMorph
GPA on ``mrk/``) work on both.

How it runs: the points and the references' spectral sides (and the copies of the points
carried to the other references) are computed once, here, and sent to each worker once;
one task per specimen (`semilandmark_target`, on the executor of ``--jobs``/``--cluster``)
loads that specimen only, carries the points from every reference, combines them and
writes ``OUT/targets/<id>.npz`` atomically. A re-run with the same settings, references,
points and prepared inputs skips the specimens already written (resume). The final pass
builds ``mrk/``, ``tables/``, ``semilandmarks.json`` and ``index.html`` from those files, so
memory is what one specimen and the references need, plus the ``specimens x points``
numbers of the tables.

The command is split by responsibility; every name below stays importable from here:

- :mod:`~morphvq.workflow.semilandmark_points`: where the points sit on the reference
  (farthest-point sampling, Slicer curves) and geomorph's slider tables;
- :mod:`~morphvq.workflow.semilandmark_carry`: carrying points through a vertex map and the
  robust combination of several references' estimates;
- :mod:`~morphvq.workflow.semilandmark_task`: the per-specimen task and its result files;
- :mod:`~morphvq.workflow.semilandmark_outputs`: the landmark files, tables and report;
- this module: the command (checks, what is shared, resume, the final pass).
"""

from __future__ import annotations

import hashlib
import json
import logging
import os
import time
from collections.abc import Callable, Sequence
from dataclasses import dataclass
from pathlib import Path

import numpy as np

from ..atomic import ensure_writable_folder, folder_lock, write_text_atomic
from ..config import LandmarkConfig, config_to_dict
from ..errors import ConfigError, OutputError
from ..executor import Executor, make_executor
from ..geometry.mesh_check import specimen_size
from ..io.landmarks import LandmarkSet
from ..io.meshes import MeshData
from ..matching.dense import DenseSettings
from ..matching.spectral import SpectralMatcher
from .correspond import matcher_from_config
from .descriptors import DescriptorSource
from .evaluate import load_predictions
from .semilandmark_carry import N_NEIGHBOURS, carry_points, surface_median
from .semilandmark_outputs import (
    SEMI,
    SEMILANDMARKS_JSON,
    json_number,
    json_numbers,
    nanmedian,
    write_report,
    write_tables,
)
from .semilandmark_points import (
    CurvePart,
    ReferencePoints,
    curve_sliders,
    farthest_point_sampling,
    read_curve_points,
    reference_points,
    resample_polyline,
    sliders_for_curves,
)
from .semilandmark_task import (
    SemilandmarkJob,
    carry_between,
    read_result,
    result_path,
    semilandmark_target,
    specimen_key,
)
from .workdir import WorkDir

__all__ = [
    "CurvePart",
    "ReferencePoints",
    "SemilandmarkJob",
    "SemilandmarkSummary",
    "carry_points",
    "curve_sliders",
    "farthest_point_sampling",
    "read_curve_points",
    "resample_polyline",
    "semilandmark_target",
    "semilandmark_workdir",
    "sliders_for_curves",
    "surface_median",
]

logger = logging.getLogger(__name__)


@dataclass(frozen=True)
class SemilandmarkSummary:
    """Where `semilandmark_workdir` wrote the points, and how long each specimen took.

    ``reused`` names the specimens whose results an earlier run had written (resume).
    """

    out_dir: Path
    reference: str
    reference_vertices: np.ndarray
    specimens: tuple[str, ...]
    seconds_per_specimen: float
    references: tuple[str, ...] = ()
    kind: str = "surface"
    report_html: Path | None = None
    reused: tuple[str, ...] = ()


def _as_curves(curve) -> tuple[str | Path, ...]:
    if curve is None:
        return ()
    if isinstance(curve, (str, os.PathLike)):
        return (curve,)
    return tuple(curve)


def semilandmark_workdir(
    work_dir: str | Path,
    reference: str | Sequence[str],
    out_dir: str | Path,
    *,
    n_points: int | None = None,
    curve: str | Path | Sequence[str | Path] | None = None,
    model_path: str | Path | None = None,
    targets: Sequence[str] | None = None,
    fixed_dir: str | Path | None = None,
    config: LandmarkConfig = LandmarkConfig(),
    n_pictures: int = 4,
    device: str = "auto",
    executor: Executor | None = None,
    progress: Callable[[str], None] | None = None,
) -> SemilandmarkSummary:
    """Place semilandmarks on the reference(s) and carry them to every target.

    The points are ``n_points`` (default 500) farthest-point samples of the first reference's
    prepared mesh, or the points of ``curve`` (one Slicer curve file, or several: each is
    resampled to ``n_points`` when given, and their points follow each other in the order
    given) projected onto it. With several references, the first one's points are first
    carried to the others; each reference then carries its copy to every specimen, and per
    point the estimates are combined by a robust median on the target surface, with their
    spread (median distance to the combined point) kept as a per-point quality.

    Writes into ``OUT`` (locked while the run writes into it):

    - ``mrk/<id>.mrk.json`` per specimen (references included): the fixed landmarks of
      ``fixed_dir`` first when given, then ``S1``..``SN`` with description ``"Semi"``
      (the folder SlicerMorph GPA reads);
    - ``tables/landmarks.tps`` (all specimens, ``ID=`` lines) and either
      ``tables/curveslide.csv`` (``before,slider,after`` for geomorph's ``gpagen(curves=)``,
      each curve sliding on its own) or ``tables/surface_sliders.txt`` (the 1-based
      semilandmark indices for ``surfaces=``); ``tables/semilandmarks.csv`` (one row per
      specimen and point, ``spread_mm`` column);
    - on top: ``semilandmarks.json`` (settings, per-point spread), ``index.html``,
      ``figures/`` and ``targets/<id>.npz`` (per-specimen results, for resume).

    The fixed landmarks of ``fixed_dir`` are read with
    `~morphvq.workflow.evaluate.load_predictions`: a ``morphvq landmark`` output folder (its
    ``mrk/``, or an older flat one), or any folder of landmark files. They are merged in the
    final pass, so changing them recomputes nothing. Files an older version wrote in ``OUT``
    (``tps/``, ``semilandmarks.csv`` on top) are removed, as is the slider file of the other
    kind, so no stale table is left beside the new ones.

    Parameters
    ----------
    device : str
        Where the network of ``model_path`` runs (once per specimen, in this process).
    executor : Executor, optional
        Where the specimens run (default: local processes, ``config.n_jobs`` of them).
    progress : callable(specimen), optional
        Called as each specimen other than the first reference is done (or found done).

    Raises
    ------
    ConfigError
        A reference is not prepared or given twice, a target is not prepared, ``n_points`` is
        out of range, a curve is unreadable, or a specimen has no fixed landmarks in
        ``fixed_dir``.
    """
    work = WorkDir(work_dir).load()
    references = [reference] if isinstance(reference, str) else list(reference)
    if not references or len(set(references)) != len(references):
        raise ConfigError(f"--reference {' '.join(references)}: give distinct specimen ids")
    for ref in references:
        record = work.record(ref)
        if record is None or not record.ok:
            raise ConfigError(f"{work.root}: reference specimen {ref!r} is not prepared")
    # A bad model fails before any work; the network runs here, on ``device``.
    source = DescriptorSource(work, model_path, device=device).check()
    out_dir = ensure_writable_folder(out_dir, "output folder (--out)")
    fixed = load_predictions(fixed_dir) if fixed_dir is not None else None
    target_ids = tuple(
        dict.fromkeys(t for t in (targets or work.specimen_ids()) if t not in references)
    )
    specimens = (*references, *target_ids)
    inputs = {s: work.prepared_record(s).cache_key for s in specimens}  # unprepared: fails here
    if fixed is not None:
        missing = [s for s in specimens if s not in fixed]
        if missing:
            raise ConfigError(
                f"{fixed_dir}: no fixed landmarks for {', '.join(missing[:5])}; "
                "landmark them first or leave out --fixed"
            )
    master_mesh = work.mesh(references[0])
    points = reference_points(master_mesh, n_points, _as_curves(curve))
    matcher = matcher_from_config(config)
    settings_key = hashlib.sha256(
        json.dumps(
            {
                "matcher": matcher.get_params(),
                "seed": int(config.random_state),
                "n_neighbours": N_NEIGHBOURS,
                "dense": DenseSettings.from_config(config).params(),
                "shape_settings": config_to_dict(work.settings),
                "descriptors": source.tag,
                "references": [[ref, inputs[ref]] for ref in references],
                "points": hashlib.sha256(points.positions.tobytes()).hexdigest(),
            },
            sort_keys=True,
        ).encode()
    ).hexdigest()
    plan = _Plan(
        work=work,
        out_dir=out_dir,
        references=tuple(references),
        target_ids=target_ids,
        points=points,
        master_mesh=master_mesh,
        matcher=matcher,
        source=source,
        model_path=str(model_path) if model_path else None,
        config=config,
        settings_key=settings_key,
        keys={s: specimen_key(settings_key, s, inputs[s]) for s in specimens},
        fixed=fixed,
        fixed_dir=fixed_dir,
    )
    with folder_lock(out_dir, "output folder (--out)"):
        started = time.perf_counter()
        pending = [s for s in specimens if read_result(plan.result(s), plan.keys[s]) is None]
        waiting = set(pending)
        reused = tuple(s for s in specimens if s not in waiting)
        if reused:
            logger.info("%d specimens already placed with these settings: reused", len(reused))
        master = references[0]
        for specimen in reused:
            if progress and specimen != master:
                progress(specimen)
        owned = executor is None and bool(pending)
        if owned:
            executor = make_executor(config.n_jobs)
        description = executor.describe() if executor is not None else None
        if pending:
            job = _make_job(plan, pending)
            try:
                for _, outcome in executor.map_unordered(semilandmark_target, pending, job):
                    if progress and outcome.specimen != master:
                        progress(outcome.specimen)
            finally:
                if owned:
                    executor.close()
            del job
        run = {
            "executor": description,
            "wall_seconds": time.perf_counter() - started,
            "reused_specimens": len(reused),
        }
        return _final_pass(plan, reused, run, n_pictures)


@dataclass(frozen=True)
class _Plan:
    """What the main process settles before any specimen runs (one run of the command)."""

    work: WorkDir
    out_dir: Path
    references: tuple[str, ...]
    target_ids: tuple[str, ...]
    points: ReferencePoints
    master_mesh: MeshData
    matcher: SpectralMatcher
    source: DescriptorSource
    model_path: str | None
    config: LandmarkConfig
    settings_key: str
    keys: dict[str, str]  # specimen -> key of its result (settings, references, its input)
    fixed: dict[str, LandmarkSet] | None
    fixed_dir: str | Path | None

    @property
    def specimens(self) -> tuple[str, ...]:
        return (*self.references, *self.target_ids)

    def result(self, specimen: str) -> Path:
        return result_path(self.out_dir, specimen)


def _make_job(plan: _Plan, pending: Sequence[str]) -> SemilandmarkJob:
    """The references' sides and copies of the points, computed once for every task."""
    work, source, matcher = plan.work, plan.source, plan.matcher
    seed = int(plan.config.random_state)
    if plan.model_path is not None:
        # The network once per shape, here (on the GPU when there is one); workers read the
        # cache. Specimens already placed need no descriptors.
        for sid in dict.fromkeys([*plan.references, *pending]):
            source.get(sid)
    sides, meshes = [], [plan.master_mesh]
    for ref in plan.references:
        operators = work.operators(ref)
        sides.append(matcher.shape(operators, source.get(ref, operators), seed))
        del operators
    meshes += [work.mesh(ref) for ref in plan.references[1:]]
    positions = plan.points.positions
    dense = DenseSettings.from_config(plan.config)
    sizes = tuple(specimen_size(m.vertices, m.faces) for m in meshes)
    copies = [positions]
    for i in range(1, len(plan.references)):
        copies.append(
            carry_between(
                matcher,
                dense,
                sides[0],
                meshes[0].vertices,
                sizes[0],
                positions,
                sides[i],
                meshes[i],
                dense.mirror(meshes[i].vertices, seed),
            )
        )
    return SemilandmarkJob(
        matcher=matcher,
        dense=dense,
        reference_sizes=sizes,
        work_dir=str(work.root),
        out_dir=str(plan.out_dir),
        model_path=plan.model_path,
        seed=seed,
        settings_key=plan.settings_key,
        references=plan.references,
        reference_sides=tuple(sides),
        reference_vertices=tuple(np.asarray(m.vertices, dtype=np.float64) for m in meshes),
        reference_points=tuple(np.asarray(c, dtype=np.float64) for c in copies),
    )


def _curve_fields(points: ReferencePoints) -> dict:
    """The curve entries of ``semilandmarks.json``.

    ``curve_file`` and ``closed_curve`` keep their one-curve meaning (a path and a flag, None
    for surface points); with several curves they are lists in curve order. ``curves`` gives
    each curve's file, count, closure and its ``first``..``last`` semilandmark (1-based,
    ``S<first>``..``S<last>``).
    """
    if points.kind != "curve":
        return {"closed_curve": None, "curve_file": None, "curves": None}
    curves, first = [], 1
    for part in points.curves:
        last = first + part.n_points - 1
        curves.append(
            {
                "file": part.source,
                "n_points": part.n_points,
                "closed": part.closed,
                "first": first,
                "last": last,
            }
        )
        first = last + 1
    if len(points.curves) > 1:
        closed = [part.closed for part in points.curves]
        files = [part.source for part in points.curves]
    else:
        closed, files = points.closed, points.source
    return {"closed_curve": closed, "curve_file": files, "curves": curves}


def _final_pass(plan: _Plan, reused: tuple[str, ...], run: dict, n_pictures: int):
    """Landmark files, tables, ``semilandmarks.json`` and the report from ``targets/``."""
    specimens, points, out_dir = plan.specimens, plan.points, plan.out_dir
    master = plan.references[0]
    n_semi = len(points.positions)
    labels = tuple(f"S{i + 1}" for i in range(n_semi))
    placed = np.empty((len(specimens), n_semi, 3))
    spread = np.empty((len(specimens), n_semi))
    seconds = np.empty(len(specimens))
    for i, specimen in enumerate(specimens):
        stored = read_result(
            plan.result(specimen), plan.keys[specimen], ("points", "spread", "seconds")
        )
        if stored is None:
            raise OutputError(
                f"{plan.result(specimen)}: result missing or changed during the run; re-run"
            )
        placed[i], spread[i], seconds[i] = stored["points"], stored["spread"], stored["seconds"]
    others = [i for i, s in enumerate(specimens) if s != master] or [0]
    per_specimen = float(np.mean(seconds[others]))  # each specimen's own task, resumed or not

    sets: dict[str, LandmarkSet] = {}
    n_fixed = 0
    for i, specimen in enumerate(specimens):
        all_points, all_labels = placed[i], labels
        descriptions = (SEMI,) * n_semi
        if plan.fixed is not None:
            own = plan.fixed[specimen].to_frame("LPS")  # mesh coordinates are LPS coordinates
            n_fixed = len(own)
            all_points = np.vstack([own.points, all_points])
            all_labels = own.labels + labels
            descriptions = own.descriptions + descriptions
        sets[specimen] = LandmarkSet(all_points, all_labels, descriptions, name=specimen)
    files = write_tables(out_dir, sets, spread, points, n_fixed)
    del sets

    index = {
        "reference": master,
        "references": list(plan.references),
        "n_points": n_semi,
        "kind": points.kind,
        **_curve_fields(points),
        "reference_vertices": points.vertices.tolist() if points.vertices is not None else None,
        "reference_points": points.positions.tolist(),
        "targets": list(plan.target_ids),
        "specimens": list(specimens),
        "n_fixed_landmarks": n_fixed,
        "descriptors": plan.source.name,
        "fixed_landmarks": str(plan.fixed_dir) if plan.fixed_dir is not None else None,
        "seconds_per_specimen": per_specimen,
        **run,
        "spread_mm": {s: json_numbers(spread[i]) for i, s in enumerate(specimens)},
        "spread_mm_median_per_point": json_numbers(nanmedian(spread, axis=0)),
        "spread_mm_median": json_number(nanmedian(spread.reshape(-1), axis=0)),
        "files": {key: str(path.relative_to(out_dir)) for key, path in files.items()},
        "config": config_to_dict(plan.config),
    }
    write_text_atomic(out_dir / SEMILANDMARKS_JSON, json.dumps(index, indent=1) + "\n")

    shown = {
        s: (plan.work.mesh(s), placed[i], spread[i])
        for i, s in enumerate(specimens[: max(int(n_pictures), 1)])
    }
    report = write_report(
        out_dir,
        shown,
        references=list(plan.references),
        n_specimens=len(specimens),
        kind=points.kind,
        files=files,
        median_spread=index["spread_mm_median"],
    )
    logger.info("%d semilandmarks on %d specimens", n_semi, len(specimens))
    return SemilandmarkSummary(
        out_dir,
        master,
        points.vertices if points.vertices is not None else np.arange(n_semi),
        specimens,
        per_specimen,
        plan.references,
        points.kind,
        report,
        reused,
    )
