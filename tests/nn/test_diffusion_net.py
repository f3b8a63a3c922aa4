"""DiffusionNet: shapes, diffusion and gradient features, dropout, gradients to every parameter."""

from __future__ import annotations

import numpy as np
import pytest
import torch

from morphvq.config import LossWeights, NetworkConfig
from morphvq.nn import (
    DiffusionNet,
    SpectralDiffusion,
    input_features,
    pairwise_maps,
    to_tensors,
    unsupervised_loss,
)
from morphvq.nn.diffusion_net import sparse_product


def _shape(operators, network, settings):
    return to_tensors(operators, input_features(operators, network, settings))


def test_output_has_one_row_per_vertex(train_operators, shape_settings, small_network):
    shape = _shape(train_operators[0], small_network, shape_settings)
    net = DiffusionNet(small_network, shape_settings.n_wks)
    out = net(shape)
    assert out.shape == (shape.n_vertices, small_network.out_channels)
    assert torch.isfinite(out).all()


def test_xyz_input_has_three_channels(train_operators, shape_settings):
    network = NetworkConfig(
        in_features="xyz", width=8, n_blocks=1, out_channels=4, n_diffusion_basis=40
    )
    shape = _shape(train_operators[0], network, shape_settings)
    assert shape.features.shape == (shape.n_vertices, 3)
    assert DiffusionNet(network, 3)(shape).shape == (shape.n_vertices, 4)
    with pytest.raises(ValueError, match="input channels"):
        DiffusionNet(network, 5)(shape)


def test_spectral_diffusion_at_time_zero_is_the_basis_projection(
    train_operators, shape_settings, small_network
):
    shape = _shape(train_operators[0], small_network, shape_settings)
    diffusion = SpectralDiffusion(2)
    coefficients = torch.randn(40, 2, generator=torch.Generator().manual_seed(0))
    signal = shape.evecs @ coefficients  # band-limited: exactly representable
    with torch.no_grad():
        diffusion.time.zero_()
        assert torch.allclose(diffusion(signal, shape), signal, atol=1e-3)
        diffusion.time.fill_(0.05)
        smoothed = diffusion(signal, shape)
    energy = lambda x: float((shape.mass[:, None] * x**2).sum())  # noqa: E731
    assert energy(smoothed) < energy(signal)


def test_sparse_product_backward_matches_dense(train_operators, shape_settings, small_network):
    shape = _shape(train_operators[0], small_network, shape_settings)
    x = torch.randn(shape.n_vertices, 3, dtype=torch.float32, requires_grad=True)
    weight = torch.randn(2 * shape.n_vertices, 3)
    (sparse_product(shape.gradient, shape.gradient_t, x) * weight).sum().backward()
    expected = shape.gradient.to_dense().T @ weight
    assert torch.allclose(x.grad, expected, atol=1e-4)


def test_gradient_features_are_orientation_aware(train_operators, shape_settings, small_network):
    shape = _shape(train_operators[0], small_network, shape_settings)
    torch.manual_seed(0)
    net = DiffusionNet(small_network, shape_settings.n_wks)
    with torch.no_grad():
        assert not torch.allclose(net(shape), net(shape.mirror()), atol=1e-5)
    plain = NetworkConfig(
        width=16, n_blocks=2, out_channels=16, n_diffusion_basis=40, with_gradient_features=False
    )
    net = DiffusionNet(plain, shape_settings.n_wks)
    with torch.no_grad():
        assert torch.allclose(net(shape), net(shape.mirror()))


def test_dropout_applies_in_training_only(train_operators, shape_settings):
    network = NetworkConfig(
        width=16, n_blocks=2, out_channels=8, dropout=0.5, n_diffusion_basis=40, mlp_hidden_layers=2
    )
    shape = _shape(train_operators[0], network, shape_settings)
    net = DiffusionNet(network, shape_settings.n_wks)
    assert sum(isinstance(m, torch.nn.Dropout) for m in net.modules()) == 4
    with torch.no_grad():
        net.train()
        assert not torch.allclose(net(shape), net(shape))
        net.eval()
        assert torch.equal(net(shape), net(shape))


def test_width_blocks_and_hidden_layers_are_settings(shape_settings):
    def count(**kwargs):
        return sum(p.numel() for p in DiffusionNet(NetworkConfig(**kwargs), 32).parameters())

    assert count(width=16, n_blocks=2) < count(width=32, n_blocks=2)
    assert count(width=16, n_blocks=2) < count(width=16, n_blocks=3)
    assert count(width=16, mlp_hidden_layers=1) < count(width=16, mlp_hidden_layers=2)


def test_gradients_reach_every_parameter(train_operators, shape_settings, small_network):
    shapes = [_shape(o, small_network, shape_settings) for o in train_operators[:3]]
    shapes[1] = shapes[1].mirror()
    torch.manual_seed(0)
    net = DiffusionNet(small_network, shape_settings.n_wks)
    features = [net(s) for s in shapes]
    maps = pairwise_maps(
        features,
        shapes,
        n_basis=15,
        n_complex_basis=10,
        lam=100.0,
        gamma=0.5,
        alpha=10.0,
        n_samples=200,
        rng=np.random.default_rng(0),
    )
    terms = unsupervised_loss(maps, LossWeights(bijectivity=1.0))
    terms["total"].backward()
    for name, parameter in net.named_parameters():
        assert parameter.grad is not None, name
        assert torch.isfinite(parameter.grad).all(), name
        assert parameter.grad.abs().sum() > 0, name
