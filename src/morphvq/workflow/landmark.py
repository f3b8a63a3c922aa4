"""``morphvq landmark``: landmarks for every prepared specimen from the landmarked templates.

Templates that are also targets are landmarked from all the *other* templates
(leave-one-out), so their predictions can be checked against their own ground truth.
"""

from __future__ import annotations

import dataclasses
import json
import logging
import os
import time
from collections.abc import Sequence
from dataclasses import dataclass
from pathlib import Path

import numpy as np

from ..atomic import atomic_path, ensure_writable_folder, write_text_atomic
from ..config import LandmarkConfig, config_to_dict
from ..errors import ConfigError, LandmarkError
from ..io.landmark_tables import write_landmark_csv, write_morphologika, write_tps
from ..io.landmarks import LandmarkSet, read_landmarks, write_fcsv, write_mrk_json
from ..io.specimens import find_landmark_files
from ..matching.combine import flag_outliers, suspicious_template_landmarks
from ..matching.estimator import LandmarkTransfer
from .descriptors import DescriptorSource
from .evaluate import PREDICTIONS_CSV
from .workdir import WorkDir

__all__ = ["LandmarkSummary", "check_templates_on_meshes", "landmark_workdir", "load_templates"]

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


def load_templates(
    work: WorkDir, templates_dir: str | Path, id_pattern: str | None = None
) -> tuple[dict[str, LandmarkSet], tuple[str, ...]]:
    """Template landmark sets that pair with a prepared specimen, and the ids that do not.

    Raises
    ------
    LandmarkError
        No template pairs with a prepared mesh, or templates disagree in count or frame.
    """
    files = find_landmark_files(templates_dir, pattern=id_pattern)
    prepared = set(work.specimen_ids())
    unpaired = tuple(sorted(set(files) - prepared))
    for specimen in unpaired:
        logger.warning(
            "template %s has no prepared mesh in %s; ignored", files[specimen], work.root
        )
    templates = {sid: read_landmarks(files[sid], name=sid) for sid in sorted(set(files) & prepared)}
    if not templates:
        raise LandmarkError(
            f"{templates_dir}: no landmark file pairs with a prepared specimen of {work.root} "
            "(ids are file stems minus suffixes like _Landmarks_GT; see --id-pattern)"
        )
    counts = {sid: len(lm) for sid, lm in templates.items()}
    if len(set(counts.values())) != 1:
        common = max(set(counts.values()), key=list(counts.values()).count)
        odd = {sid: n for sid, n in counts.items() if n != common}
        raise LandmarkError(
            f"templates must share one landmark count ({common}); these differ: {odd}"
        )
    frames = {lm.coordinate_system for lm in templates.values()}
    if len(frames) != 1:
        logger.info("templates mix %s; outputs use LPS", sorted(frames))
    return templates, unpaired


# A template whose landmarks lie further than this (fraction of its size, the square root of
# its surface area) from its own prepared mesh is in another unit, frame or specimen. Expert
# landmarks lie about 0.005 (mandibles, median) and 0.002 (skulls) of the size off the surface.
_OFF_MESH_MEDIAN = 0.03
_OFF_MESH_SINGLE = 0.1


