"""``morphvq landmark``: landmarks for every prepared specimen from the landmarked templates.

Templates that are also targets are landmarked from all the *other* templates
(leave-one-out), so their predictions can be checked against their own ground truth.

Output folder (``OUT``; the names live in :mod:`morphvq.workflow.layout`), one subfolder
per format so that SlicerMorph's GPA module, pointed at ``OUT/mrk/``, sees only landmark
files:

- ``mrk/<id>.mrk.json`` and ``fcsv/<id>.fcsv``: each target's landmarks, in the templates'
  coordinate system, with their labels and descriptions (open in 3D Slicer);
- ``tables/landmarks.csv`` (long table with ``uncertainty_mm`` and ``flagged``),
  ``tables/landmarks.tps`` and ``tables/landmarks_morphologika.txt`` (geomorph);
- on top: ``run.json`` (settings, timings), ``flags.json``, ``estimates.npz`` (every
  template's estimate), ``figures/`` and ``targets/<id>.npz`` (per-target results, resume).

Streaming: the templates are fitted once and sent to each worker once; a worker loads one
target (operators, mesh, descriptors), landmarks it and writes ``OUT/targets/<id>.npz`` plus
the target's ``mrk/``/``fcsv/`` files at once, each atomically. A re-run skips targets
already written with the same settings, templates and inputs (resume), rewriting a skipped
target's ``mrk/``/``fcsv/`` file from its ``targets/`` result if it is missing. The combined
tables, flags, estimates and run.json, and the outlier flags that compare targets, are rebuilt
from the per-target files at the end. Memory is therefore what one target and the templates
need, plus ``(targets x landmarks)`` numbers for the final tables.

Older versions wrote every file flat into ``OUT``. A re-run into such a folder moves the old
files into the subfolders first (`~morphvq.workflow.layout.move_flat_layout`) and then
resumes as usual: the ``targets/`` results did not move, so nothing is recomputed.

Why one module of about 580 lines: the landmark command: the per-target task and the final pass that rebuilds the tables from its files.
"""

from __future__ import annotations

import dataclasses
import hashlib
import json
import logging
import time
from collections.abc import Callable, Sequence
from dataclasses import dataclass
from pathlib import Path

import numpy as np

from ..atomic import atomic_path, ensure_writable_folder, folder_lock, write_text_atomic
from ..config import LandmarkConfig, config_to_dict
from ..errors import ConfigError, LandmarkError
from ..executor import Executor, make_executor
from ..io.landmark_tables import write_landmark_csv, write_morphologika, write_tps
from ..io.landmarks import LandmarkSet, write_fcsv, write_mrk_json
from ..matching.combine import flag_outliers, suspicious_template_landmarks
from ..matching.dense import DenseSettings, dense_correspondence
from ..matching.estimator import LandmarkTransfer
from ..matching.specimen import Specimen
from .descriptors import DescriptorSource
from .layout import TARGETS_DIR, OutputLayout, move_flat_layout
from .templates import check_templates_on_meshes, load_templates
from .workdir import WorkDir

__all__ = [
    "TARGETS_DIR",
    "LandmarkJob",
    "LandmarkSummary",
    "check_templates_on_meshes",
    "landmark_target",
    "landmark_workdir",
    "load_templates",
]

logger = logging.getLogger(__name__)


@dataclass(frozen=True)
class LandmarkSummary:
    out_dir: Path
    targets: tuple[str, ...]
    templates: tuple[str, ...]
    flagged_specimens: tuple[str, ...]
    flagged_landmarks: dict[str, tuple[str, ...]]
    suspicious_templates: dict[str, tuple[str, ...]]
    unpaired_templates: tuple[str, ...]
    seconds: dict[str, float]
    skipped: dict[str, str] = dataclasses.field(default_factory=dict)  # target -> reason
    reused: tuple[str, ...] = ()  # targets whose results a previous run had written


_RESULT_VERSION = 1


@dataclass(frozen=True)
class LandmarkJob:
    """What every target's task shares (sent once to each worker)."""

    estimator: LandmarkTransfer
    work_dir: str
    out_dir: str
    model_path: str | None
    descriptor_tag: str
    template_index: dict[str, int]
    settings_key: str
    labels: tuple[str, ...]
    descriptions: tuple[str, ...]
    mesh_frame: str
    output_frame: str


@dataclass(frozen=True)
class TargetOutcome:
    """What a task sends back: small, whatever the number of templates."""

    specimen: str
    reused: bool
    n_pairs: int
    n_mirrored: int


_WORKER_STATE: dict = {}


