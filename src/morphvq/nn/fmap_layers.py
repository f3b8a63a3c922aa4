"""Differentiable functional-map layers (METHOD.md section 3), batched over pairs.

Convention: ``fmap_12`` has shape (k2, k1) and maps spectral coefficients of functions on
shape 1 to shape 2. Every map of a mini-batch is computed once for each ordered pair; the
reverse direction of a pair is an index into the same tensor, not a second computation.

Soft point maps (cycle-consistency branch) are built on a random subsample of
``n_samples`` vertices per shape, drawn afresh at every step, so their memory is
``n_samples^2`` per pair whatever the mesh size. The induced map needs ``pinv(Phi_2)``
restricted to the samples; we use the mass-weighted least-squares pseudo-inverse
``(B^T W B)^-1 B^T W`` of the sampled basis ``B = Phi[samples]`` with ``W`` the samples'
vertex areas. It equals ``Phi^T M`` (the full-mesh formula) when every vertex is sampled and
recovers ``pinv(B) B = I`` exactly on any sample (so an identity soft map gives the identity
functional map), which a plain ``B^T W`` rescaled to the total area does not.
"""

from __future__ import annotations

from dataclasses import dataclass
from itertools import permutations

import numpy as np
import torch

from .convert import ShapeTensors

__all__ = [
    "PairMaps",
    "SampledBasis",
    "complex_coefficients",
    "pairwise_maps",
    "regularized_fmap",
    "resolvent_mask",
    "sample_basis",
    "soft_fmaps",
    "spectral_coefficients",
]

_DISTANCE_FLOOR = 1e-12


def resolvent_mask(evals_1: torch.Tensor, evals_2: torch.Tensor, gamma: float = 0.5):
    """``D_ij = |R(l2_i) - R(l1_j)|^2``, ``R(l) = (l^g + i) / (l^(2g) + 1)``.

    Eigenvalues are divided by the larger maximum of the two spectra first.

    Parameters
    ----------
    evals_1 : (..., k1) float
    evals_2 : (..., k2) float
    gamma : float

    Returns
    -------
    (..., k2, k1) float
    """
    scale = torch.maximum(evals_1.amax(dim=-1), evals_2.amax(dim=-1)).clamp(min=1e-12)
    l1 = (evals_1 / scale[..., None]).clamp(min=0.0) ** gamma
    l2 = (evals_2 / scale[..., None]).clamp(min=0.0) ** gamma
    real_1, imag_1 = l1 / (l1**2 + 1), 1 / (l1**2 + 1)
    real_2, imag_2 = l2 / (l2**2 + 1), 1 / (l2**2 + 1)
    return (real_2[..., :, None] - real_1[..., None, :]) ** 2 + (
        imag_2[..., :, None] - imag_1[..., None, :]
    ) ** 2


def regularized_fmap(
    coefficients_1: torch.Tensor,
    coefficients_2: torch.Tensor,
    mask: torch.Tensor,
    lam: float = 100.0,
) -> torch.Tensor:
    """``C12 = argmin ||C A - B||^2 + lam sum_ij D_ij |C_ij|^2``, all rows in one solve.

    Row ``i`` solves ``(conj(A) A^T + lam diag(D_i)) c_i = conj(A) b_i``; the batch of
    (k2, k1, k1) systems (times any leading batch dims) goes to one ``torch.linalg.solve``.
    Works for real and complex coefficients alike.

    Parameters
    ----------
    coefficients_1 : (..., k1, c) A, spectral coefficients of the features on shape 1
    coefficients_2 : (..., k2, c) B
    mask : (..., k2, k1) real
    lam : float

    Returns
    -------
    (..., k2, k1) fmap_12, dtype of the coefficients
    """
    a, b = coefficients_1, coefficients_2
    gram = a.conj() @ a.transpose(-1, -2)  # (..., k1, k1)
    rhs = b @ a.conj().transpose(-1, -2)  # (..., k2, k1): row i is conj(A) b_i
    penalty = torch.diag_embed(lam * mask).to(gram.dtype)  # (..., k2, k1, k1)
    lhs = gram[..., None, :, :] + penalty
    return torch.linalg.solve(lhs, rhs[..., None]).squeeze(-1)


