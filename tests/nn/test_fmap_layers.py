"""Functional-map layers: solver, soft maps, complex branch, mirror augmentation."""

from __future__ import annotations

import numpy as np
import pytest
import torch

from morphvq.config import NetworkConfig
from morphvq.nn import (
    complex_coefficients,
    input_features,
    orthogonality_error,
    pairwise_maps,
    regularized_fmap,
    resolvent_mask,
    sample_basis,
    soft_fmaps,
    spectral_coefficients,
    to_tensors,
)
from morphvq.nn.fmap_layers import SampledBasis

WKS = NetworkConfig(in_features="wks")


def _tensors(operators, settings):
    return to_tensors(operators, input_features(operators, WKS, settings))


def test_resolvent_mask_is_zero_on_equal_eigenvalues_and_positive_elsewhere():
    evals = torch.tensor([0.0, 1.0, 4.0, 9.0])
    mask = resolvent_mask(evals, evals)
    assert mask.shape == (4, 4)
    assert torch.allclose(mask.diagonal(), torch.zeros(4))
    off = mask[~torch.eye(4, dtype=torch.bool)]
    assert torch.all(off > 0)
    assert torch.allclose(mask, mask.T)


def test_solver_without_regularisation_recovers_an_exact_linear_map():
    generator = torch.Generator().manual_seed(0)
    coefs_1 = torch.randn(3, 10, 40, generator=generator, dtype=torch.float64)
    truth = torch.randn(3, 8, 10, generator=generator, dtype=torch.float64)
    mask = torch.rand(3, 8, 10, generator=generator, dtype=torch.float64)
    fmap = regularized_fmap(coefs_1, truth @ coefs_1, mask, lam=0.0)
    assert fmap.shape == (3, 8, 10)
    assert torch.allclose(fmap, truth, atol=1e-8)


def test_batched_solve_equals_row_by_row_minimiser():
    generator = torch.Generator().manual_seed(1)
    a = torch.randn(6, 20, generator=generator, dtype=torch.float64)
    b = torch.randn(5, 20, generator=generator, dtype=torch.float64)
    mask = torch.rand(5, 6, generator=generator, dtype=torch.float64)
    fmap = regularized_fmap(a, b, mask, lam=3.0)
    for i in range(5):
        lhs = a @ a.T + 3.0 * torch.diag(mask[i])
        row = torch.linalg.solve(lhs, a @ b[i])
        assert torch.allclose(fmap[i], row)


def test_complex_solver_recovers_an_exact_complex_map():
    generator = torch.Generator().manual_seed(2)
    a = torch.randn(7, 30, generator=generator, dtype=torch.complex128)
    truth = torch.randn(7, 7, generator=generator, dtype=torch.complex128)
    fmap = regularized_fmap(a, truth @ a, torch.zeros(7, 7, dtype=torch.float64), lam=0.0)
    assert torch.allclose(fmap, truth, atol=1e-8)


def test_solver_recovers_the_map_of_a_remeshed_rigidly_moved_copy(copy_pair, shape_settings):
    k = 20
    shape_1, shape_2 = (_tensors(o, shape_settings) for o in copy_pair)
    coefs_1 = spectral_coefficients(shape_1.features, shape_1, k)
    coefs_2 = spectral_coefficients(shape_2.features, shape_2, k)
    mask = resolvent_mask(shape_1.evals[:k], shape_2.evals[:k])
    fmap = regularized_fmap(coefs_1, coefs_2, mask, lam=100.0)
    energy_on_diagonal = float((fmap.diagonal() ** 2).sum() / (fmap**2).sum())
    assert energy_on_diagonal > 0.95
    # signs are free; the low frequencies are matched one to one
    assert torch.allclose(fmap.diagonal()[:7].abs(), torch.ones(7), atol=0.1)


def test_sampled_pseudo_inverse_is_exact_on_samples_and_full_formula_on_all(
    copy_pair, shape_settings
):
    shape = _tensors(copy_pair[0], shape_settings)
    rng = np.random.default_rng(0)
    sampled = sample_basis(shape, 20, 300, rng)
    assert sampled.indices.shape == (300,)
    assert torch.allclose(sampled.pinv @ sampled.basis, torch.eye(20), atol=1e-4)
    full = sample_basis(shape, 20, 10**6, rng)
    expected = shape.evecs[:, :20].T * shape.mass[None, :]
    assert torch.allclose(full.pinv, expected, atol=1e-4)
    with pytest.raises(ValueError, match="n_soft_samples"):
        sample_basis(shape, 20, 10, rng)


