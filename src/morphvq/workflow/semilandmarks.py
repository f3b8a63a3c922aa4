"""``morphvq semilandmarks``: dense pseudo-landmarks on a reference, carried to every specimen.

Sparse landmarks miss the shape between them; evenly spaced points on the reference surface,
carried through the same functional maps that place the landmarks, give every specimen the
same dense set in correspondence (written with description ``"Semi"``, as Slicer marks
semilandmarks), ready for GPA or geomorph's sliding.

The output folder uses the ``mrk/`` and ``tables/`` names of a ``morphvq landmark`` folder
(:mod:`morphvq.workflow.layout`), so the same readers (``evaluate``, ``shape-space``, SlicerMorph
GPA on ``mrk/``) work on both.
"""

from __future__ import annotations

import html
import json
import logging
import time
import warnings
from collections.abc import Callable, Sequence
from dataclasses import dataclass
from pathlib import Path

import numpy as np

from ..atomic import ensure_writable_folder, write_text_atomic
from ..config import LandmarkConfig, config_to_dict
from ..errors import ConfigError
from ..io.landmarks import LandmarkSet, read_landmarks, write_mrk_json
from ..matching.surface import MeshSurface
from .correspond import matcher_from_config
from .descriptors import DescriptorSource
from .evaluate import load_predictions
from .layout import MRK_DIR, TPS_TABLE, OutputLayout
from .workdir import WorkDir

__all__ = [
    "ReferencePoints",
    "SemilandmarkSummary",
    "carry_points",
    "curve_sliders",
    "farthest_point_sampling",
    "read_curve_points",
    "resample_polyline",
    "semilandmark_workdir",
    "surface_median",
]

logger = logging.getLogger(__name__)

SEMI = "Semi"  # Slicer's description of a semilandmark
N_NEIGHBOURS = 7  # reference vertices around each point whose images locate it on the target


@dataclass(frozen=True)
class SemilandmarkSummary:
    """Where `semilandmark_workdir` wrote the points, and how long each specimen took."""

    out_dir: Path
    reference: str
    reference_vertices: np.ndarray
    specimens: tuple[str, ...]
    seconds_per_specimen: float
    references: tuple[str, ...] = ()
    kind: str = "surface"
    report_html: Path | None = None


def farthest_point_sampling(
    vertices: np.ndarray, n_points: int, *, start: int | None = None
) -> np.ndarray:
    """(n_points,) int64 vertex indices, each the farthest from those already chosen.

    Greedy farthest-point sampling spreads the points evenly over the surface (every vertex
    is within about one spacing of a chosen one), unlike random vertices that clump where the
    mesh is finer. Deterministic: it starts at ``start`` or at the vertex farthest from the
    centroid.

    Raises
    ------
    ValueError
        ``n_points`` below 1 or above the number of vertices.
    """
    vertices = np.asarray(vertices, dtype=np.float64)
    n_points = int(n_points)
    if not 1 <= n_points <= len(vertices):
        raise ValueError(f"n_points must be between 1 and {len(vertices)} vertices, got {n_points}")
    if start is None:
        start = int(np.argmax(((vertices - vertices.mean(axis=0)) ** 2).sum(axis=1)))
    chosen = np.empty(n_points, dtype=np.int64)
    chosen[0] = start
    distance = ((vertices - vertices[start]) ** 2).sum(axis=1)
    for i in range(1, n_points):
        chosen[i] = int(np.argmax(distance))
        distance = np.minimum(distance, ((vertices - vertices[chosen[i]]) ** 2).sum(axis=1))
    return chosen


