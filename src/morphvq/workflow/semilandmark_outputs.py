"""The files of a ``morphvq semilandmarks`` output folder: landmark files, tables, report.

Written by the final pass of `~morphvq.workflow.semilandmarks.semilandmark_workdir` from the
per-specimen results; the folder names come from :mod:`morphvq.workflow.layout`, so the
readers of a ``morphvq landmark`` folder read this one too.
"""

from __future__ import annotations

import html
import logging
import warnings
from pathlib import Path

import numpy as np

from ..atomic import ensure_writable_folder, write_text_atomic
from ..io.landmarks import LandmarkSet, write_mrk_json
from .layout import MRK_DIR, TPS_TABLE, OutputLayout
from .semilandmark_points import ReferencePoints, sliders_for_curves

__all__ = [
    "CURVESLIDE_CSV",
    "SEMI",
    "SEMILANDMARKS_CSV",
    "SEMILANDMARKS_JSON",
    "SURFACE_SLIDERS_TXT",
    "write_report",
    "write_tables",
]

logger = logging.getLogger(__name__)

SEMI = "Semi"  # Slicer's description of a semilandmark

CURVESLIDE_CSV = "curveslide.csv"
SURFACE_SLIDERS_TXT = "surface_sliders.txt"
SEMILANDMARKS_CSV = "semilandmarks.csv"
SEMILANDMARKS_JSON = "semilandmarks.json"
_OLD_TABLE_DIR = "tps"  # where versions before the shared layout wrote the TPS and sliders


def nanmedian(values: np.ndarray, axis) -> np.ndarray:
    """``np.nanmedian`` without the warning of all-NaN slices (one reference: no spread)."""
    with warnings.catch_warnings():
        warnings.simplefilter("ignore", RuntimeWarning)
        return np.nanmedian(np.asarray(values, dtype=np.float64), axis=axis)


def json_number(value) -> float | None:
    value = float(value)
    return value if np.isfinite(value) else None


def json_numbers(values: np.ndarray) -> list[float | None]:
    return [json_number(v) for v in np.asarray(values).reshape(-1)]


def write_tables(
    out_dir: Path,
    sets: dict[str, LandmarkSet],
    spread: np.ndarray,
    points: ReferencePoints,
    n_fixed: int,
) -> dict[str, Path]:
    """``mrk/<id>.mrk.json`` per specimen and the ``tables/`` files; returns them by kind.

    ``spread`` is (n_specimens, n_points), rows in the order of ``sets``. Curve runs get
    ``tables/curveslide.csv`` (one block of rows per curve), surface runs
    ``tables/surface_sliders.txt``; the slider file of the other kind and an older
    version's tables are removed.
    """
    from ..io.landmark_tables import write_landmark_csv, write_tps

    layout = OutputLayout(out_dir)
    mrk = ensure_writable_folder(layout.mrk_dir, "landmark folder")
    ensure_writable_folder(layout.tables_dir, "tables folder")
    for specimen, landmarks in sets.items():
        write_mrk_json(layout.mrk(specimen), landmarks)
    files = {"mrk": mrk, "tps": write_tps(layout.tps, sets)}
    n_points = len(points.positions)
    if points.kind == "curve":
        rows = sliders_for_curves(n_fixed, points.curves)
        text = "before,slider,after\n" + "".join(f"{a},{b},{c}\n" for a, b, c in rows)
        files["curveslide"] = write_text_atomic(layout.table(CURVESLIDE_CSV), text)
    else:
        text = "".join(f"{n_fixed + 1 + i}\n" for i in range(n_points))
        files["surface_sliders"] = write_text_atomic(layout.table(SURFACE_SLIDERS_TXT), text)
    spread = np.asarray(spread, dtype=np.float64).reshape(len(sets), n_points)
    column = np.hstack([np.full((len(sets), n_fixed), np.nan), spread])
    files["csv"] = write_landmark_csv(
        layout.table(SEMILANDMARKS_CSV), sets, extra_columns={"spread_mm": column}
    )
    _remove_stale(layout, points.kind)
    return files


