"""Intrinsic point descriptors computed from a Laplace-Beltrami eigenbasis."""

from __future__ import annotations

import numpy as np

__all__ = ["wks", "wks_energies"]

_ZERO_EIGENVALUE = 1e-8


def wks_energies(evals: np.ndarray, n_energies: int = 256, variance_factor: float = 7.0):
    """Log-energy grid and Gaussian width of the Wave Kernel Signature.

    Energies are evenly spaced in ``[log l_1 + 2s, log l_max - 2s]`` with
    ``s = variance_factor * (log l_max - log l_1) / n_energies``, skipping the zero eigenvalue.

    Returns
    -------
    energies : (n_energies,) float64
    sigma : float
    """
    positive = np.asarray(evals, dtype=np.float64)
    positive = positive[positive > _ZERO_EIGENVALUE]
    if len(positive) < 2:
        raise ValueError("WKS needs at least two non-zero eigenvalues")
    log_min, log_max = np.log(positive[0]), np.log(positive[-1])
    sigma = variance_factor * (log_max - log_min) / n_energies
    energies = np.linspace(log_min + 2 * sigma, log_max - 2 * sigma, n_energies)
    return energies, float(sigma)


def wks(
    evals: np.ndarray,
    evecs: np.ndarray,
    n_energies: int = 256,
    variance_factor: float = 7.0,
) -> np.ndarray:
    """Wave Kernel Signature, one matrix product: ``WKS = phi^2 @ c^T / sum_k c``.

    ``c_tk = exp(-(e_t - log l_k)^2 / (2 s^2))``; near-zero eigenvalues are skipped.

    Parameters
    ----------
    evals : (k,) float
    evecs : (n_vertices, k) float
    n_energies : int
    variance_factor : float

    Returns
    -------
    (n_vertices, n_energies) array of the evecs' dtype

    Examples
    --------
    >>> import numpy as np
    >>> evals = np.array([0.0, 1.0, 2.0, 4.0])
    >>> evecs = np.eye(4)
    >>> wks(evals, evecs, n_energies=3).shape
    (4, 3)
    """
    evals = np.asarray(evals, dtype=np.float64)
    keep = evals > _ZERO_EIGENVALUE
    energies, sigma = wks_energies(evals, n_energies, variance_factor)
    log_evals = np.log(evals[keep])
    coefficients = np.exp(-((energies[:, None] - log_evals[None, :]) ** 2) / (2 * sigma**2))
    coefficients /= coefficients.sum(axis=1, keepdims=True)
    squared = np.asarray(evecs)[:, keep] ** 2
    return (squared @ coefficients.T.astype(squared.dtype)).astype(np.asarray(evecs).dtype)
