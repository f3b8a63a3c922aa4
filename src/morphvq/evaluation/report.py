"""One evaluation report: Table 1, per-specimen errors, uncertainty, flags and pictures.

The same content is written as Markdown (``report.md``) and as a self-contained HTML page
(``report.html``, inline CSS, images referenced by relative path), next to the machine-readable
``metrics.json`` and CSV tables. Every file is written atomically.
"""

from __future__ import annotations

import csv
import html
import io
import json
import logging
import math
import os
from collections.abc import Collection, Mapping
from pathlib import Path

import numpy as np

from ..atomic import write_bytes_atomic, write_text_atomic
from ..errors import LandmarkError
from .metrics import EvaluationResult, MethodComparison, compare_methods, display_label

__all__ = ["write_report"]

logger = logging.getLogger(__name__)

_FLAG = "\u2691"
_CSS = """body{font-family:sans-serif;margin:2em;max-width:1400px;color:#222}
table{border-collapse:collapse;margin:0.6em 0 1.4em;font-size:13px}
th,td{border:1px solid #ccc;padding:3px 7px;text-align:right}
th:first-child,td:first-child{text-align:left}th{background:#f0f0f0}
td.flag{background:#ffd9d9;font-weight:bold}tr.flag td:first-child{color:#b00000}
figure{margin:1em 0}figure img{max-width:100%;border:1px solid #ddd}
figcaption{font-size:13px;color:#555}code{background:#f4f4f4;padding:0 3px}"""


def _fmt(value: float, decimals: int) -> str:
    return f"{value:.{decimals}f}" if math.isfinite(value) else "n/a"


def _flag_masks(
    flags: Mapping[str, Collection] | None,
    uncertainty: Mapping[str, np.ndarray],
    threshold_mm: float | None,
    labels: tuple[str, ...],
) -> dict[str, np.ndarray]:
    """Per specimen, a (n_landmarks,) bool mask of flagged landmarks (only specimens with any)."""
    n = len(labels)
    masks: dict[str, np.ndarray] = {}
    for sid, value in (flags or {}).items():
        array = np.asarray(list(value) if not isinstance(value, np.ndarray) else value)
        if array.dtype == bool:
            if array.shape != (n,):
                raise LandmarkError(f"flags[{sid!r}] must be ({n},) bool, got {array.shape}")
            mask = array.copy()
        else:
            wanted = {str(x) for x in array.tolist()}
            unknown = wanted - set(labels)
            if unknown:
                raise LandmarkError(
                    f"flags[{sid!r}] names unknown landmark label(s) {sorted(unknown)}; "
                    f"labels are {list(labels)}"
                )
            mask = np.array([label in wanted for label in labels], dtype=bool)
        masks[sid] = mask
    if threshold_mm is not None:
        for sid, spread in uncertainty.items():
            above = np.nan_to_num(spread, nan=np.inf) > threshold_mm
            masks[sid] = masks.get(sid, np.zeros(n, dtype=bool)) | above
    return {sid: mask for sid, mask in sorted(masks.items()) if mask.any()}


def _check_uncertainty(
    uncertainty: Mapping[str, np.ndarray] | None, n_landmarks: int
) -> dict[str, np.ndarray]:
    checked = {}
    for sid, spread in sorted((uncertainty or {}).items()):
        spread = np.asarray(spread, dtype=np.float64)
        if spread.shape != (n_landmarks,):
            raise LandmarkError(
                f"uncertainty[{sid!r}] must hold one spread per landmark ({n_landmarks},), "
                f"got shape {spread.shape}"
            )
        checked[sid] = spread
    return checked


