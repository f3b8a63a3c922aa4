"""``morphvq prepare``: check, repair and decimate every mesh, then precompute its operators.

Each specimen is one pure task (:func:`prepare_specimen`: read, repair, decimate, write the
prepared mesh, compute its operators, write its record), run by the executor on local
processes or a Dask cluster. One bad mesh never stops the others: it gets a one-line error
naming the file and the reason, in its record and the report. A re-run reuses every
specimen whose input bytes and settings are unchanged (resume).
"""

from __future__ import annotations

import csv
import hashlib
import io
import logging
from collections.abc import Callable
from dataclasses import asdict, dataclass
from pathlib import Path

from ..atomic import ensure_writable_folder, write_text_atomic
from ..config import DEFAULT_TARGET_VERTICES, ShapeSettings
from ..errors import MeshError
from ..executor import Executor, make_executor
from ..geometry.cache import operator_cache_key
from ..geometry.repair import prepare_mesh
from ..io.meshes import MESH_FORMATS, read_mesh, write_mesh
from ..io.specimens import find_meshes
from .workdir import SpecimenRecord, WorkDir

__all__ = [
    "PrepareSummary",
    "PrepareTask",
    "minimum_vertices",
    "prepare_folder",
    "prepare_specimen",
]

logger = logging.getLogger(__name__)


@dataclass(frozen=True)
class PrepareSummary:
    work_dir: Path
    prepared: tuple[str, ...]
    reused: tuple[str, ...]
    failed: dict[str, str]
    removed: tuple[str, ...] = ()


@dataclass(frozen=True)
class PrepareTask:
    """What every prepare task shares (sent once to each worker)."""

    work_dir: str
    settings: ShapeSettings
    target_vertices: int | None
    repair_manifold: bool = False


def _sha256(path: Path) -> str:
    digest = hashlib.sha256()
    with open(path, "rb") as handle:
        for block in iter(lambda: handle.read(1 << 20), b""):
            digest.update(block)
    return digest.hexdigest()


def prepare_specimen(task: PrepareTask, item: tuple[str, str]) -> tuple[str, SpecimenRecord]:
    """Prepare one specimen into the work folder; returns ``(status, record)``.

    ``status`` is "reuse" (same input bytes and settings as a previous run), "prepared" or
    "failed" (``record.error`` says why). Pure in the mesh file and the settings: safe to run
    on any worker that sees the work folder.
    """
    specimen, source = item
    path = Path(source)
    work = WorkDir(task.work_dir)
    work._settings, work.target_vertices = task.settings, task.target_vertices
    if any(character.isspace() for character in specimen):
        # Morphologika (and many R readers of TPS) split names on spaces: refuse it here, not
        # after every target is landmarked.
        record = SpecimenRecord(specimen=specimen, source=str(path), source_sha256="")
        record.error = (
            f"{path}: specimen id {specimen!r} contains a space, which the TPS and Morphologika "
            f"tables cannot hold; rename the file (e.g. {'_'.join(path.name.split())!r})"
        )
        logger.error("%s", record.error)
        work.put(record)
        return "failed", record
    try:
        digest = _sha256(path)
    except OSError as exc:
        # One unreadable file (permissions, a vanished network share) never stops the rest.
        reason = exc.strerror or type(exc).__name__
        record = SpecimenRecord(specimen=specimen, source=str(path), source_sha256="")
        record.error = f"{path}: cannot read the file ({reason}); fix its permissions"
        logger.error("%s", record.error)
        work.put(record)
        return "failed", record
    previous = work.record(specimen)
    if (
        previous is not None
        and previous.ok
        and previous.source_sha256 == digest
        and (work.root / previous.mesh).exists()
        and work.cache.path_for(previous.cache_key).exists()
        and _fine_mesh_kept(work, previous)
    ):
        return "reuse", previous
    record = SpecimenRecord(specimen=specimen, source=str(path.resolve()), source_sha256=digest)
    settings = task.settings
    try:
        mesh = read_mesh(path, validate=False)
        result = prepare_mesh(
            mesh.vertices,
            mesh.faces,
            target_vertices=task.target_vertices or None,
            source=str(path),
            use_pymeshfix=task.repair_manifold,
        )
        minimum = minimum_vertices(settings)
        if len(result.vertices) < minimum:
            raise MeshError(
                f"{path}: only {len(result.vertices)} vertices after repair; the spectral "
                f"basis ({settings.n_basis} eigenfunctions) needs at least {minimum}. Use "
                "a finer mesh (or a smaller ShapeSettings.n_basis)"
            )
        relative = f"meshes/{specimen}.ply"
        write_mesh(work.root / relative, result.vertices, result.faces)
        record.mesh = relative
        if result.full_vertices is not None:
            record.fine_mesh = f"meshes_full/{specimen}.ply"
            write_mesh(work.root / record.fine_mesh, result.full_vertices, result.full_faces)
        record.repairs = [asdict(repair) for repair in result.repairs]
        record.report_before = result.report_before.as_dict()
        record.report_after = result.report_after.as_dict()
        record.n_vertices, record.n_faces = len(result.vertices), len(result.faces)
        for repair in result.repairs:
            logger.info("%s: %s (%s)", path, repair.step, repair.reason)
        prepared = read_mesh(work.root / relative)  # the bytes on disk define the cache key
        key = operator_cache_key(prepared.vertices, prepared.faces, settings)
        if not work.cache.path_for(key).exists():
            work.cache.get_or_compute(prepared.vertices, prepared.faces, settings, source=str(path))
        record.cache_key = key
    except MeshError as exc:
        record.error = str(exc).splitlines()[0]
        logger.error("%s", record.error)
    work.put(record)
    return ("prepared" if record.ok else "failed"), record