def _local_similarity(source: np.ndarray, target: np.ndarray, weights: np.ndarray):
    """Per row, the similarity (centre, scale, rotation) taking ``source`` onto ``target``.

    ``source`` and ``target`` are (q, k, 3), ``weights`` (q, k) in {0, 1}; reflections are
    excluded, so a patch is never mirrored.
    """
    w = weights[..., None] / weights.sum(axis=1)[:, None, None]
    source_centre = (w * source).sum(axis=1)
    target_centre = (w * target).sum(axis=1)
    a = (source - source_centre[:, None]) * np.sqrt(w)
    b = (target - target_centre[:, None]) * np.sqrt(w)
    u, singular, vt = np.linalg.svd(np.einsum("qki,qkj->qij", a, b))
    flip = np.sign(np.linalg.det(u @ vt))
    flip[flip == 0] = 1.0
    d = np.ones((len(a), 3))
    d[:, 2] = flip
    rotation = np.einsum("qij,qj,qjk->qik", u, d, vt)
    scale = (singular * d).sum(axis=1) / np.maximum((a**2).sum(axis=(1, 2)), 1e-300)
    return source_centre, target_centre, scale, rotation


def carry_points(
    reference_vertices: np.ndarray,
    point_vertices: np.ndarray,
    images: Callable[[np.ndarray], np.ndarray],
    target_vertices: np.ndarray,
    target_faces: np.ndarray,
    n_neighbours: int = N_NEIGHBOURS,
) -> np.ndarray:
    """(n_points, 3) positions on the target surface of reference points ``point_vertices``.

    ``point_vertices`` is either (n_points,) reference vertex indices or (n_points, 3) float
    positions on (or near) the reference surface, such as points of a curve. Each point's
    ``n_neighbours`` nearest reference vertices are mapped with ``images``
    (reference vertex indices -> target vertex indices); a local similarity fitted to those
    pairs (refitted once without matches far off the fit) carries the point, and the result
    is projected onto the target triangles. A vertex-to-vertex map thus places points between
    target vertices, a rigid motion is followed exactly, and a single stray match is ignored.
    """
    from scipy.spatial import cKDTree

    reference_vertices = np.asarray(reference_vertices, dtype=np.float64)
    target_vertices = np.asarray(target_vertices, dtype=np.float64)
    given = np.asarray(point_vertices)
    if given.ndim == 2 and given.shape[1:] == (3,) and np.issubdtype(given.dtype, np.floating):
        queries = given.astype(np.float64)
    else:
        queries = reference_vertices[given.astype(np.int64).reshape(-1)]
    k = int(min(max(n_neighbours, 3), len(reference_vertices)))
    _, neighbours = cKDTree(reference_vertices).query(queries, k=k)
    neighbours = np.asarray(neighbours).reshape(len(queries), k)
    matched = np.asarray(images(neighbours.reshape(-1))).reshape(neighbours.shape)
    source, target = reference_vertices[neighbours], target_vertices[matched]
    weights = np.ones(neighbours.shape)
    for _ in range(2):
        fit = _local_similarity(source, target, weights)
        moved = _apply(fit, source)
        residual = np.linalg.norm(moved - target, axis=2)
        typical = np.median(residual, axis=1, keepdims=True)
        keep = residual <= 3.0 * typical + 1e-12
        if keep.sum(axis=1).min() < 3:
            break
        weights = keep.astype(np.float64)
    estimate = _apply(fit, queries[:, None])[:, 0]
    positions, _, _ = MeshSurface(target_vertices, target_faces).project(estimate)
    return positions


def surface_median(
    estimates: np.ndarray, vertices: np.ndarray, faces: np.ndarray, n_iterations: int = 50
) -> tuple[np.ndarray, np.ndarray]:
    """Robust per-point combination of ``estimates`` (k, n, 3) on the surface ``vertices``.

    Returns ``(combined, spread)``: the geometric median of the k estimates of every point
    (Weiszfeld iterations, so one estimate far off moves it little) projected onto the
    triangles, and the spread, the median distance of the estimates to the combined point
    (NaN where k is 1: a single estimate says nothing about its own error).
    """
    estimates = np.asarray(estimates, dtype=np.float64)
    if estimates.ndim != 3 or estimates.shape[2] != 3 or len(estimates) == 0:
        raise ValueError(f"estimates must be (k>=1, n, 3), got {estimates.shape}")
    centre = np.median(estimates, axis=0)
    for _ in range(n_iterations):
        distance = np.linalg.norm(estimates - centre, axis=2)  # (k, n)
        weight = 1.0 / np.maximum(distance, 1e-12)
        moved = (weight[..., None] * estimates).sum(axis=0) / weight.sum(axis=0)[:, None]
        if np.abs(moved - centre).max() < 1e-12:
            centre = moved
            break
        centre = moved
    combined, _, _ = MeshSurface(vertices, faces).project(centre)
    if len(estimates) == 1:
        return combined, np.full(len(combined), np.nan)
    spread = np.median(np.linalg.norm(estimates - combined, axis=2), axis=0)
    return combined, spread