def spectral_coefficients(features: torch.Tensor, shape: ShapeTensors, n_basis: int):
    """``Phi^T M F`` on the first ``n_basis`` eigenfunctions: (n_basis, c)."""
    evecs = shape.evecs[:, :n_basis]
    return evecs.T @ (shape.mass[:, None] * features)


def complex_coefficients(features: torch.Tensor, shape: ShapeTensors, n_basis: int):
    """``pinv(Psi) (G_x + i G_y) F``: gradient coefficients, (n_basis, c) complex64."""
    return shape.spectral_gradient[:n_basis] @ features.to(torch.complex64)


@dataclass(frozen=True)
class SampledBasis:
    """A vertex subsample with its rows of the basis and their weighted pseudo-inverse."""

    indices: torch.Tensor  # (s,) long
    basis: torch.Tensor  # (s, k)
    pinv: torch.Tensor  # (k, s)


def sample_basis(
    shape: ShapeTensors, n_basis: int, n_samples: int, rng: np.random.Generator
) -> SampledBasis:
    """Draw ``min(n_samples, n)`` distinct vertices and build their basis pseudo-inverse.

    Raises
    ------
    ValueError
        If fewer vertices than basis functions would be sampled.
    """
    n = shape.n_vertices
    s = min(int(n_samples), n)
    if s < n_basis:
        raise ValueError(
            f"soft maps need at least n_fmap_basis={n_basis} samples, got {s}; raise "
            "TrainConfig.n_soft_samples"
        )
    if s == n:
        indices = torch.arange(n, device=shape.mass.device)
    else:
        chosen = np.sort(rng.choice(n, size=s, replace=False))
        indices = torch.as_tensor(chosen, device=shape.mass.device)
    basis = shape.evecs[indices, :n_basis]
    weighted = basis.T * shape.mass[indices][None, :]  # B^T W
    pinv = torch.linalg.solve(weighted @ basis, weighted)
    return SampledBasis(indices, basis, pinv)


def soft_fmaps(
    lowpass_1: torch.Tensor,
    lowpass_2: torch.Tensor,
    sampled_1: SampledBasis,
    sampled_2: SampledBasis,
    alpha: float,
) -> tuple[torch.Tensor, torch.Tensor]:
    """Functional maps induced by the soft point maps of one pair (Sun et al. 2023).

    ``P12 = row-softmax(-alpha ||D1_x - D2_y||)`` (and ``P21`` from the same distances),
    ``C12_hat = pinv(Phi2) P21 Phi1`` and ``C21_hat = pinv(Phi1) P12 Phi2``.

    Parameters
    ----------
    lowpass_1 : (s1, c) low-pass features ``Phi1 Phi1^T M1 F`` at the samples of shape 1
    lowpass_2 : (s2, c)
    sampled_1, sampled_2 : SampledBasis
    alpha : float

    Returns
    -------
    fmap_12_hat : (k2, k1)
    fmap_21_hat : (k1, k2)
    """
    squared = (
        (lowpass_1**2).sum(1)[:, None]
        + (lowpass_2**2).sum(1)[None, :]
        - 2.0 * lowpass_1 @ lowpass_2.T
    )
    distance = squared.clamp(min=_DISTANCE_FLOOR).sqrt()  # (s1, s2)
    soft_12 = torch.softmax(-alpha * distance, dim=1)  # rows: points of shape 1
    soft_21 = torch.softmax(-alpha * distance.T, dim=1)
    fmap_12_hat = sampled_2.pinv @ (soft_21 @ sampled_1.basis)
    fmap_21_hat = sampled_1.pinv @ (soft_12 @ sampled_2.basis)
    return fmap_12_hat, fmap_21_hat


