"""The work directory: prepared meshes, the operator cache and one record per specimen.

Layout::

    WORK_DIR/manifest.json           settings the specimens were prepared with (version 2)
    WORK_DIR/specimens/<id>.json     one record per specimen (source, repairs, cache key, error)
    WORK_DIR/meshes/<id>.ply         prepared mesh, still in the input mesh's own frame and units
    WORK_DIR/meshes_full/<id>.ply    the repaired mesh before decimation (only when decimated)
    WORK_DIR/operators/<key>.npz     content-addressed spectral operators
    WORK_DIR/prepare_report.csv      per-mesh check before/after repair

One small file per specimen, each written atomically (write, then rename), rather than one
manifest rewritten after every specimen: writing a record costs the same whatever the number
of specimens (the manifest made ``prepare`` O(n^2)), workers on other processes or machines
write their own records without a shared lock, a reader never sees a half-written file, and a
worker that needs one specimen reads one file. SQLite would also do, but not on the network
file systems that clusters share. Version-1 work folders (one manifest with every record)
are converted on first use.
"""

from __future__ import annotations

import json
import logging
from dataclasses import asdict, dataclass, field
from pathlib import Path
from typing import Any

from ..atomic import write_text_atomic
from ..config import ShapeSettings, config_from_dict, config_to_dict
from ..errors import ConfigError, MeshError
from ..geometry.cache import OperatorCache
from ..geometry.operators import ShapeOperators
from ..io.meshes import MeshData, read_mesh

__all__ = ["SpecimenRecord", "WorkDir", "MANIFEST_VERSION"]

logger = logging.getLogger(__name__)

MANIFEST_VERSION = 2


@dataclass
class SpecimenRecord:
    """What ``prepare`` did to one input mesh."""

    specimen: str
    source: str
    source_sha256: str
    mesh: str | None = None  # prepared mesh, relative to the work directory
    fine_mesh: str | None = None  # repaired mesh before decimation, relative; None: not decimated
    cache_key: str | None = None
    n_vertices: int = 0
    n_faces: int = 0
    repairs: list[dict[str, Any]] = field(default_factory=list)
    report_before: dict[str, Any] = field(default_factory=dict)
    report_after: dict[str, Any] = field(default_factory=dict)
    error: str | None = None

    @property
    def ok(self) -> bool:
        return self.error is None and self.mesh is not None and self.cache_key is not None