def _apply(fit, points: np.ndarray) -> np.ndarray:
    source_centre, target_centre, scale, rotation = fit
    offsets = np.einsum("qki,qij->qkj", points - source_centre[:, None], rotation)
    return target_centre[:, None] + scale[:, None, None] * offsets


@dataclass(frozen=True)
class ReferencePoints:
    """Where the semilandmarks sit on the (first) reference and how geomorph should slide them.

    ``kind`` is ``"surface"`` (slide on the surface, ``surfaces=``) or ``"curve"`` (slide along
    the curve through the points in order, ``curves=``); ``closed`` joins a curve's ends.
    ``vertices`` holds the sampled vertex indices, or None for points read from a file.
    """

    positions: np.ndarray
    kind: str
    closed: bool = False
    vertices: np.ndarray | None = None
    source: str | None = None


_CURVE_TYPES = {"curve": False, "closedcurve": True}


def read_curve_points(path: str | Path) -> tuple[np.ndarray, bool]:
    """(n, 3) LPS control points of a Slicer curve markups file, and whether it is closed.

    A ``.mrk.json`` of type ``Curve`` or ``ClosedCurve`` is read directly; any other landmark
    file (``.fcsv``, a fiducial ``.mrk.json``) is read as an open curve through its points in
    order.

    Raises
    ------
    ConfigError
        Unreadable file, or fewer than 2 points.
    """
    path = Path(path)
    points, closed = None, False
    if path.name.lower().endswith(".json"):
        try:
            document = json.loads(path.read_text(encoding="utf-8-sig"))
        except (OSError, json.JSONDecodeError) as error:
            raise ConfigError(f"{path}: cannot read the curve ({error})") from None
        for markup in document.get("markups", []) if isinstance(document, dict) else []:
            kind = str(markup.get("type", "")).lower() if isinstance(markup, dict) else ""
            if kind in _CURVE_TYPES:
                closed = _CURVE_TYPES[kind]
                try:
                    rows = [cp["position"] for cp in markup.get("controlPoints") or []]
                    points = np.asarray(rows, dtype=np.float64).reshape(-1, 3)
                except (KeyError, TypeError, ValueError):
                    raise ConfigError(f"{path}: a curve control point has no position") from None
                if str(markup.get("coordinateSystem", "LPS")).upper() == "RAS":
                    points = points * [-1.0, -1.0, 1.0]
                break
    if points is None:
        from ..errors import LandmarkError

        try:
            points = read_landmarks(path).to_frame("LPS").points
        except LandmarkError as error:
            raise ConfigError(str(error)) from None
    if len(points) < 2 or not np.isfinite(points).all():
        raise ConfigError(f"{path}: a curve needs at least 2 finite points, found {len(points)}")
    return points, closed


def resample_polyline(points: np.ndarray, n_points: int, *, closed: bool = False) -> np.ndarray:
    """(n_points, 3) points evenly spaced by arc length along the polyline ``points``.

    An open curve keeps both ends; a closed one starts at the first point and does not repeat
    it.
    """
    points = np.asarray(points, dtype=np.float64)
    if closed:
        points = np.vstack([points, points[:1]])
    lengths = np.linalg.norm(np.diff(points, axis=0), axis=1)
    arc = np.concatenate([[0.0], np.cumsum(lengths)])
    if arc[-1] <= 0:
        raise ConfigError("the curve has zero length")
    wanted = np.linspace(0.0, arc[-1], int(n_points) + (1 if closed else 0))
    if closed:
        wanted = wanted[:-1]
    return np.stack([np.interp(wanted, arc, points[:, axis]) for axis in range(3)], axis=1)


