"""``morphvq correspond``: dense point-to-point maps from every target into one reference."""

from __future__ import annotations

import json
from collections.abc import Sequence
from pathlib import Path

import numpy as np

from ..atomic import atomic_path, write_text_atomic
from ..config import LandmarkConfig, config_to_dict
from ..errors import ConfigError
from ..io.landmarks import LandmarkSet
from ..matching.estimator import LandmarkTransfer
from .descriptors import DescriptorSource
from .workdir import WorkDir

__all__ = ["correspond_workdir"]


def correspond_workdir(
    work_dir: str | Path,
    reference: str,
    out_dir: str | Path,
    *,
    model_path: str | Path | None = None,
    targets: Sequence[str] | None = None,
    config: LandmarkConfig = LandmarkConfig(),
) -> Path:
    """Write ``<target>.npz`` with ``p2p_to_reference`` (n_target,) int32 for every target.

    Entry ``i`` is the reference vertex corresponding to target vertex ``i``: any per-vertex
    quantity on the reference (a segmentation, a curve, a patch of semilandmarks) is carried
    to a target by indexing. The refined functional map ``fmap_reference_to_target`` is stored
    too (``(k, k)`` float32), so other quantities can be transferred spectrally.
    """
    work = WorkDir(work_dir).load()
    if reference not in work.specimen_ids():
        raise ConfigError(f"{work.root}: reference specimen {reference!r} is not prepared")
    out_dir = Path(out_dir)
    source = DescriptorSource(work, model_path)
    target_ids = [t for t in (targets or work.specimen_ids()) if t != reference]
    reference_ops = work.operators(reference)
    reference_mesh = work.mesh(reference)
    # The estimator needs landmarks to fit; dense maps only use the reference's spectral side,
    # so one anchor point (its first vertex) stands in for them.
    anchor = LandmarkSet(reference_mesh.vertices[:1], ("anchor",), name=reference)
    estimator = LandmarkTransfer.from_config(config).fit(
        [reference_ops],
        [reference_mesh.vertices],
        [reference_mesh.faces],
        [anchor],
        [source.get(reference, reference_ops)],
    )
    for target in target_ids:
        operators = work.operators(target)
        fmap, p2p = estimator.dense_maps(0, operators, source.get(target, operators))
        with atomic_path(out_dir / f"{target}.npz", suffix=".npz") as tmp:
            with open(tmp, "wb") as handle:
                np.savez_compressed(
                    handle,
                    p2p_to_reference=p2p.astype(np.int32),
                    fmap_reference_to_target=fmap.astype(np.float32),
                    reference=np.asarray(reference),
                    target=np.asarray(target),
                )
    index = {
        "reference": reference,
        "targets": target_ids,
        "descriptors": source.name,
        "config": config_to_dict(config),
        "format": "npz per target: p2p_to_reference[i] = reference vertex of target vertex i",
    }
    write_text_atomic(out_dir / "index.json", json.dumps(index, indent=1) + "\n")
    return out_dir
