"""Templates for ``morphvq landmark``: read, paired with prepared meshes, checked before work.

A template in another unit, frame or specimen would give landmarks far off every target with
no error; these checks refuse it in well under a second, naming the file and the likely cause.
"""

from __future__ import annotations

import logging
from pathlib import Path

import numpy as np

from ..errors import LandmarkError
from ..io.landmarks import LandmarkSet, read_landmarks
from ..io.specimens import find_landmark_files
from .workdir import WorkDir

__all__ = ["check_templates_on_meshes", "load_templates"]

logger = logging.getLogger(__name__)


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
        odd = ", ".join(f"{files[sid]} ({n})" for sid, n in counts.items() if n != common)
        raise LandmarkError(
            f"templates must share one landmark count: most have {common}, these differ: "
            f"{odd}; add the missing landmarks or remove those files from {templates_dir}"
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
            other = "RAS" if landmarks.coordinate_system == "LPS" else "LPS"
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