def _worker_work(job: LandmarkJob) -> tuple[WorkDir, DescriptorSource]:
    """One WorkDir and descriptor source per worker process (not per task)."""
    key = (job.work_dir, job.model_path)
    if _WORKER_STATE.get("key") != key:
        work = WorkDir(job.work_dir).load()
        _WORKER_STATE.update(key=key, work=work, source=DescriptorSource(work, job.model_path))
    return _WORKER_STATE["work"], _WORKER_STATE["source"]


def _target_key(job: LandmarkJob, cache_key, exclude: int | None) -> str:
    text = json.dumps([_RESULT_VERSION, job.settings_key, cache_key, exclude])
    return hashlib.sha256(text.encode()).hexdigest()[:24]


def _result_path(out_dir: str | Path, specimen: str) -> Path:
    return OutputLayout(Path(out_dir)).target_result(specimen)


def _write_landmark_files(job: LandmarkJob, specimen: str, points: np.ndarray) -> None:
    """The target's ``mrk/`` and ``fcsv/`` files (each written atomically)."""
    layout = OutputLayout(Path(job.out_dir))
    landmarks = LandmarkSet(
        points, job.labels, job.descriptions, coordinate_system=job.output_frame, name=specimen
    )
    write_mrk_json(layout.mrk(specimen), landmarks)
    write_fcsv(layout.fcsv(specimen), landmarks)


def _read_result(path: Path, key: str | None = None) -> dict | None:
    """A target's stored result, or None when absent, unreadable or (``key``) stale."""
    try:
        with np.load(path, allow_pickle=False) as stored:
            if key is not None and str(stored["key"]) != key:
                return None
            return {name: stored[name] for name in stored.files}
    except (OSError, ValueError, KeyError):
        return None


def landmark_target(job: LandmarkJob, specimen: str) -> TargetOutcome:
    """Landmark one target and write its results; skip it if they are already written.

    Pure in the work folder, the fitted templates and the settings, so it runs the same on
    any worker (local process or Dask) that sees the work and output folders.
    """
    work, source = _worker_work(job)
    record = work.prepared_record(specimen)
    exclude = job.template_index.get(specimen)
    key = _target_key(job, [record.cache_key, record.fine_mesh is not None], exclude)
    path = _result_path(job.out_dir, specimen)
    stored = _read_result(path, key)
    if stored is not None:
        layout = OutputLayout(Path(job.out_dir))
        if not (layout.mrk(specimen).is_file() and layout.fcsv(specimen).is_file()):
            _write_landmark_files(job, specimen, stored["points"])
        return TargetOutcome(
            specimen,
            True,
            int(np.isfinite(stored["map_error"]).sum()),
            int(stored["mirrored"].sum()),
        )
    operators = work.operators(specimen)
    mesh = work.mesh(specimen)
    fine = work.fine_mesh(specimen)
    target = Specimen(
        specimen,
        operators,
        mesh.vertices,
        mesh.faces,
        source.get(specimen, operators),
        fine_vertices=None if fine is None else fine.vertices,
        fine_faces=None if fine is None else fine.faces,
    )
    prediction = job.estimator.predict(target, exclude=exclude)
    points = LandmarkSet(
        prediction.points_mm,
        job.labels,
        job.descriptions,
        coordinate_system=job.mesh_frame,
        name=specimen,
    ).to_frame(job.output_frame)
    _write_landmark_files(job, specimen, points.points)
    with atomic_path(path, suffix=".npz") as tmp:
        with open(tmp, "wb") as handle:
            np.savez_compressed(
                handle,
                key=np.asarray(key),
                points=points.points,
                points_mesh_frame=prediction.points_mm,
                spread=prediction.spread_mm,
                estimates=prediction.estimates.astype(np.float32),
                map_error=prediction.map_error.astype(np.float32),
                template_flags=prediction.template_flags,
                mirrored=prediction.mirrored,
            )
    return TargetOutcome(
        specimen,
        False,
        int(np.isfinite(prediction.map_error).sum()),
        int(prediction.mirrored.sum()),
    )