def curve_sliders(n_fixed: int, n_points: int, *, closed: bool = False) -> np.ndarray:
    """(n_sliders, 3) 1-based ``before, slider, after`` rows for geomorph's ``curves=``.

    Semilandmarks are numbered after the ``n_fixed`` fixed landmarks, in curve order; the two
    ends of an open curve stay put (they have a neighbour on one side only).
    """
    index = n_fixed + 1 + np.arange(n_points)
    if closed:
        if n_points < 3:
            raise ConfigError("a closed curve needs at least 3 semilandmarks to slide")
        return np.stack([np.roll(index, 1), index, np.roll(index, -1)], axis=1)
    return np.stack([index[:-2], index[1:-1], index[2:]], axis=1).reshape(-1, 3)


def _reference_points(mesh, n_points: int | None, curve: str | Path | None) -> ReferencePoints:
    n_vertices = len(mesh.vertices)
    if curve is None:
        n_points = 500 if n_points is None else int(n_points)
        if not 1 <= n_points <= n_vertices:
            raise ConfigError(
                f"--points {n_points}: choose between 1 and the reference's {n_vertices} vertices"
            )
        chosen = farthest_point_sampling(mesh.vertices, n_points)
        positions = np.asarray(mesh.vertices, dtype=np.float64)[chosen]
        return ReferencePoints(positions, "surface", vertices=chosen)
    control, closed = read_curve_points(curve)
    if n_points is not None:
        if int(n_points) < 2:
            raise ConfigError(f"--points {n_points}: a curve needs at least 2 points")
        control = resample_polyline(control, int(n_points), closed=closed)
    positions, _, distance = MeshSurface(mesh.vertices, mesh.faces).project(control)
    logger.info(
        "%s: %d curve points, at most %.3g from the reference surface",
        curve,
        len(positions),
        float(distance.max()),
    )
    return ReferencePoints(positions, "curve", closed=closed, source=str(curve))


