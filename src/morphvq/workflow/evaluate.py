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

__all__ = ["EvaluationSummary", "evaluate_folder", "load_predictions", "PREDICTIONS_CSV"]

logger = logging.getLogger(__name__)

PREDICTIONS_CSV = "landmarks.csv"


@dataclass(frozen=True)
class EvaluationSummary:
    report_html: Path
    results: dict[str, EvaluationResult]


def load_predictions(out_dir: str | Path) -> dict[str, LandmarkSet]:
    """Predicted landmarks of a ``morphvq landmark`` output folder, keyed by specimen id.

    The folder holds each specimen twice (``.mrk.json`` and ``.fcsv``); the markups JSON is
    read, and a folder of only ``.fcsv`` files (another tool's) works too.
    """
    out_dir = Path(out_dir)
    files = sorted(out_dir.glob("*.mrk.json"))
    if not files:
        return load_landmark_folder(out_dir)
    return {
        p.name[: -len(".mrk.json")]: read_landmarks(p, name=p.name[: -len(".mrk.json")])
        for p in files
    }


def _uncertainty(out_dir: Path) -> tuple[dict, dict]:
    table = out_dir / PREDICTIONS_CSV
    if not table.exists():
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
) -> EvaluationSummary:
    """Score ``out_dir`` against ``truth_dir`` and write the report into ``report_dir``.

    Pictures: per-landmark boxplots always; a landmark overlay (truth, ours, other) and an
    uncertainty picture on the median-error specimen when its mesh is found in ``mesh_dir``
    (a folder of meshes or a prepared work directory's ``meshes/``); a correspondence picture
    when the landmark step left one in ``out_dir/figures``.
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
    correspondence = out_dir / "figures" / "correspondence.png"
    if correspondence.exists():
        pictures["Colour transferred through the map (paper figure 3)"] = correspondence
    pictures.update(extra_pictures or {})
    if not ours.n_specimens:
        raise LandmarkError(f"{out_dir}: no predicted specimen has ground truth in {truth_dir}")
    html = write_report(
        report_dir,
        results,
        uncertainty=uncertainty or None,
        flags=flags or None,
        pictures=pictures,
    )
    return EvaluationSummary(html, results)