def landmark_workdir(
    work_dir: str | Path,
    templates_dir: str | Path,
    out_dir: str | Path,
    *,
    model_path: str | Path | None = None,
    config: LandmarkConfig = LandmarkConfig(),
    targets: Sequence[str] | None = None,
    id_pattern: str | None = None,
    mesh_frame: str = "LPS",
    device: str = "auto",
    executor: Executor | None = None,
    progress: Callable[[str], None] | None = None,
) -> LandmarkSummary:
    """Place the templates' landmarks on every target and write all outputs to ``out_dir``.

    Parameters
    ----------
    work_dir : path
        Prepared by ``morphvq prepare``.
    templates_dir : path
        Landmark files (.fcsv / .mrk.json) of some prepared specimens.
    out_dir : path
        Locked while the run writes into it; a re-run resumes (see the module docstring).
    model_path : path, optional
        Trained model; None uses the untrained WKS baseline descriptors.
    config : LandmarkConfig
    targets : sequence of str, optional
        Specimens to landmark (default: every prepared one, templates included).
    mesh_frame : {"LPS", "RAS"}
        Frame of the mesh coordinates (Slicer exports LPS); templates are converted into it
        and the outputs back into the templates' own frame.
    executor : Executor, optional
        Where targets run (default: local processes, ``config.n_jobs`` of them).
    progress : callable(specimen), optional
        Called as each target finishes.
    """
    timings: dict[str, float] = {}
    started = time.perf_counter()
    work = WorkDir(work_dir).load()
    out_dir = Path(out_dir)
    templates, unpaired = load_templates(work, templates_dir, id_pattern)
    template_ids = tuple(templates)
    target_ids = tuple(targets) if targets else tuple(work.specimen_ids())
    unknown = sorted(set(target_ids) - set(work.specimen_ids()))
    if unknown:
        raise ConfigError(f"{work.root}: targets not prepared: {', '.join(unknown)}")
    spaced = sorted(sid for sid in {*template_ids, *target_ids} if any(c.isspace() for c in sid))
    if spaced:
        raise LandmarkError(
            f"{work.root}: specimen id(s) {spaced} contain a space, which the TPS and "
            "Morphologika tables cannot hold; rename their mesh files and re-run prepare"
        )
    if len(template_ids) == 1 and template_ids[0] in target_ids:
        # Leave-one-out of a single template leaves nothing to transfer from.
        logger.warning("%s is the only template: it is not landmarked from itself", template_ids[0])
        target_ids = tuple(t for t in target_ids if t != template_ids[0])
        if not target_ids:
            raise LandmarkError("the only template cannot be landmarked from itself")
    reference = templates[template_ids[0]]
    output_frame = reference.coordinate_system
    meshes = {sid: work.mesh(sid) for sid in template_ids}
    check_templates_on_meshes(templates, meshes, mesh_frame)
    source = DescriptorSource(work, model_path, device=device).check()  # a bad model fails here
    ensure_writable_folder(out_dir, "output folder (--out)")
    with folder_lock(out_dir, "output folder (--out)"):
        return _landmark_locked(
            work,
            templates,
            unpaired,
            meshes,
            target_ids,
            out_dir,
            model_path=model_path,
            source=source,
            config=config,
            templates_dir=templates_dir,
            mesh_frame=mesh_frame,
            output_frame=output_frame,
            executor=executor,
            progress=progress,
            timings=timings,
            started=started,
        )


def _too_small(work: WorkDir, ids, templates, needed: int) -> set[str]:
    """Specimens whose operators have fewer eigenpairs than the settings need (from records)."""
    small = set()
    for sid in ids:
        available = work.cache.n_eigenpairs(work.prepared_record(sid).cache_key)
        if available is not None and available < needed:
            message = (
                f"{sid}: its operators have {available} eigenpairs, the landmark settings need "
                f"{needed} (mesh too small: re-prepare it at a higher resolution, or lower "
                "zoomout_to)"
            )
            if sid in templates:
                raise LandmarkError(message)
            logger.error("%s; skipped", message)
            small.add(sid)
    return small


def _fine_vertices(work: WorkDir, specimen: str) -> np.ndarray | None:
    fine = work.fine_mesh(specimen)
    return None if fine is None else fine.vertices