@dataclass(frozen=True)
class PairMaps:
    """Every map of a mini-batch, one row per ordered pair ``(source, target)``.

    ``fmap_21[p]`` is the map of the reversed pair, so each loss term of the paper's per-pair
    loss is available without recomputation.
    """

    pairs: torch.Tensor  # (P, 2) long: batch indices (source, target)
    fmap_12: torch.Tensor  # (P, k, k)
    fmap_21: torch.Tensor
    fmap_12_hat: torch.Tensor | None
    fmap_21_hat: torch.Tensor | None
    complex_fmap_12: torch.Tensor | None  # (P, kc, kc) complex64


def ordered_pairs(n_shapes: int) -> list[tuple[int, int]]:
    """All ``n (n - 1)`` ordered pairs of distinct batch indices."""
    return list(permutations(range(n_shapes), 2))


def pairwise_maps(
    features: list[torch.Tensor],
    shapes: list[ShapeTensors],
    *,
    n_basis: int,
    n_complex_basis: int,
    lam: float,
    gamma: float,
    alpha: float,
    n_samples: int,
    rng: np.random.Generator,
    with_soft_maps: bool = True,
    with_complex: bool = True,
) -> PairMaps:
    """Functional maps of all ordered pairs of a batch of shapes (features computed once).

    Parameters
    ----------
    features : list of (n_i, c) tensors, one per shape of the batch
    shapes : list of ShapeTensors
    n_basis, n_complex_basis : int
        Eigenfunctions used for C and for Q.
    lam, gamma : float
        Resolvent regularisation weight and exponent.
    alpha : float
        Sharpness of the soft point maps.
    n_samples : int
        Vertices sampled per shape for the soft maps.
    rng : numpy Generator
        Draws the vertex samples.
    with_soft_maps, with_complex : bool
        Skip a branch whose loss weight is zero.
    """
    m = len(shapes)
    if m < 2 or len(features) != m:
        raise ValueError("pairwise_maps needs >= 2 shapes and one feature array per shape")
    pairs = ordered_pairs(m)
    index = {pair: p for p, pair in enumerate(pairs)}
    reverse = torch.tensor([index[(j, i)] for i, j in pairs])
    source = torch.tensor([i for i, _ in pairs])
    target = torch.tensor([j for _, j in pairs])
    device = features[0].device

    coefficients = torch.stack(
        [spectral_coefficients(f, s, n_basis) for f, s in zip(features, shapes, strict=True)]
    )  # (m, k, c)
    evals = torch.stack([s.evals[:n_basis] for s in shapes])
    mask = resolvent_mask(evals[source], evals[target], gamma)
    fmap = regularized_fmap(coefficients[source], coefficients[target], mask, lam)
    reverse = reverse.to(device)

    fmap_hat = None
    if with_soft_maps:
        sampled = [sample_basis(s, n_basis, n_samples, rng) for s in shapes]
        lowpass = [
            sb.basis @ coefficients[i] for i, sb in enumerate(sampled)
        ]  # (s_i, c): Phi Phi^T M F at the samples
        hats: dict[tuple[int, int], torch.Tensor] = {}
        for i in range(m):
            for j in range(i + 1, m):
                hat_ij, hat_ji = soft_fmaps(lowpass[i], lowpass[j], sampled[i], sampled[j], alpha)
                hats[(i, j)], hats[(j, i)] = hat_ij, hat_ji
        fmap_hat = torch.stack([hats[pair] for pair in pairs])

    complex_fmap = None
    if with_complex:
        complex_coefs = torch.stack(
            [
                complex_coefficients(f, s, n_complex_basis)
                for f, s in zip(features, shapes, strict=True)
            ]
        )
        complex_evals = torch.stack([s.complex_evals[:n_complex_basis] for s in shapes])
        complex_mask = resolvent_mask(complex_evals[source], complex_evals[target], gamma)
        complex_fmap = regularized_fmap(
            complex_coefs[source], complex_coefs[target], complex_mask, lam
        )

    return PairMaps(
        pairs=torch.stack([source, target], dim=1),
        fmap_12=fmap,
        fmap_21=fmap[reverse],
        fmap_12_hat=fmap_hat,
        fmap_21_hat=None if fmap_hat is None else fmap_hat[reverse],
        complex_fmap_12=complex_fmap,
    )