class WorkDir:
    """Access to a prepared work directory.

    Parameters
    ----------
    root : path
    """

    def __init__(self, root: str | Path):
        self.root = Path(root)
        self.meshes_dir = self.root / "meshes"
        self.cache = OperatorCache(self.root / "operators")
        self.manifest_path = self.root / "manifest.json"
        self._records: dict[str, SpecimenRecord] | None = None
        self._settings: ShapeSettings | None = None
        self.target_vertices: int | None = None

    # -- manifest -------------------------------------------------------------------------
    @property
    def records_dir(self) -> Path:
        return self.root / "specimens"

    def exists(self) -> bool:
        return self.manifest_path.exists()

    def load(self) -> WorkDir:
        """Read the settings; raise a clear error when the folder was never prepared.

        Records are read lazily: all of them by :attr:`records`, one by :meth:`record`.
        """
        if not self.manifest_path.exists():
            raise ConfigError(
                f"{self.root}: not a prepared work directory (no manifest.json); "
                f"run `morphvq prepare MESH_DIR --work {self.root}` first"
            )
        try:
            data = json.loads(self.manifest_path.read_text())
        except (OSError, json.JSONDecodeError) as exc:
            raise ConfigError(
                f"{self.manifest_path}: unreadable manifest ({exc}); run `morphvq prepare` "
                "again with the same --work to rebuild it (prepared meshes and operators are "
                "reused)"
            ) from exc
        if data.get("version") == 1 and isinstance(data.get("specimens"), dict):
            self._migrate_v1(data)
        elif data.get("version") != MANIFEST_VERSION:
            raise ConfigError(
                f"{self.manifest_path}: manifest version {data.get('version')} is not "
                f"{MANIFEST_VERSION}; re-run `morphvq prepare`"
            )
        self._settings = config_from_dict(ShapeSettings, data["settings"], str(self.manifest_path))
        self.target_vertices = data.get("target_vertices")
        self._records = None
        return self

    def _migrate_v1(self, data: dict) -> None:
        for value in data["specimens"].values():
            self._write_record(SpecimenRecord(**value))
        self._settings = config_from_dict(ShapeSettings, data["settings"], str(self.manifest_path))
        self.target_vertices = data.get("target_vertices")
        self.save()
        logger.info("%s: converted to one record per specimen (version 2)", self.root)

    def initialise(self, settings: ShapeSettings, target_vertices: int | None) -> None:
        """Start a work folder, or keep the existing records if they used the same settings."""
        if self.exists():
            self.load()
            if self._settings == settings and self.target_vertices == target_vertices:
                return
            logger.info("%s: settings changed, specimens will be re-prepared", self.root)
            for path in self.records_dir.glob("*.json"):
                path.unlink(missing_ok=True)
        self._settings = settings
        self.target_vertices = target_vertices
        self._records = {}
        self.save()

    def save(self) -> None:
        """Write the manifest (settings only: records are files of their own)."""
        payload = {
            "version": MANIFEST_VERSION,
            "settings": config_to_dict(self.settings),
            "target_vertices": self.target_vertices,
        }
        write_text_atomic(self.manifest_path, json.dumps(payload, indent=1) + "\n")

    @property
    def settings(self) -> ShapeSettings:
        if self._settings is None:
            self.load()
        assert self._settings is not None
        return self._settings

    @property
    def records(self) -> dict[str, SpecimenRecord]:
        """Every record (reads the records folder once)."""
        if self._records is None:
            if self._settings is None:
                self.load()
            records = {}
            for path in sorted(self.records_dir.glob("*.json")):
                record = self._read_record(path)
                if record is not None:
                    records[record.specimen] = record
            self._records = records
        return self._records

    def record(self, specimen: str) -> SpecimenRecord | None:
        """One specimen's record, read from its own file (no scan of the others)."""
        if self._records is not None:
            return self._records.get(specimen)
        return self._read_record(self._record_path(specimen))

    def _record_path(self, specimen: str) -> Path:
        return self.records_dir / f"{specimen}.json"

    def _read_record(self, path: Path) -> SpecimenRecord | None:
        try:
            return SpecimenRecord(**json.loads(path.read_text()))
        except FileNotFoundError:
            return None
        except (OSError, ValueError, TypeError) as exc:
            logger.warning("%s: unreadable specimen record (%s); it will be re-prepared", path, exc)
            return None

    def _write_record(self, record: SpecimenRecord) -> None:
        text = json.dumps(asdict(record), indent=1) + "\n"
        write_text_atomic(self._record_path(record.specimen), text)

    def put(self, record: SpecimenRecord) -> None:
        """Store one record (one small atomic write, whatever the number of specimens)."""
        self._write_record(record)
        if self._records is not None:
            self._records[record.specimen] = record

    def remove(self, specimen: str) -> None:
        """Forget a specimen whose input mesh is gone (its cached operators stay, by content)."""
        self._record_path(specimen).unlink(missing_ok=True)
        (self.meshes_dir / f"{specimen}.ply").unlink(missing_ok=True)
        (self.root / "meshes_full" / f"{specimen}.ply").unlink(missing_ok=True)
        if self._records is not None:
            self._records.pop(specimen, None)

    # -- specimens ------------------------------------------------------------------------
    def specimen_ids(self) -> list[str]:
        """Ids of every successfully prepared specimen, sorted."""
        return sorted(key for key, record in self.records.items() if record.ok)

    def failed(self) -> dict[str, str]:
        return {key: r.error or "" for key, r in self.records.items() if not r.ok}

    def mesh(self, specimen: str) -> MeshData:
        record = self.prepared_record(specimen)
        return read_mesh(self.root / record.mesh)

    def fine_mesh(self, specimen: str) -> MeshData | None:
        """The repaired mesh before decimation; None when it was not decimated (or the
        folder was prepared before it was kept: ``prepare`` again adds it)."""
        record = self.prepared_record(specimen)
        if record.fine_mesh is None:
            return None
        path = self.root / record.fine_mesh
        try:
            return read_mesh(path)
        except (OSError, MeshError) as exc:
            logger.warning(
                "%s: full-resolution mesh unreadable (%s); landmarking %s at the prepared "
                "resolution (run prepare again to restore it)",
                path,
                exc,
                specimen,
            )
            return None

    def operators(self, specimen: str) -> ShapeOperators:
        """Cached operators, recomputed from the prepared mesh if the entry is gone or corrupt."""
        record = self.prepared_record(specimen)
        operators = self.cache.load(record.cache_key)
        if operators is None:
            mesh = self.mesh(specimen)
            operators = self.cache.get_or_compute(
                mesh.vertices, mesh.faces, self.settings, source=str(self.root / record.mesh)
            )
        return operators

    def prepared_record(self, specimen: str) -> SpecimenRecord:
        record = self.record(specimen)
        if record is None or not record.ok:
            known = ", ".join(self.specimen_ids()[:10])
            raise ConfigError(
                f"{self.root}: specimen {specimen!r} is not prepared (known: {known} ...)"
            )
        return record