def _landmark_locked(
    work,
    templates,
    unpaired,
    meshes,
    target_ids,
    out_dir,
    *,
    model_path,
    source,
    config,
    templates_dir,
    mesh_frame,
    output_frame,
    executor,
    progress,
    timings,
    started,
) -> LandmarkSummary:
    template_ids = tuple(templates)
    reference = templates[template_ids[0]]
    layout = OutputLayout(out_dir)
    move_flat_layout(out_dir)  # an older version's flat OUT: into the subfolders, then resume
    needed = max(config.n_fmap_basis, config.zoomout_to)
    too_small = _too_small(work, sorted(set(template_ids) | set(target_ids)), templates, needed)
    skipped = {sid: "too few eigenpairs for the landmark settings" for sid in too_small}
    target_ids = tuple(t for t in target_ids if t not in too_small)
    if not target_ids:
        raise LandmarkError("no target can be landmarked (see the errors above)")
    timings["load_seconds"] = time.perf_counter() - started

    # Learned descriptors: the network runs once per shape, here (on the GPU when there is
    # one), one shape at a time into the cache; workers then read them back.
    t0 = time.perf_counter()
    if model_path is not None:
        for sid in sorted(set(template_ids) | set(target_ids)):
            source.get(sid)
    timings["descriptor_seconds"] = time.perf_counter() - t0

    t0 = time.perf_counter()
    fitted = []
    for sid in template_ids:
        operators = work.operators(sid)
        fitted.append(
            Specimen(
                sid,
                operators,
                meshes[sid].vertices,
                meshes[sid].faces,
                source.get(sid, operators),
                templates[sid].to_frame(mesh_frame),
                fine_vertices=_fine_vertices(work, sid),
            )
        )
    estimator = LandmarkTransfer.from_config(config).fit(fitted)
    del fitted
    timings["fit_seconds"] = time.perf_counter() - t0

    settings_key = hashlib.sha256(
        json.dumps(
            {
                "config": {k: v for k, v in config_to_dict(config).items() if k != "n_jobs"},
                "shape_settings": config_to_dict(work.settings),
                "descriptors": source.tag,
                "mesh_frame": mesh_frame,
                "templates": {
                    sid: [
                        work.prepared_record(sid).cache_key,
                        work.prepared_record(sid).fine_mesh is not None,
                        hashlib.sha256(lm.to_frame(mesh_frame).points.tobytes()).hexdigest(),
                    ]
                    for sid, lm in templates.items()
                },
            },
            sort_keys=True,
        ).encode()
    ).hexdigest()
    job = LandmarkJob(
        estimator=estimator,
        work_dir=str(work.root),
        out_dir=str(out_dir),
        model_path=str(model_path) if model_path else None,
        descriptor_tag=source.tag,
        template_index={sid: i for i, sid in enumerate(template_ids)},
        settings_key=settings_key,
        labels=tuple(reference.labels),
        descriptions=tuple(reference.descriptions),
        mesh_frame=mesh_frame,
        output_frame=output_frame,
    )
    t0 = time.perf_counter()
    owned = executor is None
    executor = executor or make_executor(config.n_jobs)
    outcomes: dict[str, TargetOutcome] = {}
    try:
        for _, outcome in executor.map_unordered(landmark_target, target_ids, job):
            outcomes[outcome.specimen] = outcome
            if progress:
                progress(outcome.specimen)
    finally:
        if owned:
            executor.close()
    timings["predict_seconds"] = time.perf_counter() - t0
    timings["n_pairs"] = float(sum(o.n_pairs for o in outcomes.values() if not o.reused))
    reused = tuple(sorted(sid for sid, o in outcomes.items() if o.reused))
    if reused:
        logger.info("%d targets already landmarked with these settings: reused", len(reused))

    t0 = time.perf_counter()
    final = _final_pass(out_dir, target_ids, job, config)
    labels = np.asarray(reference.labels)
    flagged_landmarks = {
        sid: tuple(labels[final["landmark_flags"][i]].tolist())
        for i, sid in enumerate(target_ids)
        if final["landmark_flags"][i].any()
    }
    suspicious_named = {
        sid: tuple(labels[final["suspicious"][i]].tolist())
        for i, sid in enumerate(template_ids)
        if final["suspicious"][i].any()
    }
    flagged_specimens = tuple(sid for i, sid in enumerate(target_ids) if final["specimen_flags"][i])
    flags = {
        "flagged_specimens": list(flagged_specimens),
        "flagged_landmarks": {k: list(v) for k, v in flagged_landmarks.items()},
        "suspicious_template_landmarks": {k: list(v) for k, v in suspicious_named.items()},
        "outlier_z": config.outlier_z,
        "explanation": (
            "flagged_landmarks: spread of the template estimates is abnormal for that landmark "
            "(robust z-score across specimens); suspicious_template_landmarks: a template's "
            "landmark disagrees with the consensus on most targets (check its annotation)"
        ),
    }
    write_text_atomic(layout.flags_json, json.dumps(flags, indent=1) + "\n")
    _correspondence_picture(
        out_dir, work, source, estimator, config, template_ids, target_ids, meshes
    )
    timings["write_seconds"] = time.perf_counter() - t0
    timings["total_seconds"] = time.perf_counter() - started
    run = {
        "command": "landmark",
        "work_dir": str(work.root),
        "templates_dir": str(templates_dir),
        "descriptors": source.name,
        "descriptor_cache": source.tag,
        "config": config_to_dict(config),
        "shape_settings": config_to_dict(work.settings),
        "executor": executor.describe(),
        "mesh_frame": mesh_frame,
        "output_frame": output_frame,
        "templates": list(template_ids),
        "targets": list(target_ids),
        "reused_targets": len(reused),
        "unpaired_templates": list(unpaired),
        "skipped_targets": skipped,
        "mirrored_maps": int(sum(o.n_mirrored for o in outcomes.values())),
        "timings": timings,
    }
    write_text_atomic(layout.run_json, json.dumps(run, indent=1) + "\n")
    logger.info(
        "landmarked %d targets from %d templates in %.1f s",
        len(target_ids),
        len(template_ids),
        timings["total_seconds"],
    )
    return LandmarkSummary(
        out_dir,
        target_ids,
        template_ids,
        flagged_specimens,
        flagged_landmarks,
        suspicious_named,
        unpaired,
        timings,
        skipped,
        reused,
    )