def test_soft_maps_of_a_shape_with_itself_are_near_identity(copy_pair, shape_settings):
    shape = _tensors(copy_pair[0], shape_settings)
    k = 15
    sampled = sample_basis(shape, k, 400, np.random.default_rng(0))
    lowpass = sampled.basis @ spectral_coefficients(shape.features * 50.0, shape, k)
    hat_12, hat_21 = soft_fmaps(lowpass, lowpass, sampled, sampled, alpha=200.0)
    assert hat_12.shape == (k, k)
    assert torch.allclose(hat_12, torch.eye(k), atol=0.15)
    # Same distances, transposed. Not to 1e-4: with a shape against itself the distances on
    # the diagonal are float32 cancellations (|a|^2 + |b|^2 - 2ab), and the BLAS kernels of
    # some CPUs round L @ L.T asymmetrically; alpha = 200 amplifies that to ~2e-3 here.
    assert torch.allclose(hat_21, hat_12.T, atol=1e-2)
    # The two directions are one computation with the roles swapped (distances away from 0).
    other = lowpass.flip(0) + 0.05 * lowpass.std()
    flipped = SampledBasis(sampled.indices.flip(0), sampled.basis.flip(0), sampled.pinv.flip(1))
    a_12, a_21 = soft_fmaps(lowpass, other, sampled, flipped, alpha=200.0)
    b_21, b_12 = soft_fmaps(other, lowpass, flipped, sampled, alpha=200.0)
    assert torch.allclose(a_12, b_12, atol=1e-4) and torch.allclose(a_21, b_21, atol=1e-4)


def test_pairwise_maps_cover_every_ordered_pair_once(train_operators, shape_settings):
    shapes = [_tensors(o, shape_settings) for o in train_operators[:3]]
    features = [s.features[:, :16] for s in shapes]
    maps = pairwise_maps(
        features,
        shapes,
        n_basis=12,
        n_complex_basis=10,
        lam=100.0,
        gamma=0.5,
        alpha=5.0,
        n_samples=200,
        rng=np.random.default_rng(0),
    )
    pairs = [tuple(p) for p in maps.pairs.tolist()]
    assert sorted(pairs) == [(i, j) for i in range(3) for j in range(3) if i != j]
    for p, (i, j) in enumerate(pairs):
        q = pairs.index((j, i))
        assert torch.equal(maps.fmap_21[p], maps.fmap_12[q])
        assert torch.equal(maps.fmap_21_hat[p], maps.fmap_12_hat[q])
        direct = regularized_fmap(
            spectral_coefficients(features[i], shapes[i], 12),
            spectral_coefficients(features[j], shapes[j], 12),
            resolvent_mask(shapes[i].evals[:12], shapes[j].evals[:12]),
            100.0,
        )
        assert torch.allclose(maps.fmap_12[p], direct, atol=1e-4)
    assert maps.complex_fmap_12.shape == (6, 10, 10)
    assert maps.complex_fmap_12.is_complex()


def _complex_error(shape_1, shape_2, kc=20):
    fmap = regularized_fmap(
        complex_coefficients(shape_1.features, shape_1, kc),
        complex_coefficients(shape_2.features, shape_2, kc),
        resolvent_mask(shape_1.complex_evals[:kc], shape_2.complex_evals[:kc]),
        100.0,
    )
    return float(orthogonality_error(fmap))


def test_complex_branch_tells_a_shape_from_its_mirror_image(
    copy_pair, mirror_operators, shape_settings
):
    shape, copy = (_tensors(o, shape_settings) for o in copy_pair)
    mirror = _tensors(mirror_operators, shape_settings)
    # A reflected specimen is far from orientation-preserving; flipping it back with the
    # mirror augmentation makes Q unitary again.
    assert _complex_error(shape, mirror) > 100 * _complex_error(shape, mirror.mirror())
    # A remeshed, moved copy fits better than the same copy mirrored.
    assert _complex_error(shape, copy) < 0.8 * _complex_error(shape, copy.mirror())


def test_mirror_negates_grad_y_and_conjugates_the_spectral_gradient(copy_pair, shape_settings):
    shape = _tensors(copy_pair[0], shape_settings)
    mirror = shape.mirror()
    n = shape.n_vertices
    dense, dense_mirror = shape.gradient.to_dense(), mirror.gradient.to_dense()
    assert torch.equal(dense_mirror[:n], dense[:n])
    assert torch.equal(dense_mirror[n:], -dense[n:])
    assert torch.equal(mirror.gradient_t.to_dense(), dense_mirror.T)
    assert torch.equal(mirror.spectral_gradient, shape.spectral_gradient.conj())
    assert mirror.mirrored and not mirror.mirror().mirrored
