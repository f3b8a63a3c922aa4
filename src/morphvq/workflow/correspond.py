"""``morphvq correspond``: dense point-to-point maps from every target into one reference.

One task per target on the executor (the reference's spectral side is shared once per
worker); each writes ``OUT/<target>.npz`` at once, and a re-run skips targets already
written for the same reference, descriptors and settings.

On bilaterally symmetric bones (skulls) the maps get what landmarking gets, from the same
``symmetry`` / ``extrinsic`` settings of the :class:`~morphvq.config.LandmarkConfig`
(:mod:`morphvq.matching.dense`): with the defaults, a target with a mirror symmetry has the
reference posed (mirrored back when the intrinsic map swaps sides) and deformed onto it, and
its map is read off the deformed reference; other bones keep the intrinsic map.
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
from ..geometry.mesh_check import specimen_size
from ..matching.dense import DenseSettings, dense_correspondence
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
    reference_vertices: np.ndarray
    reference_size: float
    settings: DenseSettings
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
    vertices = np.asarray(work.mesh(target).vertices, dtype=np.float64)
    fmap = job.matcher.fmaps([job.reference_side], side)[0]
    dense = dense_correspondence(
        fmap,
        job.reference_side,
        job.reference_vertices,
        side,
        vertices,
        job.reference_size,
        mirror=job.settings.mirror(vertices, job.seed),
        settings=job.settings,
    )
    p2p = dense.p2p_to_reference()
    with atomic_path(path, suffix=".npz") as tmp:
        with open(tmp, "wb") as handle:
            np.savez_compressed(
                handle,
                p2p_to_reference=p2p.astype(np.int32),
                fmap_reference_to_target=fmap.astype(np.float32),
                symmetric=np.asarray(dense.symmetric),
                mirrored=np.asarray(dense.mirrored),
                refined=np.asarray(dense.refined),
                fit=np.asarray(dense.fit, dtype=np.float64),
                reference=np.asarray(job.reference),
                target=np.asarray(target),
                key=np.asarray(job.key),
            )
    return target


def _map_flags(out_dir: Path, target: str) -> dict:
    """What ``index.json`` says of one target's map (read back from its npz)."""
    try:
        with np.load(out_dir / f"{target}.npz", allow_pickle=False) as stored:
            fit = float(stored["fit"])
            return {
                "symmetric": bool(stored["symmetric"]),
                "mirrored": bool(stored["mirrored"]),
                "refined": bool(stored["refined"]),
                "fit": fit if np.isfinite(fit) else None,
            }
    except (OSError, ValueError, KeyError):
        return {}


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

    On a symmetric target (``config.symmetry``, ``config.extrinsic``: see
    :mod:`morphvq.matching.dense`) the map keeps left and right: each npz also holds
    ``symmetric`` (a mirror symmetry was found), ``mirrored`` (the intrinsic map swapped sides
    and was mirrored back), ``refined`` (read off the reference posed and deformed onto the
    target: entry ``i`` is then the deformed reference's vertex nearest to target vertex
    ``i``) and ``fit`` (the deformed reference's mean distance to the target over the
    reference's size; NaN when not refined); ``index.json`` lists them per target. The
    fmap is the intrinsic one in every case.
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
    reference_mesh = work.mesh(reference)
    settings = DenseSettings.from_config(config)
    key = hashlib.sha256(
        json.dumps(
            [
                matcher.get_params(),
                settings.params(),
                seed,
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
        np.asarray(reference_mesh.vertices, dtype=np.float64),
        specimen_size(reference_mesh.vertices, reference_mesh.faces),
        settings,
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
            "maps": {target: _map_flags(out_dir, target) for target in target_ids},
        }
        write_text_atomic(out_dir / "index.json", json.dumps(index, indent=1) + "\n")
    return out_dir
