"""``morphvq evaluate``: predictions vs ground truth (and another method), as a report."""

from __future__ import annotations

import logging
from dataclasses import dataclass
from pathlib import Path

import numpy as np

from ..errors import LandmarkError
from ..evaluation.loading import load_landmark_folder
from ..evaluation.metrics import EvaluationResult, evaluate_sets
from ..evaluation.report import write_report
from ..io.landmark_tables import read_landmark_csv_columns
from ..io.landmarks import LandmarkSet, read_landmarks
from ..io.meshes import read_mesh
from ..io.specimens import find_meshes
from .layout import PREDICTIONS_CSV, OutputLayout, prediction_files

__all__ = ["EvaluationSummary", "evaluate_folder", "load_predictions", "PREDICTIONS_CSV"]

logger = logging.getLogger(__name__)


@dataclass(frozen=True)
class EvaluationSummary:
    report_html: Path
    results: dict[str, EvaluationResult]


def load_predictions(out_dir: str | Path) -> dict[str, LandmarkSet]:
    """Predicted landmarks of a ``morphvq landmark`` output folder, keyed by specimen id.

    The folder holds each specimen twice, ``mrk/<id>.mrk.json`` and ``fcsv/<id>.fcsv``
    (:mod:`morphvq.workflow.layout`); the markups JSON is read (``fcsv/`` when there is no
    ``mrk/``). A ``morphvq semilandmarks`` folder (``mrk/``) works the same way. Older morphvq
    versions wrote ``<id>.mrk.json`` flat into the folder, and those are read too; a plain
    folder of ``.fcsv``/``.mrk.json`` files (another tool's, e.g. MALPACA's) is read with the
    usual specimen-id rules (:func:`~morphvq.evaluation.loading.load_landmark_folder`).
    """
    files = prediction_files(out_dir)
    if files is None:
        return load_landmark_folder(out_dir)
    return {sid: read_landmarks(path, name=sid) for sid, path in files.items()}


def _uncertainty(out_dir: Path) -> tuple[dict, dict]:
    table = OutputLayout(out_dir).find_table(PREDICTIONS_CSV)
    if table is None:
        return {}, {}
    from ..io.landmark_tables import read_landmark_csv

    columns = read_landmark_csv_columns(table)
    order = list(read_landmark_csv(table))
    uncertainty, flags = {}, {}
    for row, specimen in enumerate(order):
        if "uncertainty_mm" in columns:
            uncertainty[specimen] = columns["uncertainty_mm"][row]
        if "flagged" in columns:
            flags[specimen] = columns["flagged"][row]
    return uncertainty, flags


