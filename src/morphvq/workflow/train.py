"""``morphvq train``: unsupervised training on the specimens of a prepared work directory."""

from __future__ import annotations

import logging
from collections.abc import Callable, Sequence
from pathlib import Path

from ..atomic import ensure_writable_file
from ..config import TrainConfig
from ..errors import ConfigError
from ..nn.trainer import TrainProgress, TrainResult, train_model
from .workdir import WorkDir

__all__ = ["train_workdir", "training_log_path"]

logger = logging.getLogger(__name__)


def training_log_path(model_path: str | Path) -> Path:
    """Per-step metrics log kept beside the model: ``model.pt`` -> ``model.log.jsonl``."""
    model_path = Path(model_path)
    return model_path.with_name(model_path.stem + ".log.jsonl")


def train_workdir(
    work_dir: str | Path,
    model_path: str | Path,
    config: TrainConfig = TrainConfig(),
    *,
    specimens: Sequence[str] | None = None,
    resume: bool = False,
    progress: Callable[[TrainProgress], None] | None = None,
) -> TrainResult:
    """Train the feature network on prepared specimens (all of them by default).

    The model file carries the network and training configs and the work directory's
    ``ShapeSettings``, so ``landmark`` can check that it is applied to matching operators.
    """
    ensure_writable_file(model_path, "model file (--model)")
    work = WorkDir(work_dir).load()
    ids = list(specimens) if specimens else work.specimen_ids()
    missing = sorted(set(ids) - set(work.specimen_ids()))
    if missing:
        raise ConfigError(f"{work.root}: specimens not prepared: {', '.join(missing)}")
    needed = max(2, config.batch_shapes + config.validation_shapes)
    if len(ids) < needed:
        raise ConfigError(
            f"{work.root}: training needs at least {needed} prepared specimens "
            f"(TrainConfig.batch_shapes={config.batch_shapes}, validation_shapes="
            f"{config.validation_shapes}), got {len(ids)}; lower batch_shapes in a --config "
            "YAML, add specimens, or use the untrained descriptors (--descriptors wks)"
        )
    operators = [work.operators(specimen) for specimen in ids]
    logger.info("training on %d specimens from %s", len(ids), work.root)
    return train_model(
        operators,
        config,
        work.settings,
        model_path,
        resume=resume,
        progress=progress,
        log_path=training_log_path(model_path),
    )
