"""The one place where numpy arrays become torch tensors (and back).

A :class:`ShapeTensors` holds what the network and the functional-map layers read for one
shape, already on the target device and truncated to the basis sizes in use. Sparse gradient
operators are stacked into one ``(2n, n)`` matrix, with its transpose kept beside it, so the
gradient features cost one sparse product forward and one backward.
"""

from __future__ import annotations

from dataclasses import dataclass, replace

import numpy as np
import scipy.sparse as sp
import torch

from ..config import NetworkConfig, ShapeSettings
from ..geometry.operators import ShapeOperators

__all__ = [
    "ShapeTensors",
    "input_features",
    "resolve_device",
    "to_numpy",
    "to_tensors",
]


@dataclass(frozen=True)
class ShapeTensors:
    """Torch view of one shape's operators (float32 / complex64, on one device).

    Attributes
    ----------
    features : (n, c_in) float32      network input (WKS or normalised xyz)
    vertices : (n, 3) float32         normalised vertices (for the xyz input)
    mass : (n,) float32
    evals : (k,) float32
    evecs : (n, k) float32            mass-orthonormal
    gradient : (2n, n) sparse float32 rows ``[grad_x; grad_y]``
    gradient_t : (n, 2n) sparse float32 its transpose (used by the backward pass)
    complex_evals : (kc,) float32
    spectral_gradient : (kc, n) complex64
    mirrored : bool                   True when the orientation has been reversed
    """

    features: torch.Tensor
    vertices: torch.Tensor
    mass: torch.Tensor
    evals: torch.Tensor
    evecs: torch.Tensor
    gradient: torch.Tensor
    gradient_t: torch.Tensor
    complex_evals: torch.Tensor
    spectral_gradient: torch.Tensor
    mirrored: bool = False

    @property
    def n_vertices(self) -> int:
        return int(self.mass.shape[0])

    def mirror(self) -> ShapeTensors:
        """The same shape with its orientation reversed (METHOD.md section 3).

        Reversing the tangent frame's y axis negates ``grad_y``; the connection-Laplacian basis
        becomes its complex conjugate, so ``pinv(Psi) (G_x + i G_y)`` becomes its conjugate.
        Intrinsic quantities (mass, real spectrum, WKS) do not change.
        """
        n = self.n_vertices
        sign = torch.ones(2 * n, dtype=self.evecs.dtype, device=self.evecs.device)
        sign[n:] = -1.0
        gradient = _scale_rows(self.gradient, sign)
        return replace(
            self,
            gradient=gradient,
            gradient_t=gradient.t().coalesce(),
            spectral_gradient=self.spectral_gradient.conj().resolve_conj(),
            mirrored=not self.mirrored,
        )

    def with_features(self, features: torch.Tensor) -> ShapeTensors:
        """The same shape with another network input (e.g. rotated xyz)."""
        return replace(self, features=features)


def resolve_device(device: str | torch.device | None = "auto") -> torch.device:
    """``"auto"``/None picks CUDA when available, else the CPU."""
    if device is None or (isinstance(device, str) and device == "auto"):
        return torch.device("cuda" if torch.cuda.is_available() else "cpu")
    return torch.device(device)


def input_features(
    operators: ShapeOperators,
    network: NetworkConfig,
    shape_settings: ShapeSettings,
) -> np.ndarray:
    """Network input for one shape, computed once at data loading.

    Returns
    -------
    (n_vertices, c_in) float32
        WKS with ``shape_settings.n_wks`` energies, or the normalised xyz coordinates.
    """
    if network.in_features == "xyz":
        return np.asarray(operators.vertices_normalized, dtype=np.float32)
    from ..geometry.descriptors import wks

    return np.asarray(
        wks(
            operators.evals,
            operators.evecs,
            n_energies=shape_settings.n_wks,
            variance_factor=shape_settings.wks_variance_factor,
        ),
        dtype=np.float32,
    )


def to_tensors(
    operators: ShapeOperators,
    features: np.ndarray,
    device: str | torch.device = "cpu",
    n_basis: int | None = None,
    n_complex_basis: int | None = None,
) -> ShapeTensors:
    """Copy one shape's operators to ``device``, keeping the first basis functions.

    Parameters
    ----------
    operators : ShapeOperators
    features : (n, c_in) float array
        Network input from :func:`input_features`.
    device : str or torch.device
    n_basis, n_complex_basis : int, optional
        How many real / complex eigenpairs to keep (all when None).

    Raises
    ------
    ValueError
        If the features do not have one row per vertex, or a basis is smaller than asked.
    """
    device = resolve_device(device)
    n = operators.n_vertices
    features = np.asarray(features, dtype=np.float32)
    if features.ndim != 2 or features.shape[0] != n:
        raise ValueError(f"features must be ({n}, c), got {features.shape}")
    k = operators.evals.shape[0] if n_basis is None else int(n_basis)
    kc = operators.complex_evals.shape[0] if n_complex_basis is None else int(n_complex_basis)
    if k > operators.evals.shape[0] or kc > operators.complex_evals.shape[0]:
        raise ValueError(
            f"asked for {k} real / {kc} complex eigenpairs but the operators hold "
            f"{operators.evals.shape[0]} / {operators.complex_evals.shape[0]}; "
            "recompute them with larger ShapeSettings.n_basis / n_complex_basis"
        )
    stacked = sp.vstack([operators.grad_x, operators.grad_y]).tocoo()
    gradient = _sparse(stacked, device)

    def dense(array: np.ndarray, dtype: torch.dtype) -> torch.Tensor:
        return torch.as_tensor(np.ascontiguousarray(array)).to(device=device, dtype=dtype)

    return ShapeTensors(
        features=dense(features, torch.float32),
        vertices=dense(operators.vertices_normalized, torch.float32),
        mass=dense(operators.mass, torch.float32),
        evals=dense(operators.evals[:k], torch.float32),
        evecs=dense(operators.evecs[:, :k], torch.float32),
        gradient=gradient,
        gradient_t=gradient.t().coalesce(),
        complex_evals=dense(operators.complex_evals[:kc], torch.float32),
        spectral_gradient=dense(operators.spectral_gradient[:kc], torch.complex64),
    )


def to_numpy(tensor: torch.Tensor) -> np.ndarray:
    """Detach, move to the CPU and return a numpy array."""
    return tensor.detach().cpu().numpy()


def _sparse(matrix: sp.coo_matrix, device: torch.device) -> torch.Tensor:
    indices = torch.as_tensor(np.vstack([matrix.row, matrix.col]).astype(np.int64))
    values = torch.as_tensor(matrix.data.astype(np.float32))
    tensor = torch.sparse_coo_tensor(
        indices, values, matrix.shape, device=device, check_invariants=False
    )
    return tensor.coalesce()


def _scale_rows(matrix: torch.Tensor, scale: torch.Tensor) -> torch.Tensor:
    indices, values = matrix.indices(), matrix.values()
    return torch.sparse_coo_tensor(
        indices,
        values * scale[indices[0]],
        matrix.shape,
        device=matrix.device,
        check_invariants=False,
    ).coalesce()
