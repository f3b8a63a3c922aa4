"""``morphvq shape-space``: GPA + PCA of a landmark folder, as CSV tables, pictures and HTML.

The CSV files are plain comma-separated tables with a header row, so R reads them with
``read.csv("pc_scores.csv")`` and ``flagged`` comes in as a logical column.
"""

from __future__ import annotations

import csv
import html
import io
import json
import logging
from collections.abc import Mapping
from dataclasses import dataclass
from pathlib import Path

import numpy as np

from ..atomic import ensure_writable_folder, write_text_atomic
from ..errors import LandmarkError
from ..evaluation.shape_space import (
    ProcrustesFit,
    ShapePCA,
    flag_outliers,
    generalized_procrustes,
    pc_shape,
    procrustes_distances,
    shape_pca,
)
from ..io.landmarks import LandmarkSet
from ..visualisation.shape_space import (
    pc_scatter_figure,
    shape_configurations_figure,
    variance_explained_figure,
)
from .evaluate import load_predictions

__all__ = ["ShapeSpaceSummary", "shape_space_folder", "shape_space_sets", "OUTLIER_Z"]

logger = logging.getLogger(__name__)

OUTLIER_Z = 3.5  # robust z above which a Procrustes distance is flagged (Iglewicz & Hoaglin)
PC_EXTREME_SD = 2.0  # PC extremes are drawn this many standard deviations from the mean

_CSS = """body{font-family:sans-serif;margin:2em;max-width:1400px;color:#222}
table{border-collapse:collapse;margin:0.6em 0 1.4em;font-size:13px}
th,td{border:1px solid #ccc;padding:3px 7px;text-align:right}
th:first-child,td:first-child{text-align:left}th{background:#f0f0f0}
tr.flag td{background:#ffd9d9;font-weight:bold}
figure{margin:1em 0}figure img{max-width:100%;border:1px solid #ddd}
figcaption{font-size:13px;color:#555}code{background:#f4f4f4;padding:0 3px}"""


@dataclass(frozen=True)
class ShapeSpaceSummary:
    """What `shape_space_folder` computed and where it wrote it."""

    report_html: Path
    fit: ProcrustesFit
    pca: ShapePCA
    distances: np.ndarray
    flagged: np.ndarray
    files: dict[str, Path]


def _stack(sets: Mapping[str, LandmarkSet]) -> tuple[list[str], tuple[str, ...], np.ndarray]:
    """Specimens in name order with their landmarks in the first specimen's label order."""
    names = sorted(sets)
    if len(names) < 3:
        raise LandmarkError(
            f"a shape space needs landmarks of at least 3 specimens, found {len(names)}"
        )
    labels = sets[names[0]].labels
    rows = []
    for name in names:
        current = sets[name]
        if set(current.labels) != set(labels) or len(current.labels) != len(labels):
            raise LandmarkError(
                f"specimen {name}: landmark labels {list(current.labels)} differ from "
                f"{names[0]}'s {list(labels)}; GPA needs the same landmarks on every specimen"
            )
        order = [current.labels.index(label) for label in labels]
        rows.append(current.points[order])
    return names, labels, np.stack(rows)


def _csv(header: list[str], rows: list[list]) -> str:
    buffer = io.StringIO()
    writer = csv.writer(buffer, lineterminator="\n")
    writer.writerow(header)
    writer.writerows(rows)
    return buffer.getvalue()


def _number(value: float) -> str:
    return f"{value:.10g}"


def shape_space_sets(
    sets: Mapping[str, LandmarkSet],
    report_dir: str | Path,
    *,
    n_components: int | None = None,
    outlier_z: float = OUTLIER_Z,
    title: str = "Shape space",
) -> ShapeSpaceSummary:
    """GPA, PCA and outlier flags of ``sets``; write tables, pictures and ``index.html``.

    Raises
    ------
    LandmarkError
        Fewer than 3 specimens, specimens with different landmarks, or a missing landmark.
    """
    names, labels, configurations = _stack(sets)
    fit = generalized_procrustes(configurations, names)
    if not fit.converged:
        logger.warning("GPA did not converge in %d iterations", fit.n_iterations)
    pca = shape_pca(fit, n_components)
    distances = procrustes_distances(fit)
    flagged = flag_outliers(distances, outlier_z)
    report_dir = ensure_writable_folder(report_dir, "report folder")
    files: dict[str, Path] = {}

    pcs = [f"PC{i + 1}" for i in range(pca.scores.shape[1])]
    files["pc_scores"] = write_text_atomic(
        report_dir / "pc_scores.csv",
        _csv(
            ["specimen", *pcs],
            [[n, *map(_number, row)] for n, row in zip(names, pca.scores, strict=True)],
        ),
    )
    files["centroid_size"] = write_text_atomic(
        report_dir / "centroid_size.csv",
        _csv(
            ["specimen", "centroid_size"],
            [[n, _number(s)] for n, s in zip(names, fit.centroid_sizes, strict=True)],
        ),
    )
    files["procrustes_distance"] = write_text_atomic(
        report_dir / "procrustes_distance.csv",
        _csv(
            ["specimen", "distance", "flagged"],
            [
                [n, _number(d), "TRUE" if f else "FALSE"]
                for n, d, f in zip(names, distances, flagged, strict=True)
            ],
        ),
    )
    summary = {
        "n_specimens": len(names),
        "n_landmarks": len(labels),
        "landmark_labels": list(labels),
        "specimens": names,
        "gpa_iterations": fit.n_iterations,
        "gpa_converged": fit.converged,
        "variance_explained": dict(zip(pcs, pca.variance_ratio.tolist(), strict=True)),
        "outlier_robust_z": outlier_z,
        "flagged": [n for n, f in zip(names, flagged, strict=True) if f],
        "procrustes_distance_median": float(np.median(distances)),
        "mean_shape": fit.mean.tolist(),
    }
    files["json"] = write_text_atomic(
        report_dir / "shape_space.json", json.dumps(summary, indent=2) + "\n"
    )

    files["scatter"] = pc_scatter_figure(
        report_dir / "pc_scatter.png",
        pca.scores,
        names,
        flagged=flagged,
        variance_ratio=pca.variance_ratio,
    )
    files["variance"] = variance_explained_figure(
        report_dir / "variance_explained.png", pca.variance_ratio
    )
    shapes = {
        "mean": pca.mean,
        f"PC1 -{PC_EXTREME_SD:g} SD": pc_shape(pca, 0, -PC_EXTREME_SD),
        f"PC1 +{PC_EXTREME_SD:g} SD": pc_shape(pca, 0, PC_EXTREME_SD),
    }
    files["shapes"] = shape_configurations_figure(
        report_dir / "pc1_shapes.png", shapes, labels=labels
    )
    files["html"] = write_text_atomic(
        report_dir / "index.html",
        _html(title, names, fit, pca, distances, flagged, outlier_z),
    )
    logger.info(
        "shape space of %d specimens: PC1 %.1f%%, %d flagged",
        len(names),
        100 * pca.variance_ratio[0],
        int(flagged.sum()),
    )
    return ShapeSpaceSummary(files["html"], fit, pca, distances, flagged, files)