def _remove_stale(layout: OutputLayout, kind: str) -> None:
    """Tables an earlier run left that this one replaced: the older layout's ``tps/`` files
    and ``semilandmarks.csv`` on top (only in a folder with ``semilandmarks.json``, i.e. one
    this command wrote), and the slider file of the other kind."""
    old = layout.root / _OLD_TABLE_DIR
    ours = (layout.root / SEMILANDMARKS_JSON).is_file()
    stale = [layout.table(SURFACE_SLIDERS_TXT if kind == "curve" else CURVESLIDE_CSV)]
    if ours:
        stale += [old / n for n in (TPS_TABLE, CURVESLIDE_CSV, SURFACE_SLIDERS_TXT)]
        stale.append(layout.root / SEMILANDMARKS_CSV)
    for path in stale:
        if path.is_file():
            path.unlink()
            logger.info("%s: removed (replaced by %s/)", path, layout.tables_dir.name)
    if ours and old.is_dir() and not any(old.iterdir()):
        old.rmdir()


def write_report(out_dir, shown, *, references, n_specimens, kind, files, median_spread) -> Path:
    """``index.html``: the points on the references and a sample of specimens, by spread.

    ``shown`` maps a specimen to ``(mesh, positions, spread)``, for the few specimens drawn.
    """
    from ..visualisation.semilandmarks import semilandmark_figure

    layout = OutputLayout(out_dir)
    finite = [v[2][np.isfinite(v[2])] for v in shown.values()]
    finite = np.concatenate(finite) if finite else np.empty(0)
    vmax = float(np.percentile(finite, 95)) if finite.size else None
    figures = []
    for specimen, (mesh, positions, spread) in shown.items():
        role = "reference" if specimen in references else "specimen"
        path = semilandmark_figure(
            out_dir / "figures" / f"semilandmarks_{specimen}.png",
            mesh.vertices,
            mesh.faces,
            positions,
            spread,
            vmax=vmax,
            title=f"{specimen} ({role}): {len(positions)} semilandmarks",
        )
        caption = (
            f"{specimen} ({role}); colour: spread of the {len(references)} references' "
            "estimates (mm)"
            if len(references) > 1
            else f"{specimen} ({role}); one reference, no spread to show"
        )
        figures.append((path.relative_to(out_dir).as_posix(), caption))
    links = ", ".join(
        f"<a href='{html.escape(path.relative_to(out_dir).as_posix())}'>"
        f"{html.escape(path.relative_to(out_dir).as_posix())}</a>"
        for path in files.values()
    )
    spread_text = (
        f"median per-point spread {median_spread:.3g} mm"
        if median_spread is not None
        else "no spread with one reference"
    )
    parts = [
        "<!DOCTYPE html><html><head><meta charset='utf-8'><title>Semilandmarks</title>",
        "<style>body{font-family:sans-serif;margin:2em;max-width:1400px;color:#222}"
        "figure{margin:1em 0}figure img{max-width:100%;border:1px solid #ddd}"
        "figcaption{font-size:13px;color:#555}</style></head><body>",
        "<h1>Semilandmarks</h1>",
        f"<p>{n_specimens} specimens, {kind} semilandmarks from reference(s) "
        f"{html.escape(', '.join(references))}; {spread_text}. Files: {links}. "
        f"SlicerMorph GPA: open the <code>{MRK_DIR}/</code> folder; geomorph: "
        f"<code>readland.tps('{html.escape(layout.tps.relative_to(out_dir).as_posix())}', "
        "specID = 'ID')</code>.</p>",
    ]
    for src, caption in figures:
        parts.append(
            f'<figure><img src="{html.escape(src)}" alt="{html.escape(caption)}">'
            f"<figcaption>{html.escape(caption)}</figcaption></figure>"
        )
    parts.append("</body></html>\n")
    return write_text_atomic(out_dir / "index.html", "\n".join(parts))