def evaluate_folder(
    out_dir: str | Path,
    truth_dir: str | Path,
    report_dir: str | Path,
    *,
    compare_dir: str | Path | None = None,
    compare_name: str = "MALPACA",
    method_name: str = "morphvq",
    mesh_dir: str | Path | None = None,
    extra_pictures: dict[str, Path] | None = None,
    shape_space: bool = True,
) -> EvaluationSummary:
    """Score ``out_dir`` against ``truth_dir`` and write the report into ``report_dir``.

    Pictures: per-landmark boxplots always; a landmark overlay (truth, ours, other) and an
    uncertainty picture on the median-error specimen when its mesh is found in ``mesh_dir``
    (a folder of meshes or a prepared work directory's ``meshes/``); a correspondence picture
    when the landmark step left one in ``out_dir/figures``. With ``shape_space`` and at least
    3 predicted specimens, the shape space of the predictions (GPA + PCA, `shape_space_folder`)
    goes into ``report_dir/shape_space/``, linked from the report and its PC scatter shown.
    Predictions are read with `load_predictions`; uncertainty and flags come from
    ``out_dir/tables/landmarks.csv`` (``out_dir/landmarks.csv`` in an older flat folder).
    """
    out_dir, report_dir = Path(out_dir), Path(report_dir)
    truth = load_landmark_folder(truth_dir)
    predictions = load_predictions(out_dir)
    results = {method_name: evaluate_sets(predictions, truth, method=method_name)}
    other = None
    if compare_dir is not None:
        other = load_predictions(compare_dir)
        results[compare_name] = evaluate_sets(other, truth, method=compare_name)
    uncertainty, flags = _uncertainty(out_dir)

    from ..visualisation.boxplots import landmark_boxplot_figure
    from ..visualisation.overlay import landmark_overlay_figure, uncertainty_figure

    figures = report_dir / "figures"
    pictures: dict[str, Path] = {
        "Per-landmark RMSE (paper figures 4-7)": landmark_boxplot_figure(
            figures / "boxplot_rmse.png", results
        )
    }
    ours = results[method_name]
    if ours.n_specimens and mesh_dir is not None:
        meshes = find_meshes(mesh_dir)
        per_specimen = ours.per_specimen_mm
        order = np.argsort(per_specimen)
        specimen = ours.specimen_ids[int(order[len(order) // 2])]
        if specimen in meshes:
            mesh = read_mesh(meshes[specimen])
            frame = truth[specimen].coordinate_system
            truth_points = truth[specimen].points
            ours_points = predictions[specimen].to_frame(frame).points
            other_points = (
                other[specimen].to_frame(frame).points if other and specimen in other else None
            )
            pictures[f"Landmarks on {specimen} (median error specimen; paper figure 8)"] = (
                landmark_overlay_figure(
                    figures / f"overlay_{specimen}.png",
                    mesh.vertices,
                    mesh.faces,
                    truth_points,
                    ours_points,
                    other_points,
                    labels=list(truth[specimen].labels),
                    names=("ground truth", method_name, compare_name),
                    title=f"{specimen}: ground truth vs {method_name}"
                    + (f" vs {compare_name}" if other_points is not None else ""),
                )
            )
            if specimen in uncertainty:
                pictures[f"Uncertainty of each landmark on {specimen}"] = uncertainty_figure(
                    figures / f"uncertainty_{specimen}.png",
                    mesh.vertices,
                    mesh.faces,
                    ours_points,
                    uncertainty[specimen],
                    labels=list(truth[specimen].labels),
                    flagged=flags.get(specimen),
                )
        else:
            logger.warning("no mesh for %s in %s: overlay picture skipped", specimen, mesh_dir)
    correspondence = OutputLayout(out_dir).correspondence_figure
    if correspondence.exists():
        pictures["Colour transferred through the map (paper figure 3)"] = correspondence
    pictures.update(extra_pictures or {})
    if not ours.n_specimens:
        raise LandmarkError(f"{out_dir}: no predicted specimen has ground truth in {truth_dir}")
    space = _shape_space(out_dir, report_dir, len(predictions)) if shape_space else None
    if space is not None:
        pictures["Shape space of the predicted landmarks: PC1 against PC2"] = space.files["scatter"]
    html = write_report(
        report_dir,
        results,
        uncertainty=uncertainty or None,
        flags=flags or None,
        pictures=pictures,
    )
    if space is not None:
        _link_shape_space(report_dir, space)
    return EvaluationSummary(html, results)


SHAPE_SPACE_DIR = "shape_space"


def _shape_space(out_dir: Path, report_dir: Path, n_specimens: int):
    """The shape space of the predictions in ``report_dir/shape_space``, or None (logged)."""
    if n_specimens < 3:
        logger.info(
            "shape space skipped: %d predicted specimen(s), GPA needs at least 3", n_specimens
        )
        return None
    from .shape_space import shape_space_folder

    try:
        return shape_space_folder(out_dir, report_dir / SHAPE_SPACE_DIR)
    except LandmarkError as error:
        logger.warning("shape space skipped: %s", error)
        return None


def _link_shape_space(report_dir: Path, space) -> None:
    """Add a link to the shape-space page at the top of ``report.html`` and ``report.md``."""
    from ..atomic import write_text_atomic

    flagged = [n for n, bad in zip(space.fit.names, space.flagged, strict=True) if bad]
    note = f"{len(space.distances)} specimens, PC1 {100 * space.pca.variance_ratio[0]:.1f}%" + (
        f"; flagged: {', '.join(flagged)}" if flagged else ""
    )
    target = f"{SHAPE_SPACE_DIR}/index.html"
    page = report_dir / "report.html"
    text = page.read_text(encoding="utf-8")
    link = f'<p><a href="{target}">Shape space (GPA + PCA) of the predictions</a> ({note})</p>'
    heading_end = text.find("</h1>")
    at = heading_end + len("</h1>") if heading_end >= 0 else text.rfind("</body>")
    if at >= 0:
        write_text_atomic(page, text[:at] + "\n" + link + text[at:])
    markdown = report_dir / "report.md"
    if markdown.exists():
        lines = markdown.read_text(encoding="utf-8").splitlines()
        entry = f"[Shape space (GPA + PCA) of the predictions]({target}) ({note})"
        lines[1:1] = ["", entry]
        write_text_atomic(markdown, "\n".join(lines) + "\n")
