"""DiffusionNet (Sharp et al. 2022), written from its formulas.

Each block of width ``c`` reads per-vertex features ``x`` (n, c) and returns ``x + mlp(...)``:

- spectral diffusion with a learned time per channel, ``t >= 0``:
  ``h = Phi (exp(-lambda t) * (Phi^T M x))``;
- gradient features: the tangent gradient ``g = G_x h + i G_y h`` per channel, a learned
  complex-linear map ``A`` mixing channels, and ``tanh(Re(g * conj(A g)))``;
- a per-vertex MLP on ``[x, h, gradient features]`` with ``mlp_hidden_layers`` hidden layers
  of width ``c``, ReLU and dropout between layers (so dropout acts whenever it is > 0).

The network is ``linear(c_in -> width)``, ``n_blocks`` blocks, ``linear(width -> out)``.
"""

from __future__ import annotations

import math

import torch
from torch import nn

from ..config import NetworkConfig
from .convert import ShapeTensors

__all__ = ["DiffusionNet", "DiffusionNetBlock", "SpectralDiffusion", "GradientFeatures"]

_TIME_RANGE = (1e-3, 1e-1)


class _SparseProduct(torch.autograd.Function):
    """``S @ x`` for a constant sparse ``S`` whose transpose is supplied for the backward."""

    @staticmethod
    def forward(ctx, matrix, matrix_t, dense):  # noqa: D102
        ctx.matrix_t = matrix_t
        return torch.sparse.mm(matrix, dense)

    @staticmethod
    def backward(ctx, grad_output):  # noqa: D102
        return None, None, torch.sparse.mm(ctx.matrix_t, grad_output)


def sparse_product(matrix: torch.Tensor, matrix_t: torch.Tensor, dense: torch.Tensor):
    """Differentiable (in ``dense``) sparse-dense product."""
    return _SparseProduct.apply(matrix, matrix_t, dense)


class SpectralDiffusion(nn.Module):
    """Heat diffusion in the truncated eigenbasis with one learned time per channel.

    The time is ``|theta|`` (so ``t >= 0`` and the gradient never vanishes, unlike a clamp at
    0); channels start log-spaced between ``_TIME_RANGE`` (unit-area shapes, so from local to
    near-global smoothing).
    """

    def __init__(self, channels: int, n_basis: int | None = None) -> None:
        super().__init__()
        low, high = _TIME_RANGE
        self.time = nn.Parameter(torch.logspace(math.log10(low), math.log10(high), channels))
        self.n_basis = n_basis

    def forward(self, x: torch.Tensor, shape: ShapeTensors) -> torch.Tensor:
        evecs, evals = shape.evecs, shape.evals
        if self.n_basis is not None and self.n_basis < evals.shape[0]:
            evecs, evals = evecs[:, : self.n_basis], evals[: self.n_basis]
        time = self.time.abs()
        coefficients = evecs.T @ (shape.mass[:, None] * x)  # (k, c)
        decay = torch.exp(-evals[:, None] * time[None, :])
        return evecs @ (decay * coefficients)


class GradientFeatures(nn.Module):
    """``tanh(Re(g * conj(A g)))`` per channel, ``A = A_re + i A_im`` learned (c x c)."""

    def __init__(self, channels: int) -> None:
        super().__init__()
        self.real = nn.Linear(channels, channels, bias=False)
        self.imag = nn.Linear(channels, channels, bias=False)

    def forward(self, x: torch.Tensor, shape: ShapeTensors) -> torch.Tensor:
        n = shape.n_vertices
        stacked = sparse_product(shape.gradient, shape.gradient_t, x)
        grad_x, grad_y = stacked[:n], stacked[n:]
        rotated_x = self.real(grad_x) - self.imag(grad_y)
        rotated_y = self.real(grad_y) + self.imag(grad_x)
        return torch.tanh(grad_x * rotated_x + grad_y * rotated_y)


class DiffusionNetBlock(nn.Module):
    """Diffusion, gradient features, per-vertex MLP, residual connection."""

    def __init__(
        self,
        width: int,
        hidden_layers: int = 1,
        dropout: float = 0.0,
        with_gradient_features: bool = True,
        n_basis: int | None = None,
    ) -> None:
        super().__init__()
        self.diffusion = SpectralDiffusion(width, n_basis)
        self.gradient_features = GradientFeatures(width) if with_gradient_features else None
        n_inputs = 3 if with_gradient_features else 2
        layers: list[nn.Module] = []
        size = n_inputs * width
        for _ in range(hidden_layers):
            layers += [nn.Linear(size, width), nn.ReLU()]
            if dropout > 0:
                layers.append(nn.Dropout(dropout))
            size = width
        layers.append(nn.Linear(size, width))
        self.mlp = nn.Sequential(*layers)

    def forward(self, x: torch.Tensor, shape: ShapeTensors) -> torch.Tensor:
        diffused = self.diffusion(x, shape)
        parts = [x, diffused]
        if self.gradient_features is not None:
            parts.append(self.gradient_features(diffused, shape))
        return x + self.mlp(torch.cat(parts, dim=-1))


class DiffusionNet(nn.Module):
    """Per-vertex descriptors for one shape: ``(n, in_channels) -> (n, out_channels)``.

    Parameters
    ----------
    config : NetworkConfig
    in_channels : int
        Width of the input features (``ShapeSettings.n_wks`` for WKS, 3 for xyz).

    Examples
    --------
    >>> net = DiffusionNet(NetworkConfig(width=8, n_blocks=1, out_channels=4), in_channels=3)
    >>> sum(p.numel() for p in net.parameters()) > 0
    True
    """

    def __init__(self, config: NetworkConfig, in_channels: int) -> None:
        super().__init__()
        self.config = config
        self.in_channels = int(in_channels)
        self.first = nn.Linear(self.in_channels, config.width)
        self.blocks = nn.ModuleList(
            DiffusionNetBlock(
                config.width,
                config.mlp_hidden_layers,
                config.dropout,
                config.with_gradient_features,
                config.n_diffusion_basis,
            )
            for _ in range(config.n_blocks)
        )
        self.last = nn.Linear(config.width, config.out_channels)

    def forward(self, shape: ShapeTensors) -> torch.Tensor:
        """Descriptors of ``shape`` from ``shape.features``: (n, out_channels) float32."""
        if shape.features.shape[1] != self.in_channels:
            raise ValueError(
                f"the network expects {self.in_channels} input channels, the shape has "
                f"{shape.features.shape[1]} (was it prepared with other ShapeSettings?)"
            )
        x = self.first(shape.features)
        for block in self.blocks:
            x = block(x, shape)
        return self.last(x)