def _fine_mesh_kept(work: WorkDir, record: SpecimenRecord) -> bool:
    """A decimated specimen's full-resolution mesh is on disk (folders prepared before it
    was kept are prepared again, which reuses their cached operators)."""
    if record.fine_mesh is not None:
        return (work.root / record.fine_mesh).exists()
    return not any(repair.get("step") == "decimate" for repair in record.repairs)


def prepare_folder(
    mesh_dir: str | Path,
    work_dir: str | Path,
    *,
    target_vertices: int | None = DEFAULT_TARGET_VERTICES,
    settings: ShapeSettings = ShapeSettings(),
    id_pattern: str | None = None,
    repair_manifold: bool = False,
    n_jobs: int | None = -1,
    executor: Executor | None = None,
    progress: Callable[[str, str], None] | None = None,
) -> PrepareSummary:
    """Prepare every mesh of ``mesh_dir`` into ``work_dir`` (resumable).

    Parameters
    ----------
    mesh_dir : path
        Folder of meshes (.ply .obj .stl .off .vtk .vtp .vtu).
    work_dir : path
        Created if needed; see :class:`WorkDir` for the layout.
    target_vertices : int, optional
        Decimate meshes above this vertex count (None or 0 keeps the full resolution).
    settings : ShapeSettings
    id_pattern : str, optional
        Regex whose first group is the specimen id (default: file stem minus common suffixes).
    repair_manifold : bool
        Use pymeshfix (the optional ``morphvq[repair]`` extra) for full manifold repair.
    n_jobs : int
        Local worker processes (scikit-learn's convention: -1 all available cores).
    executor : Executor, optional
        Overrides ``n_jobs`` (e.g. a :class:`~morphvq.executor.DaskExecutor`).
    progress : callable(status, specimen), optional
        Called as each specimen finishes ("reuse", "prepared" or "failed").

    Returns
    -------
    PrepareSummary
    """
    ensure_writable_folder(work_dir, "work folder (--work)")
    skipped: dict[Path, str] = {}
    meshes = find_meshes(mesh_dir, pattern=id_pattern, skipped=skipped)
    if not meshes:
        raise MeshError(f"{mesh_dir}: no mesh files found ({' '.join(MESH_FORMATS)})")
    work = WorkDir(work_dir)
    work.initialise(settings, target_vertices)
    removed = _forget_deleted_inputs(work, Path(mesh_dir), set(meshes))
    task = PrepareTask(str(work.root), settings, target_vertices, repair_manifold)
    items = [(specimen, str(path)) for specimen, path in sorted(meshes.items())]
    prepared, reused = [], []
    owned = executor is None
    executor = executor or make_executor(n_jobs)
    try:
        for _, (status, record) in executor.map_unordered(prepare_specimen, items, task):
            (reused if status == "reuse" else prepared).append(record.specimen)
            if progress:
                progress(status, record.specimen)
    finally:
        if owned:
            executor.close()
    work = WorkDir(work_dir).load()  # the records the workers wrote
    _write_report(work, skipped)
    return PrepareSummary(
        work.root, tuple(sorted(prepared)), tuple(sorted(reused)), work.failed(), removed
    )