def semilandmark_workdir(
    work_dir: str | Path,
    reference: str | Sequence[str],
    out_dir: str | Path,
    *,
    n_points: int | None = None,
    curve: str | Path | None = None,
    model_path: str | Path | None = None,
    targets: Sequence[str] | None = None,
    fixed_dir: str | Path | None = None,
    config: LandmarkConfig = LandmarkConfig(),
    n_pictures: int = 4,
    progress: Callable[[str], None] | None = None,
) -> SemilandmarkSummary:
    """Place semilandmarks on the reference(s) and carry them to every target.

    The points are ``n_points`` (default 500) farthest-point samples of the first reference's
    prepared mesh, or the points of ``curve`` (a Slicer curve file, resampled to ``n_points``
    when given) projected onto it. With several references, the first one's points are first
    carried to the others; each reference then carries its copy to every specimen, and per
    point the estimates are combined by a robust median on the target surface, with their
    spread (median distance to the combined point) kept as a per-point quality.

    Writes into ``OUT``:

    - ``mrk/<id>.mrk.json`` per specimen (references included): the fixed landmarks of
      ``fixed_dir`` first when given, then ``S1``..``SN`` with description ``"Semi"``
      (the folder SlicerMorph GPA reads);
    - ``tables/landmarks.tps`` (all specimens, ``ID=`` lines) and either
      ``tables/curveslide.csv`` (``before,slider,after`` for geomorph's ``gpagen(curves=)``)
      or ``tables/surface_sliders.txt`` (the 1-based semilandmark indices for ``surfaces=``);
      ``tables/semilandmarks.csv`` (one row per specimen and point, ``spread_mm`` column);
    - on top: ``semilandmarks.json`` (settings, per-point spread), ``index.html`` and
      ``figures/``.

    The fixed landmarks of ``fixed_dir`` are read with
    `~morphvq.workflow.evaluate.load_predictions`: a ``morphvq landmark`` output folder (its
    ``mrk/``, or an older flat one), or any folder of landmark files. Files an older version
    wrote in ``OUT`` (``tps/``, ``semilandmarks.csv`` on top) are removed, as is the slider
    file of the other kind, so no stale table is left beside the new ones.

    Raises
    ------
    ConfigError
        A reference is not prepared or given twice, ``n_points`` is out of range, the curve is
        unreadable, or a specimen has no fixed landmarks in ``fixed_dir``.
    """
    work = WorkDir(work_dir).load()
    references = [reference] if isinstance(reference, str) else list(reference)
    if not references or len(set(references)) != len(references):
        raise ConfigError(f"--reference {' '.join(references)}: give distinct specimen ids")
    for ref in references:
        record = work.record(ref)
        if record is None or not record.ok:
            raise ConfigError(f"{work.root}: reference specimen {ref!r} is not prepared")
    master = references[0]
    out_dir = ensure_writable_folder(out_dir, "output folder (--out)")
    fixed = load_predictions(fixed_dir) if fixed_dir is not None else None
    target_ids = [t for t in (targets or work.specimen_ids()) if t not in references]
    specimens = [*references, *target_ids]
    if fixed is not None:
        missing = [s for s in specimens if s not in fixed]
        if missing:
            raise ConfigError(
                f"{fixed_dir}: no fixed landmarks for {', '.join(missing[:5])}; "
                "landmark them first or leave out --fixed"
            )
    meshes = {master: work.mesh(master)}
    points = _reference_points(meshes[master], n_points, curve)
    labels = tuple(f"S{i + 1}" for i in range(len(points.positions)))

    source = DescriptorSource(work, model_path)
    matcher = matcher_from_config(config)
    seed = int(config.random_state)
    sides: dict[str, object] = {}

    def side(specimen: str):
        if specimen not in sides:
            operators = work.operators(specimen)
            sides[specimen] = matcher.shape(operators, source.get(specimen, operators), seed)
            meshes.setdefault(specimen, work.mesh(specimen))
        return sides[specimen]

    def carry(src: str, dst: str, positions: np.ndarray) -> np.ndarray:
        src_side, dst_side = side(src), side(dst)
        fmap = matcher.fmaps([src_side], dst_side)[0]
        return carry_points(
            meshes[src].vertices,
            positions,
            lambda rows: matcher.images(fmap, src_side, dst_side, rows),
            meshes[dst].vertices,
            meshes[dst].faces,
        )

    copies = {master: points.positions}
    for ref in references[1:]:
        copies[ref] = carry(master, ref, points.positions)
    placed: dict[str, np.ndarray] = {}
    spread: dict[str, np.ndarray] = {}
    started = time.perf_counter()
    for specimen in specimens:
        estimates = [copies[specimen]] if specimen in copies else []
        estimates += [carry(r, specimen, copies[r]) for r in references if r != specimen]
        if specimen == master:  # the master's points define the set; others only score it
            placed[specimen] = points.positions
            distance = [np.linalg.norm(e - points.positions, axis=1) for e in estimates[1:]]
            spread[specimen] = (
                np.median(distance, axis=0) if distance else np.full(len(labels), np.nan)
            )
        else:
            side(specimen)
            placed[specimen], spread[specimen] = surface_median(
                np.stack(estimates), meshes[specimen].vertices, meshes[specimen].faces
            )
        if progress and specimen != master:
            progress(specimen)
    seconds = (time.perf_counter() - started) / max(len(specimens) - 1, 1)

    sets: dict[str, LandmarkSet] = {}
    n_fixed = 0
    for specimen in specimens:
        all_points, all_labels = placed[specimen], labels
        descriptions = (SEMI,) * len(labels)
        if fixed is not None:
            own = fixed[specimen].to_frame("LPS")  # mesh coordinates are LPS coordinates
            n_fixed = len(own)
            all_points = np.vstack([own.points, all_points])
            all_labels = own.labels + labels
            descriptions = own.descriptions + descriptions
        sets[specimen] = LandmarkSet(all_points, all_labels, descriptions, name=specimen)
    files = _write_outputs(out_dir, sets, spread, points, n_fixed)

    finite = np.stack([spread[s] for s in specimens])
    index = {
        "reference": master,
        "references": references,
        "n_points": len(labels),
        "kind": points.kind,
        "closed_curve": points.closed if points.kind == "curve" else None,
        "curve_file": points.source,
        "reference_vertices": points.vertices.tolist() if points.vertices is not None else None,
        "reference_points": points.positions.tolist(),
        "targets": target_ids,
        "specimens": specimens,
        "n_fixed_landmarks": n_fixed,
        "descriptors": source.name,
        "fixed_landmarks": str(fixed_dir) if fixed_dir is not None else None,
        "seconds_per_specimen": seconds,
        "spread_mm": {s: _json_numbers(spread[s]) for s in specimens},
        "spread_mm_median_per_point": _json_numbers(_nanmedian(finite, axis=0)),
        "spread_mm_median": _json_number(_nanmedian(finite.reshape(-1), axis=0)),
        "files": {key: str(path.relative_to(out_dir)) for key, path in files.items()},
        "config": config_to_dict(config),
    }
    write_text_atomic(out_dir / SEMILANDMARKS_JSON, json.dumps(index, indent=1) + "\n")

    report = _write_report(
        out_dir,
        {s: (meshes[s], placed[s], spread[s]) for s in specimens[: max(int(n_pictures), 1)]},
        references=references,
        n_specimens=len(specimens),
        kind=points.kind,
        files=files,
        median_spread=index["spread_mm_median"],
    )
    logger.info("%d semilandmarks on %d specimens", len(labels), len(specimens))
    return SemilandmarkSummary(
        out_dir,
        master,
        points.vertices if points.vertices is not None else np.arange(len(labels)),
        tuple(specimens),
        seconds,
        tuple(references),
        points.kind,
        report,
    )


