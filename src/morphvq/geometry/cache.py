"""Content-addressed on-disk cache of :class:`ShapeOperators`.

The key hashes the vertex bytes, face bytes, the settings and the format version, so a
changed mesh or setting can never be served stale operators (keying by file name can).
Entries are written atomically and carry a digest of their payload that is verified on
read; an unreadable or corrupt entry is recomputed with a warning, never trusted.
"""

from __future__ import annotations

import dataclasses
import hashlib
import json
import logging
import zipfile
from pathlib import Path

import numpy as np
import scipy.sparse as sp

from ..atomic import atomic_path
from ..config import ShapeSettings
from .operators import ShapeOperators
from .precompute import compute_operators

__all__ = ["CACHE_FORMAT_VERSION", "OperatorCache", "operator_cache_key"]

logger = logging.getLogger(__name__)

CACHE_FORMAT_VERSION = 1
_SPARSE_FIELDS = ("laplacian", "grad_x", "grad_y")


def operator_cache_key(vertices: np.ndarray, faces: np.ndarray, settings: ShapeSettings) -> str:
    """SHA-256 over mesh bytes, settings and cache format version."""
    digest = hashlib.sha256()
    digest.update(f"morphvq-operators-v{CACHE_FORMAT_VERSION}".encode())
    digest.update(np.ascontiguousarray(vertices, dtype=np.float64).tobytes())
    digest.update(np.ascontiguousarray(faces, dtype=np.int64).tobytes())
    digest.update(json.dumps(dataclasses.asdict(settings), sort_keys=True).encode())
    return digest.hexdigest()


def _payload_digest(arrays: dict[str, np.ndarray]) -> str:
    digest = hashlib.sha256()
    for name in sorted(arrays):
        digest.update(name.encode())
        digest.update(np.ascontiguousarray(arrays[name]).tobytes())
    return digest.hexdigest()


def _to_arrays(operators: ShapeOperators) -> dict[str, np.ndarray]:
    arrays: dict[str, np.ndarray] = {}
    for field in dataclasses.fields(ShapeOperators):
        value = getattr(operators, field.name)
        if field.name in _SPARSE_FIELDS:
            matrix = sp.csr_matrix(value)
            arrays[f"{field.name}.data"] = matrix.data
            arrays[f"{field.name}.indices"] = matrix.indices
            arrays[f"{field.name}.indptr"] = matrix.indptr
            arrays[f"{field.name}.shape"] = np.asarray(matrix.shape, dtype=np.int64)
        else:
            arrays[field.name] = np.asarray(value)
    return arrays


def _from_arrays(arrays: dict[str, np.ndarray]) -> ShapeOperators:
    values = {}
    for field in dataclasses.fields(ShapeOperators):
        if field.name in _SPARSE_FIELDS:
            shape = tuple(int(s) for s in arrays[f"{field.name}.shape"])
            values[field.name] = sp.csr_matrix(
                (
                    arrays[f"{field.name}.data"],
                    arrays[f"{field.name}.indices"],
                    arrays[f"{field.name}.indptr"],
                ),
                shape=shape,
            )
        elif field.name == "scale":
            values[field.name] = float(arrays[field.name])
        else:
            values[field.name] = arrays[field.name]
    return ShapeOperators(**values)


class OperatorCache:
    """A folder of ``<key>.npz`` operator files.

    Parameters
    ----------
    directory : path
        Created on first write.
    """

    def __init__(self, directory: str | Path):
        self.directory = Path(directory)

    def path_for(self, key: str) -> Path:
        return self.directory / f"{key}.npz"

    def load(self, key: str) -> ShapeOperators | None:
        """Operators stored under ``key``, or None when absent or corrupt (with a warning)."""
        path = self.path_for(key)
        if not path.exists():
            return None
        try:
            with np.load(path, allow_pickle=False) as stored:
                arrays = {name: stored[name] for name in stored.files}
            expected = str(arrays.pop("__digest__"))
            if _payload_digest(arrays) != expected:
                raise ValueError("payload digest mismatch")
            return _from_arrays(arrays)
        except (OSError, ValueError, KeyError, zipfile.BadZipFile, EOFError) as exc:
            logger.warning("cache entry %s is unreadable (%s); recomputing", path, exc)
            return None

    def n_eigenpairs(self, key: str | None) -> int | None:
        """Eigenpairs stored under ``key`` (reads only the eigenvalues); None when absent."""
        if key is None:
            return None
        try:
            with np.load(self.path_for(key), allow_pickle=False) as stored:
                return int(stored["evals"].shape[0])
        except (OSError, ValueError, KeyError, zipfile.BadZipFile, EOFError):
            return None

    def store(self, key: str, operators: ShapeOperators) -> Path:
        """Write ``operators`` atomically under ``key``."""
        arrays = _to_arrays(operators)
        arrays["__digest__"] = np.asarray(_payload_digest(arrays))
        path = self.path_for(key)
        with atomic_path(path, suffix=".npz") as tmp:
            with open(tmp, "wb") as handle:
                np.savez(handle, **arrays)
        return path

    def get_or_compute(
        self,
        vertices: np.ndarray,
        faces: np.ndarray,
        settings: ShapeSettings = ShapeSettings(),
        source: str | None = None,
    ) -> ShapeOperators:
        """Cached operators of a mesh, computing and storing them on a miss."""
        key = operator_cache_key(vertices, faces, settings)
        operators = self.load(key)
        if operators is None:
            operators = compute_operators(vertices, faces, settings, source=source)
            self.store(key, operators)
        return operators