def _forget_deleted_inputs(work: WorkDir, mesh_dir: Path, current: set[str]) -> tuple[str, ...]:
    """Drop records of meshes that came from ``mesh_dir`` and are no longer there.

    Otherwise a mesh deleted from the input folder would still be landmarked from WORK.
    Records from other input folders are kept (several folders may share one WORK).
    """
    folder = mesh_dir.resolve()
    removed = []
    for specimen, record in sorted(work.records.items()):
        source = Path(record.source)
        if specimen in current or source.parent != folder or source.exists():
            continue
        logger.warning(
            "%s: %s is no longer in %s; removed from %s", specimen, source.name, mesh_dir, work.root
        )
        work.remove(specimen)
        removed.append(specimen)
    return tuple(removed)


def minimum_vertices(settings: ShapeSettings) -> int:
    """Fewest vertices a mesh needs for the settings' spectral bases (twice the basis size)."""
    return 2 * max(settings.n_basis, settings.n_complex_basis)


_REPORT_FIELDS = (
    "n_vertices",
    "n_faces",
    "n_components",
    "n_boundary_loops",
    "n_non_manifold_edges",
    "n_degenerate_faces",
    "genus",
    "area",
)


def _write_report(work: WorkDir, skipped: dict[Path, str] | None = None) -> Path:
    buffer = io.StringIO()
    writer = csv.writer(buffer)
    header = ["specimen", "status", "source"]
    header += [f"before_{name}" for name in _REPORT_FIELDS] + [
        f"after_{name}" for name in _REPORT_FIELDS
    ]
    header += ["area_change_percent", "warnings", "repairs", "error"]
    writer.writerow(header)
    for specimen, record in sorted(work.records.items()):
        row = [specimen, "ok" if record.ok else "failed", record.source]
        row += [record.report_before.get(name, "") for name in _REPORT_FIELDS]
        row += [record.report_after.get(name, "") for name in _REPORT_FIELDS]
        before, after = record.report_before.get("area"), record.report_after.get("area")
        change = f"{100.0 * (after / before - 1.0):.3f}" if before and after else ""
        warnings = [r["reason"] for r in record.repairs if r["step"].endswith("large_components")]
        row += [
            change,
            "; ".join(warnings),
            "; ".join(f"{r['step']}: {r['reason']}" for r in record.repairs),
            record.error or "",
        ]
        writer.writerow(row)
    # Folder entries that are not meshes are listed too, so the report accounts for every
    # file the user gave (status "skipped", the reason in the error column).
    blank = [""] * (len(header) - 4)
    for entry, reason in sorted((skipped or {}).items()):
        writer.writerow([entry.name, "skipped", str(entry), *blank, f"skipped: {reason}"])
    path = work.root / "prepare_report.csv"
    write_text_atomic(path, buffer.getvalue())
    return path
