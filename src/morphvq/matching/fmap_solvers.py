"""Functional maps from descriptors: spectral coefficients and the regularised (FMReg) solver.

Convention (used everywhere in :mod:`morphvq.matching`): ``fmap_12`` has shape ``(k2, k1)`` and
maps the coefficient vector ``a1`` of a function ``f1 = evecs_1 @ a1`` on shape 1 to the
coefficients ``fmap_12 @ a1`` of the transported function on shape 2.
"""

from __future__ import annotations

import numpy as np

__all__ = [
    "descriptor_coefficients",
    "resolvent_mask",
    "solve_regularized_fmap",
    "solve_regularized_fmaps",
]


def descriptor_coefficients(
    evecs: np.ndarray,
    mass: np.ndarray,
    descriptors: np.ndarray,
    n_basis: int,
    normalize: bool = True,
) -> np.ndarray:
    """Project per-vertex descriptors onto the first ``n_basis`` eigenfunctions.

    Parameters
    ----------
    evecs : (n_vertices, k) float
        Mass-orthonormal eigenfunctions (``k >= n_basis``).
    mass : (n_vertices,) float
        Lumped vertex areas.
    descriptors : (n_vertices, d) float
        Per-vertex descriptor channels (WKS or learned features).
    n_basis : int
        Number of eigenfunctions kept.
    normalize : bool
        Scale each descriptor channel to unit mass-weighted norm first, so that no channel
        dominates the least-squares fit by its magnitude alone.

    Returns
    -------
    (n_basis, d) float64
        ``evecs[:, :n_basis].T @ diag(mass) @ descriptors``.

    Raises
    ------
    ValueError
        If the shapes disagree or ``n_basis`` exceeds the basis size.
    """
    evecs = np.asarray(evecs)
    mass = np.asarray(mass, dtype=np.float64).reshape(-1)
    descriptors = np.asarray(descriptors, dtype=np.float64)
    if descriptors.ndim == 1:
        descriptors = descriptors[:, None]
    n = evecs.shape[0]
    if mass.shape[0] != n or descriptors.shape[0] != n:
        raise ValueError(
            f"evecs ({n} rows), mass ({mass.shape[0]}) and descriptors "
            f"({descriptors.shape[0]} rows) must describe the same vertices"
        )
    if not 1 <= n_basis <= evecs.shape[1]:
        raise ValueError(f"n_basis={n_basis} must be in [1, {evecs.shape[1]}]")
    if normalize:
        norms = np.sqrt(np.einsum("n,nd,nd->d", mass, descriptors, descriptors))
        descriptors = descriptors / np.maximum(norms, 1e-12)
    basis = np.asarray(evecs[:, :n_basis], dtype=np.float64)
    return basis.T @ (mass[:, None] * descriptors)


def resolvent_mask(evals_1: np.ndarray, evals_2: np.ndarray, gamma: float = 0.5) -> np.ndarray:
    """Penalty ``D[i, j] = |R(l2_i) - R(l1_j)|^2`` on entries that break commutativity.

    ``R(l) = (l^g + i) / (l^(2g) + 1)`` is the resolvent of the Laplacian evaluated on
    eigenvalues divided by their joint maximum (so both shapes share one scale).

    Parameters
    ----------
    evals_1 : (k1,) float
    evals_2 : (k2,) float
    gamma : float

    Returns
    -------
    (k2, k1) float64
    """
    evals_1 = np.clip(np.asarray(evals_1, dtype=np.float64), 0.0, None)
    evals_2 = np.clip(np.asarray(evals_2, dtype=np.float64), 0.0, None)
    scale = max(float(evals_1.max(initial=0.0)), float(evals_2.max(initial=0.0)), 1e-12)
    l1 = (evals_1 / scale) ** gamma
    l2 = (evals_2 / scale) ** gamma
    real_1, imag_1 = l1 / (l1**2 + 1), 1.0 / (l1**2 + 1)
    real_2, imag_2 = l2 / (l2**2 + 1), 1.0 / (l2**2 + 1)
    return (real_2[:, None] - real_1[None, :]) ** 2 + (imag_2[:, None] - imag_1[None, :]) ** 2


