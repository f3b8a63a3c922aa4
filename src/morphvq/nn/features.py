"""Inference: load a trained model and compute per-vertex descriptors for new shapes."""

from __future__ import annotations

import os
from collections.abc import Iterable
from dataclasses import dataclass

import numpy as np
import torch

from ..config import NetworkConfig, ShapeSettings, TrainConfig, config_from_dict
from ..errors import CheckpointError, ConfigError
from ..geometry.operators import ShapeOperators
from .checkpoint import load_checkpoint
from .convert import input_features, resolve_device, to_numpy, to_tensors
from .diffusion_net import DiffusionNet
from .trainer import CHECKPOINT_KIND

__all__ = ["FeatureExtractor", "ModelMetadata", "compute_features", "load_model"]


@dataclass(frozen=True)
class ModelMetadata:
    """What a saved model was trained with."""

    network: NetworkConfig
    shape_settings: ShapeSettings
    train_config: TrainConfig
    in_channels: int
    epoch: int
    step: int
    complete: bool
    final_loss: float


def load_model(
    path: str | os.PathLike, device: str | torch.device | None = "auto"
) -> tuple[DiffusionNet, ModelMetadata]:
    """Rebuild a trained :class:`DiffusionNet` (in eval mode) from a morphvq checkpoint.

    Raises
    ------
    CheckpointError
        If the file is corrupt, tampered with, foreign, or not a morphvq model.
    """
    device = resolve_device(device)
    state = load_checkpoint(path, map_location=device)
    if not isinstance(state, dict) or state.get("kind") != CHECKPOINT_KIND:
        raise CheckpointError(f"{path}: not a morphvq model checkpoint")
    try:
        network = config_from_dict(NetworkConfig, state["network_config"], f"{path}:network")
        settings = config_from_dict(ShapeSettings, state["shape_settings"], f"{path}:settings")
        train_config = config_from_dict(TrainConfig, state["train_config"], f"{path}:train")
        metadata = ModelMetadata(
            network,
            settings,
            train_config,
            int(state["in_channels"]),
            int(state["epoch"]),
            int(state["step"]),
            bool(state["complete"]),
            float(state["final_loss"]),
        )
        model = DiffusionNet(network, metadata.in_channels)
        # With validation, the model file serves the best epoch's weights (the last epoch's
        # stay in "model", for resuming).
        best = state.get("best") or {}
        model.load_state_dict(best.get("model") or state["model"])
    except (KeyError, ConfigError, RuntimeError) as exc:
        raise CheckpointError(f"{path}: checkpoint content does not match a model ({exc})") from exc
    return model.to(device).eval(), metadata


def compute_features(
    model: DiffusionNet,
    operators: ShapeOperators,
    device: str | torch.device | None = None,
    shape_settings: ShapeSettings | None = None,
) -> np.ndarray:
    """Learned descriptors of one shape, without gradients.

    Parameters
    ----------
    model : DiffusionNet
    operators : ShapeOperators
    device : str or torch.device, optional
        Defaults to the model's device.
    shape_settings : ShapeSettings, optional
        Only for WKS inputs: the energies; defaults to ``n_wks = model.in_channels``.

    Returns
    -------
    (n_vertices, out_channels) float32
    """
    if device is None:
        device = next(model.parameters()).device
    device = resolve_device(device)
    if shape_settings is None:
        shape_settings = (
            ShapeSettings(n_wks=model.in_channels)
            if (model.config.in_features == "wks")
            else ShapeSettings()
        )
    features = input_features(operators, model.config, shape_settings)
    shape = to_tensors(operators, features, device, model.config.n_diffusion_basis, 1)
    was_training = model.training
    model.eval()
    try:
        with torch.no_grad():
            output = model.to(device)(shape)
    finally:
        model.train(was_training)
    return to_numpy(output).astype(np.float32, copy=False)


class FeatureExtractor:
    """Descriptors for many shapes with one loaded model.

    Parameters
    ----------
    model_path : str or path
    device : str, default "auto"
    """

    def __init__(self, model_path: str | os.PathLike, device: str = "auto") -> None:
        self.model_path = model_path
        self.device = device
        self.model_, self.metadata_ = load_model(model_path, device)

    def transform(self, operators: ShapeOperators) -> np.ndarray:
        """(n_vertices, out_channels) float32 descriptors of one shape."""
        return compute_features(
            self.model_, operators, shape_settings=self.metadata_.shape_settings
        )

    def transform_many(self, operators_list: Iterable[ShapeOperators]) -> list[np.ndarray]:
        """Descriptors of every shape, in order."""
        return [self.transform(operators) for operators in operators_list]
