"""``morphvq prepare``: check, repair and decimate every mesh, then precompute its operators.

One bad mesh never stops the others: it gets a one-line error naming the file and the
reason, recorded in the manifest and the report.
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
from ..geometry.batch import precompute_operators
from ..geometry.cache import operator_cache_key
from ..geometry.repair import prepare_mesh
from ..io.meshes import read_mesh, write_mesh
from ..io.specimens import find_meshes
from .workdir import SpecimenRecord, WorkDir

__all__ = ["PrepareSummary", "minimum_vertices", "prepare_folder"]

logger = logging.getLogger(__name__)


@dataclass(frozen=True)
class PrepareSummary:
    work_dir: Path
    prepared: tuple[str, ...]
    reused: tuple[str, ...]
    failed: dict[str, str]


def _sha256(path: Path) -> str:
    return hashlib.sha256(path.read_bytes()).hexdigest()


def prepare_folder(
    mesh_dir: str | Path,
    work_dir: str | Path,
    *,
    target_vertices: int | None = DEFAULT_TARGET_VERTICES,
    settings: ShapeSettings = ShapeSettings(),
    id_pattern: str | None = None,
    repair_manifold: bool = False,
    n_jobs: int | None = None,
    progress: Callable[[str, str], None] | None = None,
) -> PrepareSummary:
    """Prepare every mesh of ``mesh_dir`` into ``work_dir`` (resumable).

    Parameters
    ----------
    mesh_dir : path
        Folder of meshes (.ply .obj .stl .off .vtk .vtp).
    work_dir : path
        Created if needed; see :class:`WorkDir` for the layout.
    target_vertices : int, optional
        Decimate meshes above this vertex count (None or 0 keeps the full resolution).
    settings : ShapeSettings
    id_pattern : str, optional
        Regex whose first group is the specimen id (default: file stem minus common suffixes).
    repair_manifold : bool
        Use pymeshfix (the optional ``morphvq[repair]`` extra) for full manifold repair.
    n_jobs : int, optional
        Processes for the operator precomputation.
    progress : callable(stage, specimen), optional

    Returns
    -------
    PrepareSummary
    """
    ensure_writable_folder(work_dir, "work folder (--work)")
    work = WorkDir(work_dir)
    work.initialise(settings, target_vertices)
    meshes = find_meshes(mesh_dir, pattern=id_pattern)
    if not meshes:
        raise MeshError(f"{mesh_dir}: no mesh files found (.ply .obj .stl .off .vtk .vtp)")
    prepared, reused = [], []
    for specimen, path in sorted(meshes.items()):
        try:
            digest = _sha256(path)
        except OSError as exc:
            # One unreadable file (permissions, a vanished network share) never stops the rest.
            reason = exc.strerror or type(exc).__name__
            record = SpecimenRecord(specimen=specimen, source=str(path), source_sha256="")
            record.error = f"{path}: cannot read the file ({reason}); fix its permissions"
            logger.error("%s", record.error)
            work.put(record)
            prepared.append(specimen)
            continue
        previous = work.records.get(specimen)
        if (
            previous is not None
            and previous.ok
            and previous.source_sha256 == digest
            and (work.root / previous.mesh).exists()
        ):
            reused.append(specimen)
            if progress:
                progress("reuse", specimen)
            continue
        record = SpecimenRecord(specimen=specimen, source=str(path.resolve()), source_sha256=digest)
        try:
            mesh = read_mesh(path, validate=False)
            result = prepare_mesh(
                mesh.vertices,
                mesh.faces,
                target_vertices=target_vertices or None,
                source=str(path),
                use_pymeshfix=repair_manifold,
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
            record.repairs = [asdict(repair) for repair in result.repairs]
            record.report_before = result.report_before.as_dict()
            record.report_after = result.report_after.as_dict()
            record.n_vertices, record.n_faces = len(result.vertices), len(result.faces)
            for repair in result.repairs:
                logger.info("%s: %s (%s)", path, repair.step, repair.reason)
        except MeshError as exc:
            record.error = str(exc).splitlines()[0]
            logger.error("%s", record.error)
        work.put(record)
        prepared.append(specimen)
        if progress:
            progress("mesh", specimen)

    _precompute(work, n_jobs, progress)
    _write_report(work)
    summary = PrepareSummary(work.root, tuple(prepared), tuple(reused), work.failed())
    return summary


def minimum_vertices(settings: ShapeSettings) -> int:
    """Fewest vertices a mesh needs for the settings' spectral bases (twice the basis size)."""
    return 2 * max(settings.n_basis, settings.n_complex_basis)


def _precompute(work: WorkDir, n_jobs: int | None, progress) -> None:
    jobs = []
    for specimen, record in sorted(work.records.items()):
        if record.error is not None or record.mesh is None:
            continue
        mesh = read_mesh(work.root / record.mesh)  # the bytes on disk define the cache key
        key = operator_cache_key(mesh.vertices, mesh.faces, work.settings)
        if record.cache_key == key and work.cache.path_for(key).exists():
            continue
        jobs.append((specimen, mesh.vertices, mesh.faces))

    def report(outcome) -> None:
        record = work.records[outcome.name]
        if outcome.error:
            record.error = outcome.error.splitlines()[0]
            logger.error("%s", record.error)
        else:
            record.cache_key = outcome.key
        work.put(record)
        if progress:
            progress("operators", outcome.name)

    if jobs:
        precompute_operators(
            jobs, work.cache.directory, work.settings, n_jobs=n_jobs, progress=report
        )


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


def _write_report(work: WorkDir) -> Path:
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
    path = work.root / "prepare_report.csv"
    write_text_atomic(path, buffer.getvalue())
    return path