class _Doc:
    """Builds the Markdown and HTML versions of the report side by side."""

    def __init__(self, title: str) -> None:
        self.md = [f"# {title}", ""]
        self.html = [f"<h1>{html.escape(title)}</h1>"]

    def heading(self, text: str) -> None:
        self.md += [f"## {text}", ""]
        self.html.append(f"<h2>{html.escape(text)}</h2>")

    def para(self, text: str) -> None:
        self.md += [text, ""]
        self.html.append(f"<p>{html.escape(text)}</p>")

    def table(self, header: list[str], rows: list[list[str]], flagged=None, row_flags=None):
        """``flagged[i][j]`` marks cell (i, j); ``row_flags[i]`` marks a whole row."""
        flagged = flagged or [[False] * len(header) for _ in rows]
        row_flags = row_flags or [False] * len(rows)
        self.md.append("| " + " | ".join(header) + " |")
        self.md.append("| " + " | ".join(["---"] + ["---:"] * (len(header) - 1)) + " |")
        out = ["<table><tr>" + "".join(f"<th>{html.escape(h)}</th>" for h in header) + "</tr>"]
        for row, marks, whole in zip(rows, flagged, row_flags, strict=True):
            md_cells = [f"{c} {_FLAG}" if m else c for c, m in zip(row, marks, strict=True)]
            if whole:
                md_cells[0] = f"{_FLAG} {md_cells[0]}"
            self.md.append("| " + " | ".join(md_cells) + " |")
            cells = "".join(
                f'<td class="flag">{html.escape(c)}</td>' if m else f"<td>{html.escape(c)}</td>"
                for c, m in zip(row, marks, strict=True)
            )
            out.append(f'<tr class="flag">{cells}</tr>' if whole else f"<tr>{cells}</tr>")
        out.append("</table>")
        self.md.append("")
        self.html.append("\n".join(out))

    def image(self, relative: str, caption: str) -> None:
        self.md += [f"![{caption}]({relative})", "", f"*{caption}*", ""]
        self.html.append(
            f'<figure><img src="{html.escape(relative)}" alt="{html.escape(caption)}">'
            f"<figcaption>{html.escape(caption)}</figcaption></figure>"
        )

    def render_html(self, title: str) -> str:
        body = "\n".join(self.html)
        return (
            f'<!DOCTYPE html>\n<html lang="en"><head><meta charset="utf-8">'
            f"<title>{html.escape(title)}</title><style>{_CSS}</style></head>\n"
            f"<body>\n{body}\n</body></html>\n"
        )


def _csv_text(header: list[str], rows: list[list]) -> str:
    buffer = io.StringIO()
    writer = csv.writer(buffer, lineterminator="\n")
    writer.writerow(header)
    writer.writerows(rows)
    return buffer.getvalue()


def _place_picture(report_dir: Path, picture: Path) -> str:
    """Relative path of ``picture`` from the report; pictures elsewhere are copied in."""
    picture = Path(picture)
    if not picture.is_file():
        raise FileNotFoundError(f"report picture {picture} does not exist; render it first")
    try:
        return picture.resolve().relative_to(report_dir.resolve()).as_posix()
    except ValueError:
        destination = report_dir / "figures" / picture.name
        write_bytes_atomic(destination, picture.read_bytes())
        return destination.relative_to(report_dir).as_posix()


