"""Per-shape descriptors for matching, computed once per (shape, model) and cached on disk.

Either the untrained baseline (WKS) or a trained network's features. The cache key joins the
operators' content key with the model file's digest, so retraining never serves stale
features, and adding landmarks to the templates re-uses everything.
"""

from __future__ import annotations

import hashlib
import logging
from pathlib import Path

import numpy as np

from ..atomic import atomic_path
from ..errors import ConfigError
from ..geometry.descriptors import wks
from ..geometry.operators import ShapeOperators
from .workdir import WorkDir

__all__ = ["DescriptorSource"]

logger = logging.getLogger(__name__)


class DescriptorSource:
    """Descriptors of the specimens of one work directory.

    Parameters
    ----------
    work : WorkDir
    model_path : path, optional
        A trained model; None selects the WKS baseline.
    device : str
    """

    def __init__(self, work: WorkDir, model_path: str | Path | None = None, device: str = "auto"):
        self.work = work
        self.model_path = Path(model_path) if model_path else None
        self.device = device
        self._extractor = None
        if self.model_path is None:
            settings = work.settings
            self.tag = f"wks-{settings.n_wks}-{settings.wks_variance_factor}"
        else:
            if not self.model_path.exists():
                raise ConfigError(f"{self.model_path}: model file not found; run `morphvq train`")
            if self.model_path.is_dir():
                raise ConfigError(
                    f"{self.model_path}: --model is a folder; pass the model file (.pt) inside it"
                )
            digest = hashlib.sha256(self.model_path.read_bytes()).hexdigest()[:20]
            self.tag = f"model-{digest}"
        self.directory = work.root / "features" / self.tag

    @property
    def name(self) -> str:
        return "wks" if self.model_path is None else f"model:{self.model_path.name}"

    def check(self) -> DescriptorSource:
        """Load the model now, so a bad file fails before any work (CheckpointError)."""
        if self.model_path is not None:
            self._load_extractor()
        return self

    def _load_extractor(self):
        if self._extractor is None:
            from ..nn.features import FeatureExtractor

            self._extractor = FeatureExtractor(self.model_path, device=self.device)
            trained = self._extractor.metadata_.shape_settings
            if trained != self.work.settings:
                logger.warning(
                    "%s was trained with %s but %s was prepared with %s; features may be poor",
                    self.model_path,
                    trained,
                    self.work.root,
                    self.work.settings,
                )
        return self._extractor

    def compute(self, operators: ShapeOperators) -> np.ndarray:
        """(n_vertices, d) float32 descriptors, without touching the cache."""
        if self.model_path is None:
            settings = self.work.settings
            return wks(
                operators.evals, operators.evecs, settings.n_wks, settings.wks_variance_factor
            ).astype(np.float32)
        return self._load_extractor().transform(operators)

    def get(self, specimen: str, operators: ShapeOperators | None = None) -> np.ndarray:
        """Cached descriptors of one specimen (computed and stored on a miss).

        WKS is one matrix product (about 0.06 s at 12k vertices), cheaper than reading 12 MB
        back from disk, so only learned features are stored.
        """
        if self.model_path is None:
            return self.compute(
                operators if operators is not None else self.work.operators(specimen)
            )
        key = self.work.prepared_record(specimen).cache_key
        path = self.directory / f"{key}.npy"
        if path.exists():
            try:
                return np.load(path, allow_pickle=False)
            except (OSError, ValueError) as exc:
                logger.warning("descriptor cache %s unreadable (%s); recomputing", path, exc)
        if operators is None:
            operators = self.work.operators(specimen)
        values = self.compute(operators)
        with atomic_path(path, suffix=".npy") as tmp:
            np.save(tmp, values)
        return values