def check_templates_on_meshes(
    templates: dict[str, LandmarkSet], meshes: dict, mesh_frame: str = "LPS"
) -> None:
    """Fail before any work when a template's landmarks are not on its own mesh.

    Raises
    ------
    LandmarkError
        Naming the file and the likely cause: another unit (the landmark cloud is about 1000
        times larger or smaller than the mesh), another frame (RAS vs LPS), or a landmark on a
        part that ``prepare`` removed.
    """
    from scipy.spatial import cKDTree

    from ..geometry.mesh_check import specimen_size

    for sid, landmarks in templates.items():
        mesh = meshes[sid]
        where = landmarks.source or sid
        size = specimen_size(mesh.vertices, mesh.faces)
        tree = cKDTree(mesh.vertices)
        points = landmarks.to_frame(mesh_frame).points
        distance, _ = tree.query(points)
        relative = distance / size
        if np.median(relative) > _OFF_MESH_MEDIAN:
            ratio = np.ptp(points, axis=0).max() / max(np.ptp(mesh.vertices, axis=0).max(), 1e-300)
            other = "RAS" if mesh_frame == "LPS" else "LPS"
            flipped = np.median(tree.query(points * np.array([-1.0, -1.0, 1.0]))[0]) / size
            if ratio > 30 or ratio < 1 / 30:
                cause = (
                    f"the landmarks span {ratio:.3g} times the mesh's extent: they are in "
                    "another unit (e.g. mm vs m or um); convert one of them"
                )
            elif flipped <= _OFF_MESH_MEDIAN:
                cause = (
                    f"with x and y negated they fit: the file says {landmarks.coordinate_system} "
                    f"but is really in {other}; fix its coordinate system"
                )
            else:
                cause = "they belong to another specimen or frame; check the pairing and export"
            raise LandmarkError(
                f"{where}: landmarks lie a median {np.median(distance):.3g} from the prepared "
                f"mesh of {sid} ({np.median(relative):.1%} of its size); {cause}"
            )
        far = np.flatnonzero(relative > _OFF_MESH_SINGLE)
        if far.size:
            names = ", ".join(str(landmarks.labels[i]) for i in far[:5])
            raise LandmarkError(
                f"{where}: landmark(s) {names} lie {distance[far].max():.3g} from the prepared "
                f"mesh of {sid}; they were on a part that prepare removed (see "
                "prepare_report.csv: lower min_component_fraction) or are misplaced"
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
) -> LandmarkSummary:
    """Place the templates' landmarks on every target and write all outputs to ``out_dir``.

    Parameters
    ----------
    work_dir : path
        Prepared by ``morphvq prepare``.
    templates_dir : path
        Landmark files (.fcsv / .mrk.json) of some prepared specimens.
    out_dir : path
    model_path : path, optional
        Trained model; None uses the untrained WKS baseline descriptors.
    config : LandmarkConfig
    targets : sequence of str, optional
        Specimens to landmark (default: every prepared one, templates included).
    mesh_frame : {"LPS", "RAS"}
        Frame of the mesh coordinates (Slicer exports LPS); templates are converted into it
        and the outputs back into the templates' own frame.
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
    ensure_writable_folder(out_dir, "output folder (--out)")

    source = DescriptorSource(work, model_path, device=device)
    ids = sorted(set(template_ids) | set(target_ids))
    operators = {sid: work.operators(sid) for sid in ids}
    meshes.update({sid: work.mesh(sid) for sid in ids if sid not in meshes})
    needed = max(config.n_fmap_basis, config.zoomout_to)
    too_small = {sid for sid in ids if operators[sid].evecs.shape[1] < needed}
    for sid in sorted(too_small):
        message = (
            f"{sid}: its operators have {operators[sid].evecs.shape[1]} eigenpairs, the landmark "
            f"settings need {needed} (mesh too small: re-prepare it at a higher resolution, or "
            "lower zoomout_to)"
        )
        if sid in templates:
            raise LandmarkError(message)
        logger.error("%s; skipped", message)
    skipped = {sid: "too few eigenpairs for the landmark settings" for sid in too_small}
    target_ids = tuple(t for t in target_ids if t not in too_small)
    if not target_ids:
        raise LandmarkError("no target can be landmarked (see the errors above)")
    timings["load_seconds"] = time.perf_counter() - started
    t0 = time.perf_counter()
    descriptors = {sid: source.get(sid, operators[sid]) for sid in ids}
    timings["descriptor_seconds"] = time.perf_counter() - t0

    t0 = time.perf_counter()
    estimator = LandmarkTransfer.from_config(config).fit(
        [operators[sid] for sid in template_ids],
        [meshes[sid].vertices for sid in template_ids],
        [meshes[sid].faces for sid in template_ids],
        [templates[sid].to_frame(mesh_frame) for sid in template_ids],
        [descriptors[sid] for sid in template_ids],
    )
    timings["fit_seconds"] = time.perf_counter() - t0
    t0 = time.perf_counter()
    index = {sid: i for i, sid in enumerate(template_ids)}
    jobs = [
        (operators[sid], meshes[sid].vertices, meshes[sid].faces, descriptors[sid], index.get(sid))
        for sid in target_ids
    ]
    n_jobs = config.n_jobs or os.cpu_count() or 1
    predictions = estimator.predict_many(jobs, n_jobs=n_jobs)
    timings["predict_seconds"] = time.perf_counter() - t0
    timings["n_pairs"] = float(sum(int(np.isfinite(p.map_error).sum()) for p in predictions))

    spread = np.stack([p.spread_mm for p in predictions])
    outliers = flag_outliers(spread, config.outlier_z)
    template_flags = np.stack([p.template_flags for p in predictions])
    suspicious = suspicious_template_landmarks(template_flags)
    labels = reference.labels

    results: dict[str, LandmarkSet] = {}
    for sid, prediction in zip(target_ids, predictions, strict=True):
        points = LandmarkSet(
            prediction.points_mm,
            labels,
            reference.descriptions,
            coordinate_system=mesh_frame,
            name=sid,
        ).to_frame(output_frame)
        results[sid] = points
    t0 = time.perf_counter()
    _write_outputs(out_dir, results, spread, outliers.landmark, predictions, target_ids)
    flagged_landmarks = {
        sid: tuple(np.asarray(labels)[outliers.landmark[i]].tolist())
        for i, sid in enumerate(target_ids)
        if outliers.landmark[i].any()
    }
    suspicious_named = {
        sid: tuple(np.asarray(labels)[suspicious[i]].tolist())
        for i, sid in enumerate(template_ids)
        if suspicious[i].any()
    }
    flagged_specimens = tuple(sid for i, sid in enumerate(target_ids) if outliers.specimen[i])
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
    write_text_atomic(out_dir / "flags.json", json.dumps(flags, indent=1) + "\n")
    _correspondence_picture(
        out_dir, estimator, template_ids, target_ids, operators, meshes, descriptors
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
        "mesh_frame": mesh_frame,
        "output_frame": output_frame,
        "templates": list(template_ids),
        "targets": list(target_ids),
        "unpaired_templates": list(unpaired),
        "skipped_targets": skipped,
        "mirrored_maps": int(sum(int(np.sum(p.mirrored)) for p in predictions)),
        "timings": timings,
    }
    write_text_atomic(out_dir / "run.json", json.dumps(run, indent=1) + "\n")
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
    )


def _write_outputs(out_dir, results, spread, landmark_flags, predictions, target_ids) -> None:
    out_dir.mkdir(parents=True, exist_ok=True)
    for sid, points in results.items():
        write_mrk_json(out_dir / f"{sid}.mrk.json", points)
        write_fcsv(out_dir / f"{sid}.fcsv", points)
    write_landmark_csv(
        out_dir / PREDICTIONS_CSV,
        results,
        extra_columns={"uncertainty_mm": spread, "flagged": landmark_flags},
    )
    write_tps(out_dir / "landmarks.tps", results)
    write_morphologika(out_dir / "landmarks_morphologika.txt", results)
    with atomic_path(out_dir / "estimates.npz", suffix=".npz") as tmp:
        with open(tmp, "wb") as handle:
            np.savez_compressed(
                handle,
                targets=np.asarray(target_ids),
                templates=np.asarray(predictions[0].template_names),
                estimates=np.stack([p.estimates for p in predictions]).astype(np.float32),
                map_error=np.stack([p.map_error for p in predictions]).astype(np.float32),
                mirrored=np.stack([p.mirrored for p in predictions]),
            )


def _correspondence_picture(
    out_dir, estimator, template_ids, target_ids, operators, meshes, descriptors
):
    """Colour of the first template pulled to the first other target through the map (fig. 3)."""
    others = [sid for sid in target_ids if sid != template_ids[0]]
    if not others:
        return None
    from ..visualisation.render import correspondence_figure

    target = others[0]
    _, p2p = estimator.dense_maps(0, operators[target], descriptors[target])
    template = template_ids[0]
    return correspondence_figure(
        out_dir / "figures" / "correspondence.png",
        meshes[template].vertices,
        meshes[template].faces,
        meshes[target].vertices,
        meshes[target].faces,
        p2p,
        titles=(f"template {template}", f"target {target}"),
    )