def write_report(
    report_dir: str | os.PathLike,
    results: Mapping[str, EvaluationResult],
    *,
    uncertainty: Mapping[str, np.ndarray] | None = None,
    flags: Mapping[str, Collection] | None = None,
    uncertainty_threshold_mm: float | None = None,
    pictures: Mapping[str, str | os.PathLike] | None = None,
    title: str = "morphvq landmark evaluation",
    decimals: int = 3,
) -> Path:
    """Write the evaluation report (Markdown, HTML, JSON, CSV) into ``report_dir``.

    Parameters
    ----------
    report_dir : path-like
        Created if needed. Receives ``report.md``, ``report.html``, ``metrics.json``,
        ``per_specimen_rmse.csv`` and, with uncertainty, ``uncertainty.csv``.
    results : mapping of str to EvaluationResult
        Methods keyed by display name; the first is the method ``uncertainty`` belongs to.
        Table 1 compares them on their common specimens.
    uncertainty : mapping of str to (n_landmarks,) float64, optional
        Per specimen, the spread in mm of each landmark estimate. Specimens without ground
        truth (new, unlabelled ones) are listed too.
    flags : mapping of str to collection, optional
        Per specimen, flagged landmarks: a (n_landmarks,) bool mask or a collection of labels.
    uncertainty_threshold_mm : float, optional
        Also flag every landmark whose spread exceeds this or is not finite (unknown).
    pictures : mapping of str to path-like, optional
        Caption to PNG; images outside ``report_dir`` are copied into ``report_dir/figures``.
    title : str
    decimals : int
        Digits shown in tables (JSON and CSV keep full precision).

    Returns
    -------
    Path
        The ``report.html`` written.

    Raises
    ------
    LandmarkError
        If ``results`` is empty or the methods share no specimen, or uncertainty / flags do
        not match the landmarks.
    FileNotFoundError
        If a picture does not exist.
    """
    report_dir = Path(report_dir)
    report_dir.mkdir(parents=True, exist_ok=True)
    comparison: MethodComparison = compare_methods(results)
    labels = comparison.landmark_labels
    shown = [display_label(label) for label in labels]
    spreads = _check_uncertainty(uncertainty, len(labels))
    masks = _flag_masks(flags, spreads, uncertainty_threshold_mm, labels)
    first = next(iter(results))
    doc = _Doc(title)

    doc.heading("RMSE per landmark (Table 1)")
    doc.para(
        "RMSE in mm per specimen and landmark is sqrt(mean over x, y, z of squared error) "
        "= euclidean error / sqrt(3); a cell is the mean over the "
        f"{len(comparison.specimen_ids)} specimens every method scored, and Mean is the mean "
        "over landmarks."
    )
    rows = []
    for name, result in comparison.results.items():
        cells = [_fmt(x, decimals) for x in result.per_landmark_mm]
        rows.append([name, str(result.n_specimens), *cells, _fmt(result.mean_mm, decimals)])
    doc.table(["Method", "n", *shown, "Mean"], rows)

    doc.heading("Specimens not scored")
    notes = []
    for name, result in results.items():
        if result.missing_predictions:
            notes.append(f"{name}: no estimate for {', '.join(result.missing_predictions)}.")
        if result.missing_truth:
            notes.append(f"{name}: no ground truth for {', '.join(result.missing_truth)}.")
        if comparison.excluded.get(name):
            notes.append(
                f"{name}: left out of Table 1 (not scored by every method): "
                f"{', '.join(comparison.excluded[name])}."
            )
    for note in notes or ["None: every specimen has an estimate and ground truth."]:
        doc.para(note)

    doc.heading("Flagged specimens and landmarks")
    if masks:
        doc.para(
            f"{len(masks)} specimen(s) flagged ({_FLAG} / red); spread in mm, "
            f"error = {first} RMSE in mm where ground truth exists."
        )
        index = {sid: k for k, sid in enumerate(results[first].specimen_ids)}
        flag_rows = []
        for sid, mask in masks.items():
            spread = spreads.get(sid)
            spread_text = (
                ", ".join(f"{shown[j]} {_fmt(spread[j], decimals)}" for j in np.flatnonzero(mask))
                if spread is not None
                else "n/a"
            )
            error = (
                ", ".join(
                    f"{shown[j]} {_fmt(results[first].rmse_mm[index[sid], j], decimals)}"
                    for j in np.flatnonzero(mask)
                )
                if sid in index
                else "no ground truth"
            )
            flagged_labels = ", ".join(shown[j] for j in np.flatnonzero(mask))
            flag_rows.append([sid, flagged_labels, spread_text, error])
        doc.table(["Specimen", "Flagged landmarks", "Spread (mm)", "Error (mm)"], flag_rows)
    else:
        doc.para("No specimen or landmark is flagged.")

    spearman = None
    if spreads:
        doc.heading(f"Uncertainty per specimen and landmark ({first}, mm)")
        result = results[first]
        paired = [
            (spreads[sid][j], result.euclidean_mm[k, j])
            for k, sid in enumerate(result.specimen_ids)
            if sid in spreads
            for j in range(len(labels))
            if math.isfinite(spreads[sid][j])
        ]
        if len(paired) >= 3:
            from scipy.stats import spearmanr

            spearman = float(spearmanr(*zip(*paired, strict=True)).statistic)
            doc.para(
                f"Spearman rank correlation between spread and euclidean error over "
                f"{len(paired)} scored landmarks: {spearman:.3f}."
            )
        unc_rows, unc_marks, unc_flags = [], [], []
        for sid, spread in spreads.items():
            mask = masks.get(sid, np.zeros(len(labels), dtype=bool))
            unc_rows.append(
                [sid, *[_fmt(x, decimals) for x in spread], _fmt(spread.max(), decimals)]
            )
            unc_marks.append([False, *mask.tolist(), False])
            unc_flags.append(bool(mask.any()))
        doc.table(["Specimen", *shown, "Max"], unc_rows, unc_marks, unc_flags)

    for name, result in results.items():
        doc.heading(f"RMSE per specimen: {name} (mm, worst first)")
        order = np.argsort(-result.per_specimen_mm, kind="stable")
        spec_rows, spec_marks, spec_flags = [], [], []
        for k in order:
            sid = result.specimen_ids[k]
            mask = masks.get(sid, np.zeros(len(labels), dtype=bool)) if name == first else None
            cells = [_fmt(x, decimals) for x in result.rmse_mm[k]]
            spec_rows.append([sid, *cells, _fmt(result.per_specimen_mm[k], decimals)])
            marks = mask.tolist() if mask is not None else [False] * len(labels)
            spec_marks.append([False, *marks, False])
            spec_flags.append(bool(any(marks)))
        doc.table(["Specimen", *shown, "Mean"], spec_rows, spec_marks, spec_flags)

    if pictures:
        doc.heading("Figures")
        for caption, picture in pictures.items():
            doc.image(_place_picture(report_dir, Path(picture)), caption)

    csv_rows = []
    for name, result in results.items():
        for k, sid in enumerate(result.specimen_ids):
            mask = masks.get(sid) if name == first else None
            flagged = ";".join(shown[j] for j in np.flatnonzero(mask)) if mask is not None else ""
            csv_rows.append(
                [name, sid, *result.rmse_mm[k].tolist(), result.per_specimen_mm[k], flagged]
            )
    header = ["method", "specimen", *shown, "mean", "flagged"]
    write_text_atomic(report_dir / "per_specimen_rmse.csv", _csv_text(header, csv_rows))
    if spreads:
        unc_csv = [
            [sid, *spread.tolist(), ";".join(shown[j] for j in np.flatnonzero(masks[sid]))]
            if sid in masks
            else [sid, *spread.tolist(), ""]
            for sid, spread in spreads.items()
        ]
        text = _csv_text(["specimen", *shown, "flagged"], unc_csv)
        write_text_atomic(report_dir / "uncertainty.csv", text)

    metrics = {
        "title": title,
        "methods": {name: result.to_json_dict() for name, result in results.items()},
        "comparison": comparison.to_json_dict(),
        "uncertainty_mm": {
            sid: [float(x) if math.isfinite(x) else None for x in spread]
            for sid, spread in spreads.items()
        },
        "uncertainty_method": first if spreads else None,
        "uncertainty_error_spearman": spearman,
        "flags": {sid: [labels[j] for j in np.flatnonzero(mask)] for sid, mask in masks.items()},
    }
    write_text_atomic(report_dir / "metrics.json", json.dumps(metrics, indent=1) + "\n")
    write_text_atomic(report_dir / "report.md", "\n".join(doc.md).rstrip() + "\n")
    html_path = write_text_atomic(report_dir / "report.html", doc.render_html(title))
    logger.info("wrote evaluation report to %s", report_dir)
    return html_path
