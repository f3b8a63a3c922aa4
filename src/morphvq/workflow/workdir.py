"""The work directory: prepared meshes, the operator cache and a manifest that ties them.

Layout::

    WORK_DIR/manifest.json        one record per specimen (source, repairs, cache key, error)
    WORK_DIR/meshes/<id>.ply      prepared mesh, still in the input mesh's own frame and units
    WORK_DIR/operators/<key>.npz  content-addressed spectral operators
    WORK_DIR/prepare_report.csv   per-mesh check before/after repair

The manifest is rewritten atomically after every specimen, so an interrupted ``prepare``
resumes where it stopped.
"""

from __future__ import annotations

import json
import logging
from dataclasses import asdict, dataclass, field
from pathlib import Path
from typing import Any

from ..atomic import write_text_atomic
from ..config import ShapeSettings, config_from_dict, config_to_dict
from ..errors import ConfigError
from ..geometry.cache import OperatorCache
from ..geometry.operators import ShapeOperators
from ..io.meshes import MeshData, read_mesh

__all__ = ["SpecimenRecord", "WorkDir", "MANIFEST_VERSION"]

logger = logging.getLogger(__name__)

MANIFEST_VERSION = 1


@dataclass
class SpecimenRecord:
    """What ``prepare`` did to one input mesh."""

    specimen: str
    source: str
    source_sha256: str
    mesh: str | None = None  # prepared mesh, relative to the work directory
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
    def exists(self) -> bool:
        return self.manifest_path.exists()

    def load(self) -> WorkDir:
        """Read the manifest; raise a clear error when the folder was never prepared."""
        if not self.manifest_path.exists():
            raise ConfigError(
                f"{self.root}: not a prepared work directory (no manifest.json); "
                f"run `morphvq prepare MESH_DIR --work {self.root}` first"
            )
        try:
            data = json.loads(self.manifest_path.read_text())
        except (OSError, json.JSONDecodeError) as exc:
            raise ConfigError(f"{self.manifest_path}: unreadable manifest ({exc})") from exc
        if data.get("version") != MANIFEST_VERSION:
            raise ConfigError(
                f"{self.manifest_path}: manifest version {data.get('version')} is not "
                f"{MANIFEST_VERSION}; re-run `morphvq prepare`"
            )
        self._settings = config_from_dict(ShapeSettings, data["settings"], str(self.manifest_path))
        self.target_vertices = data.get("target_vertices")
        self._records = {key: SpecimenRecord(**value) for key, value in data["specimens"].items()}
        return self

    def initialise(self, settings: ShapeSettings, target_vertices: int | None) -> None:
        """Start a manifest, or keep the existing records if they used the same settings."""
        if self.exists():
            self.load()
            if self._settings == settings and self.target_vertices == target_vertices:
                return
            logger.info("%s: settings changed, specimens will be re-prepared", self.root)
        self._settings = settings
        self.target_vertices = target_vertices
        self._records = {}
        self.save()

    def save(self) -> None:
        payload = {
            "version": MANIFEST_VERSION,
            "settings": config_to_dict(self.settings),
            "target_vertices": self.target_vertices,
            "specimens": {key: asdict(record) for key, record in sorted(self.records.items())},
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
        if self._records is None:
            self.load()
        assert self._records is not None
        return self._records

    def put(self, record: SpecimenRecord) -> None:
        self.records[record.specimen] = record
        self.save()

    # -- specimens ------------------------------------------------------------------------
    def specimen_ids(self) -> list[str]:
        """Ids of every successfully prepared specimen, sorted."""
        return sorted(key for key, record in self.records.items() if record.ok)

    def failed(self) -> dict[str, str]:
        return {key: r.error or "" for key, r in self.records.items() if not r.ok}

    def mesh(self, specimen: str) -> MeshData:
        record = self._record(specimen)
        return read_mesh(self.root / record.mesh)

    def operators(self, specimen: str) -> ShapeOperators:
        """Cached operators, recomputed from the prepared mesh if the entry is gone or corrupt."""
        record = self._record(specimen)
        operators = self.cache.load(record.cache_key)
        if operators is None:
            mesh = self.mesh(specimen)
            operators = self.cache.get_or_compute(
                mesh.vertices, mesh.faces, self.settings, source=str(self.root / record.mesh)
            )
        return operators

    def _record(self, specimen: str) -> SpecimenRecord:
        record = self.records.get(specimen)
        if record is None or not record.ok:
            known = ", ".join(self.specimen_ids()[:10])
            raise ConfigError(
                f"{self.root}: specimen {specimen!r} is not prepared (known: {known} ...)"
            )
        return record