def _final_pass(out_dir: Path, target_ids, job: LandmarkJob, config: LandmarkConfig) -> dict:
    """Tables and cross-target flags from the per-target files (one target in memory at once,
    plus the ``targets x landmarks`` arrays the tables need)."""
    n, n_landmarks = len(target_ids), len(job.labels)
    n_templates = len(job.template_index)
    points = np.empty((n, n_landmarks, 3))
    spread = np.empty((n, n_landmarks))
    template_flags = np.zeros((n, n_templates, n_landmarks), dtype=bool)
    layout = OutputLayout(out_dir)
    with atomic_path(layout.estimates, suffix=".npz") as tmp:
        estimates = np.lib.format.open_memmap(
            tmp.with_suffix(".estimates.npy"),
            mode="w+",
            dtype=np.float32,
            shape=(n, n_templates, n_landmarks, 3),
        )
        map_error = np.empty((n, n_templates), dtype=np.float32)
        mirrored = np.zeros((n, n_templates), dtype=bool)
        for i, sid in enumerate(target_ids):
            stored = _read_result(_result_path(out_dir, sid))
            if stored is None:
                raise LandmarkError(f"{_result_path(out_dir, sid)}: result missing; re-run")
            points[i] = stored["points"]
            spread[i] = stored["spread"]
            template_flags[i] = stored["template_flags"]
            estimates[i] = stored["estimates"]
            map_error[i] = stored["map_error"]
            mirrored[i] = stored["mirrored"]
        estimates.flush()
        with open(tmp, "wb") as handle:
            np.savez_compressed(
                handle,
                targets=np.asarray(target_ids),
                templates=np.asarray(tuple(job.template_index)),
                estimates=estimates,
                map_error=map_error,
                mirrored=mirrored,
            )
        del estimates
        tmp.with_suffix(".estimates.npy").unlink(missing_ok=True)
    outliers = flag_outliers(spread, config.outlier_z)
    results = {
        sid: LandmarkSet(
            points[i], job.labels, job.descriptions, coordinate_system=job.output_frame, name=sid
        )
        for i, sid in enumerate(target_ids)
    }
    write_landmark_csv(
        layout.predictions_csv,
        results,
        extra_columns={"uncertainty_mm": spread, "flagged": outliers.landmark},
    )
    write_tps(layout.tps, results)
    write_morphologika(layout.morphologika, results)
    return {
        "landmark_flags": outliers.landmark,
        "specimen_flags": outliers.specimen,
        "suspicious": suspicious_template_landmarks(template_flags),
    }


def _correspondence_picture(
    out_dir, work, source, estimator, config, template_ids, target_ids, meshes
):
    """Colour of the first template pulled to the first other target through the map (fig. 3)."""
    others = [sid for sid in target_ids if sid != template_ids[0]]
    if not others:
        return None
    from ..visualisation.render import correspondence_figure

    target, template = others[0], template_ids[0]
    operators = work.operators(target)
    mesh = work.mesh(target)
    matcher = estimator.matcher_
    seed = int(estimator.random_state)
    target_side = matcher.shape(operators, source.get(target, operators), seed)
    template_side = estimator.sides_[0].spectral
    # The same symmetric-aware correspondence as `correspond`: no swapped sides on a skull.
    dense = DenseSettings.from_config(config)
    p2p = dense_correspondence(
        matcher.fmaps([template_side], target_side)[0],
        template_side,
        meshes[template].vertices,
        target_side,
        mesh.vertices,
        estimator.size_,
        mirror=dense.mirror(mesh.vertices, seed),
        settings=dense,
    ).p2p_to_reference()
    return correspondence_figure(
        OutputLayout(out_dir).correspondence_figure,
        meshes[template].vertices,
        meshes[template].faces,
        mesh.vertices,
        mesh.faces,
        p2p,
        titles=(f"template {template}", f"target {target}"),
    )
