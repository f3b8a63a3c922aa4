"""Precompute operators for many meshes in a process pool, each a pure per-mesh job."""

from __future__ import annotations

import logging
import time
from collections.abc import Callable, Sequence
from dataclasses import dataclass
from pathlib import Path

import numpy as np

from ..config import ShapeSettings
from ..errors import MeshError
from ..executor import make_executor
from .cache import OperatorCache, operator_cache_key

__all__ = ["PrecomputeOutcome", "precompute_operators"]

logger = logging.getLogger(__name__)


@dataclass(frozen=True)
class PrecomputeOutcome:
    """What happened to one mesh: its cache key, seconds spent, and an error line if any."""

    name: str
    key: str
    seconds: float
    cached: bool
    error: str | None = None


def _precompute_one(shared: tuple[str, ShapeSettings], item: tuple) -> PrecomputeOutcome:
    cache_dir, settings = shared
    name, vertices, faces = item
    started = time.perf_counter()
    cache = OperatorCache(cache_dir)
    key = operator_cache_key(vertices, faces, settings)
    if cache.load(key) is not None:
        return PrecomputeOutcome(name, key, time.perf_counter() - started, cached=True)
    try:
        cache.get_or_compute(vertices, faces, settings, source=name)
    except MeshError as exc:
        return PrecomputeOutcome(name, key, time.perf_counter() - started, False, str(exc))
    return PrecomputeOutcome(name, key, time.perf_counter() - started, cached=False)


def precompute_operators(
    meshes: Sequence[tuple[str, np.ndarray, np.ndarray]],
    cache_dir: str | Path,
    settings: ShapeSettings = ShapeSettings(),
    n_jobs: int | None = None,
    progress: Callable[[PrecomputeOutcome], None] | None = None,
) -> list[PrecomputeOutcome]:
    """Fill the cache for every ``(name, vertices, faces)``; failures are reported, not raised.

    Parameters
    ----------
    meshes : sequence of (name, (n, 3) float64, (m, 3) int64)
    cache_dir : path
    settings : ShapeSettings
    n_jobs : int, optional
        Worker processes (-1, the default: all available cores; 1 runs in this process).
    progress : callable, optional
        Called with each finished :class:`PrecomputeOutcome` (the CLI drives a bar with it).

    Returns
    -------
    list of PrecomputeOutcome, in input order
    """
    outcomes: list[PrecomputeOutcome | None] = [None] * len(meshes)
    with make_executor(n_jobs if n_jobs is not None else -1) as executor:
        shared = (str(cache_dir), settings)
        for index, outcome in executor.map_unordered(_precompute_one, meshes, shared):
            outcomes[index] = outcome
            if progress:
                progress(outcome)
    return outcomes  # type: ignore[return-value]