def solve_regularized_fmap(
    coefs_1: np.ndarray,
    coefs_2: np.ndarray,
    evals_1: np.ndarray,
    evals_2: np.ndarray,
    lam: float = 100.0,
    gamma: float = 0.5,
) -> np.ndarray:
    """Regularised functional map ``argmin ||C A - B||^2 + lam * sum D_ij C_ij^2``.

    The objective separates by rows of ``C``: row ``i`` solves
    ``(A A^T + lam diag(D_i)) c_i = A b_i``; all rows are solved in one batched call.

    Parameters
    ----------
    coefs_1 : (k1, d) float
        Descriptor coefficients ``A`` on shape 1.
    coefs_2 : (k2, d) float
        Descriptor coefficients ``B`` on shape 2 (same descriptor channels).
    evals_1 : (k1,) float
    evals_2 : (k2,) float
    lam : float
        Weight of the resolvent commutativity penalty.
    gamma : float
        Resolvent exponent.

    Returns
    -------
    fmap_12 : (k2, k1) float64

    Raises
    ------
    ValueError
        If the coefficient and eigenvalue sizes disagree.
    """
    return solve_regularized_fmaps(coefs_1, coefs_2[None], evals_1, evals_2[None], lam, gamma)[0]


def solve_regularized_fmaps(
    coefs_1: np.ndarray,
    coefs_2: np.ndarray,
    evals_1: np.ndarray,
    evals_2: np.ndarray,
    lam: float = 100.0,
    gamma: float = 0.5,
) -> np.ndarray:
    """Batched :func:`solve_regularized_fmap` for many shape pairs at once.

    Either side may carry a leading batch axis (one template against many targets, or many
    templates against one target); the other side is broadcast.

    Parameters
    ----------
    coefs_1 : (k1, d) or (p, k1, d) float
    coefs_2 : (k2, d) or (p, k2, d) float
    evals_1 : (k1,) or (p, k1) float
    evals_2 : (k2,) or (p, k2) float
    lam, gamma : float

    Returns
    -------
    fmaps_12 : (p, k2, k1) float64
    """
    a = np.asarray(coefs_1, dtype=np.float64)
    b = np.asarray(coefs_2, dtype=np.float64)
    a = a[None] if a.ndim == 2 else a
    b = b[None] if b.ndim == 2 else b
    e1 = np.atleast_2d(np.asarray(evals_1, dtype=np.float64))
    e2 = np.atleast_2d(np.asarray(evals_2, dtype=np.float64))
    k1, k2 = a.shape[1], b.shape[1]
    if a.shape[2] != b.shape[2]:
        raise ValueError(f"descriptor counts differ: {a.shape[2]} vs {b.shape[2]}")
    if e1.shape[1] < k1 or e2.shape[1] < k2:
        raise ValueError(f"need {k1} and {k2} eigenvalues, got {e1.shape[1]} and {e2.shape[1]}")
    n_pairs = max(a.shape[0], b.shape[0], e1.shape[0], e2.shape[0])
    masks = np.stack(
        [
            resolvent_mask(e1[min(p, len(e1) - 1), :k1], e2[min(p, len(e2) - 1), :k2], gamma)
            for p in range(n_pairs)
        ]
    )  # (p, k2, k1)
    gram = a @ np.swapaxes(a, 1, 2)  # (p|1, k1, k1)
    rhs = b @ np.swapaxes(a, 1, 2)  # (p, k2, k1): row i is A b_i
    gram = np.broadcast_to(gram, (n_pairs, k1, k1))
    rhs = np.broadcast_to(rhs, (n_pairs, k2, k1))
    systems = np.repeat(gram[:, None], k2, axis=1)  # (p, k2, k1, k1)
    diag = np.arange(k1)
    systems[:, :, diag, diag] += lam * masks
    return np.linalg.solve(systems, rhs[..., None])[..., 0]
