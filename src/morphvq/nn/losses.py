"""Unsupervised functional-map losses (paper eq. 1 and 2, and the authors' code variant).

Every function returns a dict of named, already weighted terms plus ``"total"``, which is
exactly their sum. Terms are averaged over the ordered pairs of a batch, so the value is the
per-pair loss whatever the batch size.

Per ordered pair (``o(C) = ||C C^T - I||^2`` or ``||C^T C - I||^2``):

- ``orthogonality``: ``1/2 [o(C12) + o(C21) + o(C12_hat) + o(C21_hat)]`` (``maps="all"``,
  the code) or ``o(C12) + o(C21)`` (``maps="main"``, the paper's eq. 1 on both directions);
- ``coupling``: ``||C12 - C12_hat||^2 + ||C21 - C21_hat||^2``;
- ``complex_orthogonality``: ``||Q12 Q12^H - I||^2`` (or ``||Q12^H Q12 - I||^2``, eq. 2);
- ``bijectivity``: ``||C12 C21 - I||^2 + ||C21 C12 - I||^2`` (off by default).
"""

from __future__ import annotations

import torch

from ..config import LossWeights
from .fmap_layers import PairMaps

__all__ = ["TERM_NAMES", "orthogonality_error", "unsupervised_loss"]

TERM_NAMES = ("orthogonality", "coupling", "complex_orthogonality", "bijectivity")


def _squared_norm(matrix: torch.Tensor) -> torch.Tensor:
    """Squared Frobenius norm of each matrix of a batch: (...,)."""
    return (
        matrix.abs().square().sum(dim=(-2, -1))
        if matrix.is_complex()
        else (matrix.square().sum(dim=(-2, -1)))
    )


def _identity_like(matrix: torch.Tensor) -> torch.Tensor:
    return torch.eye(matrix.shape[-1], dtype=matrix.dtype, device=matrix.device)


def orthogonality_error(fmap: torch.Tensor, form: str = "CCt") -> torch.Tensor:
    """``||C C^H - I||^2`` (``"CCt"``) or ``||C^H C - I||^2`` (``"CtC"``) per batch item.

    Examples
    --------
    >>> import torch
    >>> float(orthogonality_error(torch.eye(3)[None]))
    0.0
    """
    if form not in ("CCt", "CtC"):
        raise ValueError(f"form={form!r} is not one of 'CCt', 'CtC'")
    adjoint = fmap.conj().transpose(-1, -2)
    product = fmap @ adjoint if form == "CCt" else adjoint @ fmap
    return _squared_norm(product - _identity_like(product))


def unsupervised_loss(maps: PairMaps, weights: LossWeights) -> dict[str, torch.Tensor]:
    """Weighted unsupervised loss of a batch of pair maps.

    Parameters
    ----------
    maps : PairMaps
        Soft-map (``*_hat``) and complex maps may be None when their weights are zero.
    weights : LossWeights

    Returns
    -------
    dict of str to 0-d tensor
        ``orthogonality``, ``coupling``, ``complex_orthogonality``, ``bijectivity`` (each
        multiplied by its weight) and ``total``, their exact sum.

    Raises
    ------
    ValueError
        If a term has a non-zero weight but its maps were not computed.
    """
    form = weights.orthogonality_form
    c12, c21 = maps.fmap_12, maps.fmap_21
    needs_hat = weights.coupling != 0 or (
        weights.orthogonality != 0 and weights.orthogonality_maps == "all"
    )
    if needs_hat and maps.fmap_12_hat is None:
        raise ValueError("coupling/orthogonality over all maps needs the soft-map branch")
    if weights.complex_orthogonality != 0 and maps.complex_fmap_12 is None:
        raise ValueError("complex_orthogonality needs the complex branch")
    zero = c12.new_zeros(())
    terms: dict[str, torch.Tensor] = {}

    if weights.orthogonality_maps == "all":
        orth = 0.5 * (
            orthogonality_error(c12, form)
            + orthogonality_error(c21, form)
            + orthogonality_error(maps.fmap_12_hat, form)
            + orthogonality_error(maps.fmap_21_hat, form)
        )
    else:
        orth = orthogonality_error(c12, form) + orthogonality_error(c21, form)
    terms["orthogonality"] = weights.orthogonality * orth.mean() if weights.orthogonality else zero

    if weights.coupling:
        coupling = _squared_norm(c12 - maps.fmap_12_hat) + _squared_norm(c21 - maps.fmap_21_hat)
        terms["coupling"] = weights.coupling * coupling.mean()
    else:
        terms["coupling"] = zero

    if weights.complex_orthogonality:
        complex_orth = orthogonality_error(maps.complex_fmap_12, form)
        terms["complex_orthogonality"] = weights.complex_orthogonality * complex_orth.mean()
    else:
        terms["complex_orthogonality"] = zero

    if weights.bijectivity:
        bij = _squared_norm(c12 @ c21 - _identity_like(c12)) + _squared_norm(
            c21 @ c12 - _identity_like(c21)
        )
        terms["bijectivity"] = weights.bijectivity * bij.mean()
    else:
        terms["bijectivity"] = zero

    total = zero
    for name in TERM_NAMES:
        total = total + terms[name]
    terms["total"] = total
    return terms
