"""Losses: named weighted terms that sum exactly to the total; the paper's and code's forms."""

from __future__ import annotations

import pytest
import torch

from morphvq.config import LossWeights
from morphvq.nn import PairMaps, orthogonality_error, unsupervised_loss


def _maps(p=3, k=5, kc=4, seed=0, identity=False):
    generator = torch.Generator().manual_seed(seed)

    def rand(*shape, dtype=torch.float32):
        if identity:
            return torch.eye(shape[-1], dtype=dtype).expand(*shape).clone()
        return torch.randn(*shape, generator=generator, dtype=dtype)

    return PairMaps(
        pairs=torch.zeros(p, 2, dtype=torch.long),
        fmap_12=rand(p, k, k),
        fmap_21=rand(p, k, k),
        fmap_12_hat=rand(p, k, k),
        fmap_21_hat=rand(p, k, k),
        complex_fmap_12=rand(p, kc, kc, dtype=torch.complex64),
    )


def test_total_is_exactly_the_sum_of_the_named_terms():
    terms = unsupervised_loss(_maps(), LossWeights(bijectivity=0.5))
    assert set(terms) == {
        "orthogonality",
        "coupling",
        "complex_orthogonality",
        "bijectivity",
        "total",
    }
    parts = terms["orthogonality"] + terms["coupling"] + terms["complex_orthogonality"]
    assert torch.equal(terms["total"], parts + terms["bijectivity"])
    assert all(float(v) > 0 for v in terms.values())


def test_identity_maps_have_zero_loss():
    terms = unsupervised_loss(_maps(identity=True), LossWeights(bijectivity=1.0))
    assert all(float(v) == 0.0 for v in terms.values())


def test_weights_scale_their_terms_and_zero_switches_off():
    maps = _maps()
    base = unsupervised_loss(maps, LossWeights())
    scaled = unsupervised_loss(maps, LossWeights(coupling=3.0, orthogonality=0.0))
    assert torch.allclose(scaled["coupling"], 3 * base["coupling"])
    assert float(scaled["orthogonality"]) == 0.0
    assert float(base["bijectivity"]) == 0.0


def test_terms_follow_the_formulas():
    maps = _maps()
    terms = unsupervised_loss(maps, LossWeights(bijectivity=1.0))
    c12, c21, h12, h21 = maps.fmap_12, maps.fmap_21, maps.fmap_12_hat, maps.fmap_21_hat
    eye = torch.eye(5)

    def fro(x):
        return (x.abs() ** 2).sum(dim=(-2, -1))

    orth = 0.5 * sum(fro(c @ c.transpose(1, 2) - eye) for c in (c12, c21, h12, h21))
    assert torch.allclose(terms["orthogonality"], orth.mean())
    assert torch.allclose(terms["coupling"], (fro(c12 - h12) + fro(c21 - h21)).mean())
    q = maps.complex_fmap_12
    assert torch.allclose(
        terms["complex_orthogonality"], fro(q @ q.conj().transpose(1, 2) - torch.eye(4)).mean()
    )
    assert torch.allclose(
        terms["bijectivity"], (fro(c12 @ c21 - eye) + fro(c21 @ c12 - eye)).mean()
    )
    main = unsupervised_loss(maps, LossWeights(orthogonality_maps="main"))
    paper = fro(c12 @ c12.transpose(1, 2) - eye) + fro(c21 @ c21.transpose(1, 2) - eye)
    assert torch.allclose(main["orthogonality"], paper.mean())


def test_ctc_and_cct_forms_differ_on_rectangular_maps():
    fmap = torch.randn(2, 3, 6, generator=torch.Generator().manual_seed(0))
    assert not torch.allclose(orthogonality_error(fmap, "CCt"), orthogonality_error(fmap, "CtC"))
    square = torch.randn(2, 4, 4, generator=torch.Generator().manual_seed(0))
    assert torch.allclose(orthogonality_error(square, "CCt"), orthogonality_error(square, "CtC"))
    with pytest.raises(ValueError, match="'CCt', 'CtC'"):
        orthogonality_error(square, "CC")


def test_missing_branch_with_nonzero_weight_is_an_error():
    maps = _maps()
    no_soft = PairMaps(maps.pairs, maps.fmap_12, maps.fmap_21, None, None, maps.complex_fmap_12)
    with pytest.raises(ValueError, match="soft-map"):
        unsupervised_loss(no_soft, LossWeights())
    ok = unsupervised_loss(no_soft, LossWeights(coupling=0.0, orthogonality_maps="main"))
    assert float(ok["coupling"]) == 0.0
    no_complex = PairMaps(
        maps.pairs, maps.fmap_12, maps.fmap_21, maps.fmap_12_hat, maps.fmap_21_hat, None
    )
    with pytest.raises(ValueError, match="complex"):
        unsupervised_loss(no_complex, LossWeights())