def _nanmedian(values: np.ndarray, axis) -> np.ndarray:
    with warnings.catch_warnings():  # all-NaN slices (one reference) give NaN quietly
        warnings.simplefilter("ignore", RuntimeWarning)
        return np.nanmedian(np.asarray(values, dtype=np.float64), axis=axis)


def _json_number(value) -> float | None:
    value = float(value)
    return value if np.isfinite(value) else None


def _json_numbers(values: np.ndarray) -> list[float | None]:
    return [_json_number(v) for v in np.asarray(values).reshape(-1)]


def _write_outputs(
    out_dir: Path,
    sets: dict[str, LandmarkSet],
    spread: dict[str, np.ndarray],
    points: ReferencePoints,
    n_fixed: int,
) -> dict[str, Path]:
    """The per-format subfolders: ``mrk/`` and ``tables/`` (see `semilandmark_workdir`)."""
    from ..io.landmark_tables import write_landmark_csv, write_tps

    layout = OutputLayout(out_dir)
    mrk = ensure_writable_folder(layout.mrk_dir, "landmark folder")
    ensure_writable_folder(layout.tables_dir, "tables folder")
    for specimen, landmarks in sets.items():
        write_mrk_json(layout.mrk(specimen), landmarks)
    files = {"mrk": mrk, "tps": write_tps(layout.tps, sets)}
    n_points = len(points.positions)
    if points.kind == "curve":
        rows = curve_sliders(n_fixed, n_points, closed=points.closed)
        text = "before,slider,after\n" + "".join(f"{a},{b},{c}\n" for a, b, c in rows)
        files["curveslide"] = write_text_atomic(layout.table(CURVESLIDE_CSV), text)
    else:
        text = "".join(f"{n_fixed + 1 + i}\n" for i in range(n_points))
        files["surface_sliders"] = write_text_atomic(layout.table(SURFACE_SLIDERS_TXT), text)
    column = np.stack([np.concatenate([np.full(n_fixed, np.nan), spread[s]]) for s in sets], axis=0)
    files["csv"] = write_landmark_csv(
        layout.table(SEMILANDMARKS_CSV), sets, extra_columns={"spread_mm": column}
    )
    _remove_stale(layout, points.kind)
    return files


CURVESLIDE_CSV = "curveslide.csv"
SURFACE_SLIDERS_TXT = "surface_sliders.txt"
SEMILANDMARKS_CSV = "semilandmarks.csv"
SEMILANDMARKS_JSON = "semilandmarks.json"
_OLD_TABLE_DIR = "tps"  # where versions before the shared layout wrote the TPS and sliders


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


def _write_report(out_dir, shown, *, references, n_specimens, kind, files, median_spread) -> Path:
    """``index.html``: the points on the references and a sample of specimens, by spread."""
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