def shape_space_folder(
    out_dir: str | Path,
    report_dir: str | Path,
    *,
    n_components: int | None = None,
    outlier_z: float = OUTLIER_Z,
) -> ShapeSpaceSummary:
    """Shape space of the landmarks in a ``morphvq landmark`` output folder.

    The landmarks are read as `~morphvq.workflow.evaluate.load_predictions` reads them: the
    ``mrk/`` subfolder (a ``morphvq semilandmarks`` output folder has one too), else the flat
    ``.mrk.json`` files of an older output folder, else any plain folder of landmark files.

    Raises
    ------
    LandmarkError
        No landmark files in ``out_dir``, or the sets cannot be superimposed (see
        `shape_space_sets`).
    """
    out_dir = Path(out_dir)
    if not out_dir.is_dir():
        raise LandmarkError(f"{out_dir}: no such folder of landmark files")
    sets = load_predictions(out_dir)
    if not sets:
        raise LandmarkError(f"{out_dir}: no .mrk.json or .fcsv landmark files found")
    return shape_space_sets(
        sets,
        report_dir,
        n_components=n_components,
        outlier_z=outlier_z,
        title=f"Shape space of {out_dir.name}",
    )


def _html(title, names, fit, pca, distances, flagged, outlier_z) -> str:
    def table(header, rows, row_flags=None):
        row_flags = row_flags or [False] * len(rows)
        out = ["<table><tr>" + "".join(f"<th>{html.escape(h)}</th>" for h in header) + "</tr>"]
        for row, bad in zip(rows, row_flags, strict=True):
            cells = "".join(f"<td>{html.escape(str(c))}</td>" for c in row)
            out.append(f'<tr class="flag">{cells}</tr>' if bad else f"<tr>{cells}</tr>")
        return "\n".join(out + ["</table>"])

    def figure(src, caption):
        return (
            f'<figure><img src="{src}" alt="{html.escape(caption)}">'
            f"<figcaption>{html.escape(caption)}</figcaption></figure>"
        )

    n_show = min(5, pca.scores.shape[1])
    n_flagged = int(flagged.sum())
    parts = [
        f"<!DOCTYPE html><html><head><meta charset='utf-8'><title>{html.escape(title)}</title>",
        f"<style>{_CSS}</style></head><body><h1>{html.escape(title)}</h1>",
        f"<p>{len(names)} specimens, {fit.mean.shape[0]} landmarks; generalized Procrustes "
        f"analysis with scaling ({fit.n_iterations} iterations), PCA of the aligned "
        "coordinates. Tables: <a href='pc_scores.csv'>pc_scores.csv</a>, "
        "<a href='centroid_size.csv'>centroid_size.csv</a>, "
        "<a href='procrustes_distance.csv'>procrustes_distance.csv</a>; in R: "
        '<code>read.csv("pc_scores.csv")</code>.</p>',
        f"<p>{n_flagged} specimen(s) flagged: Procrustes distance to the mean with a robust "
        f"z (median, MAD) above {outlier_z:g}; check their landmarks first.</p>",
        figure("pc_scatter.png", "PC1 against PC2, flagged specimens in red"),
        figure("variance_explained.png", "Share of shape variance per principal component"),
        figure(
            "pc1_shapes.png",
            f"Mean shape (black) and PC1 at -/+{PC_EXTREME_SD:g} SD, three orthographic views",
        ),
        "<h2>Variance explained</h2>",
        table(
            ["component", "variance", "% of total"],
            [
                [f"PC{i + 1}", f"{v:.3g}", f"{100 * r:.1f}"]
                for i, (v, r) in enumerate(zip(pca.variance, pca.variance_ratio, strict=True))
            ],
        ),
        "<h2>Specimens</h2>",
        table(
            ["specimen", "centroid size", "Procrustes distance", "flagged"]
            + [f"PC{i + 1}" for i in range(n_show)],
            [
                [n, f"{s:.4g}", f"{d:.4f}", "yes" if f else ""]
                + [f"{x:.4f}" for x in scores[:n_show]]
                for n, s, d, f, scores in zip(
                    names, fit.centroid_sizes, distances, flagged, pca.scores, strict=True
                )
            ],
            flagged.tolist(),
        ),
        "</body></html>\n",
    ]
    return "\n".join(parts)
