"""Learning core: DiffusionNet, functional-map layers, unsupervised losses and training.

torch is imported only inside this subpackage; :mod:`morphvq.nn.convert` is the one place
where numpy arrays become tensors.
"""

from .checkpoint import CHECKPOINT_FORMAT, CHECKPOINT_VERSION, load_checkpoint, save_checkpoint
from .convert import ShapeTensors, input_features, resolve_device, to_numpy, to_tensors
from .diffusion_net import DiffusionNet, DiffusionNetBlock, GradientFeatures, SpectralDiffusion
from .features import FeatureExtractor, ModelMetadata, compute_features, load_model
from .fmap_layers import (
    PairMaps,
    SampledBasis,
    complex_coefficients,
    pairwise_maps,
    regularized_fmap,
    resolvent_mask,
    sample_basis,
    soft_fmaps,
    spectral_coefficients,
)
from .losses import orthogonality_error, unsupervised_loss
from .trainer import Trainer, TrainProgress, TrainResult, random_rotation, train_model

__all__ = [
    "CHECKPOINT_FORMAT",
    "CHECKPOINT_VERSION",
    "DiffusionNet",
    "DiffusionNetBlock",
    "FeatureExtractor",
    "GradientFeatures",
    "ModelMetadata",
    "PairMaps",
    "SampledBasis",
    "ShapeTensors",
    "SpectralDiffusion",
    "TrainProgress",
    "TrainResult",
    "Trainer",
    "complex_coefficients",
    "compute_features",
    "input_features",
    "load_checkpoint",
    "load_model",
    "orthogonality_error",
    "pairwise_maps",
    "random_rotation",
    "regularized_fmap",
    "resolve_device",
    "resolvent_mask",
    "sample_basis",
    "save_checkpoint",
    "soft_fmaps",
    "spectral_coefficients",
    "to_numpy",
    "to_tensors",
    "train_model",
    "unsupervised_loss",
]
