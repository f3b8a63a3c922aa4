"""``morphvq correspond``: dense point-to-point maps from every target into one reference.

One task per target on the executor (the reference's spectral side is shared once per
worker); each writes ``OUT/<target>.npz`` at once, and a re-run skips targets already
written for the same reference, descriptors and settings.
"""

from __future__ import annotations

import hashlib
import json
from collections.abc import Callable, Sequence
from dataclasses import dataclass
from pathlib import Path

import numpy as np

from ..atomic import atomic_path, ensure_writable_folder, folder_lock, write_text_atomic
from ..config import LandmarkConfig, config_to_dict
from ..errors import ConfigError
from ..executor import Executor, make_executor
from ..matching.estimator import LandmarkTransfer
from ..matching.spectral import SpectralMatcher, SpectralShape
from .descriptors import DescriptorSource
from .workdir import WorkDir

__all__ = ["correspond_workdir", "matcher_from_config"]


def matcher_from_config(config: LandmarkConfig) -> SpectralMatcher:
    """The spectral matcher of a landmark configuration (the same maps landmarking uses)."""
    return LandmarkTransfer.from_config(config).matcher()


@dataclass(frozen=True)
class _CorrespondJob:
    matcher: SpectralMatcher
    reference: str
    reference_side: SpectralShape
    work_dir: str
    model_path: str | None
    out_dir: str
    key: str
    seed: int


def _correspond_target(job: _CorrespondJob, target: str) -> str:
    path = Path(job.out_dir) / f"{target}.npz"
    try:
        with np.load(path, allow_pickle=False) as stored:
            if str(stored["key"]) == job.key:
                return target
    except (OSError, ValueError, KeyError):
        pass
    work = WorkDir(job.work_dir).load()
    source = DescriptorSource(work, job.model_path)
    operators = work.operators(target)
    side = job.matcher.shape(operators, source.get(target, operators), job.seed)
    fmap, p2p = job.matcher.dense_map(job.reference_side, side)
    with atomic_path(path, suffix=".npz") as tmp:
        with open(tmp, "wb") as handle:
            np.savez_compressed(
                handle,
                p2p_to_reference=p2p.astype(np.int32),
                fmap_reference_to_target=fmap.astype(np.float32),
                reference=np.asarray(job.reference),
                target=np.asarray(target),
                key=np.asarray(job.key),
            )
    return target


def correspond_workdir(
    work_dir: str | Path,
    reference: str,
    out_dir: str | Path,
    *,
    model_path: str | Path | None = None,
    targets: Sequence[str] | None = None,
    config: LandmarkConfig = LandmarkConfig(),
    device: str = "auto",
    executor: Executor | None = None,
    progress: Callable[[str], None] | None = None,
) -> Path:
    """Write ``<target>.npz`` with ``p2p_to_reference`` (n_target,) int32 for every target.

    Entry ``i`` is the reference vertex corresponding to target vertex ``i``: any per-vertex
    quantity on the reference (a segmentation, a curve, a patch of semilandmarks) is carried
    to a target by indexing. The refined functional map ``fmap_reference_to_target`` is stored
    too (``(k, k)`` float32), so other quantities can be transferred spectrally.
    """
    work = WorkDir(work_dir).load()
    if work.record(reference) is None or not work.record(reference).ok:
        raise ConfigError(f"{work.root}: reference specimen {reference!r} is not prepared")
    # A bad model fails before any work; the network runs here, on ``device``.
    source = DescriptorSource(work, model_path, device=device).check()
    out_dir = ensure_writable_folder(out_dir, "output folder (--out)")
    target_ids = [t for t in (targets or work.specimen_ids()) if t != reference]
    matcher = matcher_from_config(config)
    seed = int(config.random_state)
    if model_path is not None:
        for sid in [reference, *target_ids]:
            source.get(sid)  # the network once per shape, here; workers read the cache
    reference_ops = work.operators(reference)
    reference_side = matcher.shape(reference_ops, source.get(reference, reference_ops), seed)
    key = hashlib.sha256(
        json.dumps(
            [
                matcher.get_params(),
                reference,
                work.prepared_record(reference).cache_key,
                source.tag,
            ],
            sort_keys=True,
        ).encode()
    ).hexdigest()[:24]
    job = _CorrespondJob(
        matcher,
        reference,
        reference_side,
        str(work.root),
        str(model_path) if model_path else None,
        str(out_dir),
        key,
        seed,
    )
    with folder_lock(out_dir, "output folder (--out)"):
        owned = executor is None
        executor = executor or make_executor(config.n_jobs)
        try:
            for _, target in executor.map_unordered(_correspond_target, target_ids, job):
                if progress:
                    progress(target)
        finally:
            if owned:
                executor.close()
        index = {
            "reference": reference,
            "targets": target_ids,
            "descriptors": source.name,
            "config": config_to_dict(config),
            "format": "npz per target: p2p_to_reference[i] = reference vertex of target vertex i",
        }
        write_text_atomic(out_dir / "index.json", json.dumps(index, indent=1) + "\n")
    return out_dir
