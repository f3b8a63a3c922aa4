"""Label volumes (CT segmentations) with their voxel-to-LPS frame, for ``mesh-from-labels``.

NIfTI (and the other formats nibabel reads) store a voxel-to-RAS affine; meshes and landmarks
in this package are LPS, so the affine is converted once here. Headers are often wrong about
units (the benchmark's segmentations say 2.0 for 0.072 mm voxels), so every part of the frame
can be overridden explicitly.
"""

from __future__ import annotations

import logging
import os
from dataclasses import dataclass
from pathlib import Path

import numpy as np

from ..errors import ConfigError, MeshError

__all__ = ["LabelVolume", "read_label_volume", "override_frame"]

logger = logging.getLogger(__name__)

_RAS_TO_LPS = np.diag([-1.0, -1.0, 1.0, 1.0])


@dataclass(frozen=True)
class LabelVolume:
    """An integer label image and the affine that places its voxels in LPS space.

    Attributes
    ----------
    labels : (n_i, n_j, n_k) integer ndarray
        Read-only; 0 is background.
    affine_lps : (4, 4) float64
        Maps homogeneous voxel indices (i, j, k, 1) to LPS coordinates (millimetres once
        any header-unit correction has been applied).
    source : str or None
        File it was read from, for error messages.
    """

    labels: np.ndarray
    affine_lps: np.ndarray
    source: str | None = None

    def __post_init__(self) -> None:
        labels = np.asarray(self.labels)
        affine = np.array(self.affine_lps, dtype=np.float64)
        where = self.source or "label volume"
        if labels.ndim != 3 or not np.issubdtype(labels.dtype, np.integer):
            raise MeshError(
                f"{where}: labels must be a 3D integer array, got {labels.dtype} "
                f"with shape {labels.shape}"
            )
        if affine.shape != (4, 4) or not np.all(np.isfinite(affine)):
            raise MeshError(f"{where}: affine_lps must be a finite (4, 4) matrix")
        if abs(np.linalg.det(affine[:3, :3])) < 1e-12:
            raise MeshError(f"{where}: affine is singular; pass spacing/direction overrides")
        labels = labels.view()
        labels.setflags(write=False)
        affine.setflags(write=False)
        object.__setattr__(self, "labels", labels)
        object.__setattr__(self, "affine_lps", affine)

    @property
    def spacing(self) -> np.ndarray:
        """(3,) float64 voxel size along i, j, k (lengths of the affine's columns)."""
        return np.linalg.norm(self.affine_lps[:3, :3], axis=0)

    @property
    def direction(self) -> np.ndarray:
        """(3, 3) float64 unit LPS direction of each voxel axis, one per column."""
        return self.affine_lps[:3, :3] / self.spacing

    @property
    def origin(self) -> np.ndarray:
        """(3,) float64 LPS position of voxel (0, 0, 0)."""
        return self.affine_lps[:3, 3].copy()


def _vector(value: float | np.ndarray | tuple, name: str) -> np.ndarray:
    vector = (
        np.broadcast_to(np.asarray(value, dtype=np.float64), (3,))
        if np.ndim(value) == 0
        else np.asarray(value, dtype=np.float64)
    )
    if vector.shape != (3,) or not np.all(np.isfinite(vector)):
        raise ConfigError(f"{name} must be one number or three numbers, got {value!r}")
    return vector.copy()


def override_frame(
    affine_lps: np.ndarray,
    *,
    spacing: float | tuple[float, float, float] | None = None,
    origin: tuple[float, float, float] | None = None,
    direction: np.ndarray | None = None,
    scale: float | tuple[float, float, float] | None = None,
) -> np.ndarray:
    """Replace parts of a voxel-to-LPS affine, for headers with wrong units or orientation.

    The affine is split into ``origin + direction @ diag(spacing) @ index``; the given parts
    replace the header's, then ``scale`` multiplies the whole LPS frame, origin included
    (``affine = diag(scale, 1) @ affine``). ``scale`` is the way to convert header units to
    millimetres; a negative component mirrors that axis.

    Parameters
    ----------
    affine_lps : (4, 4) float64
    spacing : float or (3,) float64, optional
        Voxel size along i, j, k.
    origin : (3,) float64, optional
        LPS position of voxel (0, 0, 0).
    direction : (3, 3) float64 or (9,) float64, optional
        LPS direction of each voxel axis, one per column (row-major when flat); columns are
        normalised.
    scale : float or (3,) float64, optional
        Factor applied to LPS coordinates after the overrides.

    Returns
    -------
    (4, 4) float64

    Raises
    ------
    ConfigError
        When an override has the wrong size or is singular.

    Examples
    --------
    >>> affine = override_frame(np.eye(4), spacing=2.0, origin=(10, 0, 0), scale=0.5)
    >>> (affine @ [1, 0, 0, 1])[:3].tolist()
    [6.0, 0.0, 0.0]
    """
    affine = np.array(affine_lps, dtype=np.float64)
    matrix = affine[:3, :3]
    current_spacing = np.linalg.norm(matrix, axis=0)
    current_direction = matrix / np.where(current_spacing > 0, current_spacing, 1.0)
    new_spacing = current_spacing if spacing is None else _vector(spacing, "spacing")
    if np.any(new_spacing <= 0):
        raise ConfigError(f"spacing must be positive, got {new_spacing.tolist()}")
    new_direction = current_direction
    if direction is not None:
        new_direction = np.asarray(direction, dtype=np.float64).reshape(-1)
        if new_direction.shape != (9,):
            raise ConfigError(f"direction must be 3x3 (9 numbers), got {np.shape(direction)}")
        new_direction = new_direction.reshape(3, 3)
        lengths = np.linalg.norm(new_direction, axis=0)
        if np.any(lengths == 0) or abs(np.linalg.det(new_direction / lengths)) < 1e-6:
            raise ConfigError(f"direction {new_direction.tolist()} is singular")
        new_direction = new_direction / lengths
    affine[:3, :3] = new_direction * new_spacing
    if origin is not None:
        affine[:3, 3] = _vector(origin, "origin")
    if scale is not None:
        factors = _vector(scale, "scale")
        if np.any(factors == 0):
            raise ConfigError(f"scale must be non-zero, got {factors.tolist()}")
        affine = np.diag([*factors, 1.0]) @ affine
    return affine


def read_label_volume(
    path: str | os.PathLike,
    *,
    spacing: float | tuple[float, float, float] | None = None,
    origin: tuple[float, float, float] | None = None,
    direction: np.ndarray | None = None,
    scale: float | tuple[float, float, float] | None = None,
    affine_lps: np.ndarray | None = None,
) -> LabelVolume:
    """Read a segmentation and place it in LPS space, correcting the header where asked.

    The header's voxel-to-RAS affine becomes LPS through ``diag(-1, -1, 1, 1)``; then
    :func:`override_frame` applies ``spacing``, ``origin``, ``direction`` and ``scale``, or
    ``affine_lps`` replaces the frame outright.

    For the benchmark's ``segmentations/*.nii.gz`` the header unit is 0.036 mm (the 2.0
    spacing is 0.072 mm voxels), so ``scale=0.036`` puts the volume in the millimetre LPS
    frame of ``test103`` meshes and landmarks. Their raw ``segmentations/<id>.fcsv`` files hold
    the header's RAS numbers although labelled LPS; the matching ground truth is
    ``raw * (-0.036, -0.036, 0.036)``.

    Parameters
    ----------
    path : str or PathLike
        NIfTI ``.nii``/``.nii.gz`` or another format nibabel reads.
    spacing, origin, direction, scale
        Frame overrides, see :func:`override_frame`.
    affine_lps : (4, 4) float64, optional
        Full voxel-to-LPS affine; cannot be combined with the other overrides.

    Returns
    -------
    LabelVolume

    Raises
    ------
    MeshError
        When the file is missing, unreadable, not 3D, or holds non-integer values.
    ConfigError
        When overrides conflict or have the wrong size.
    """
    import nibabel

    path = Path(path)
    if not path.is_file():
        raise MeshError(f"{path}: no such label volume; check the path")
    try:
        image = nibabel.load(str(path))
        data = np.asanyarray(image.dataobj)
    except (OSError, EOFError, ValueError, nibabel.filebasedimages.ImageFileError) as error:
        raise MeshError(
            f"{path}: cannot read as a label volume ({error}); export it as NIfTI (.nii.gz)"
        ) from error
    while data.ndim > 3 and data.shape[-1] == 1:
        data = data[..., 0]
    if data.ndim != 3:
        raise MeshError(f"{path}: expected a 3D label volume, got shape {data.shape}")
    if not np.issubdtype(data.dtype, np.integer):
        if not np.all(np.isfinite(data)) or not np.array_equal(data, np.round(data)):
            raise MeshError(
                f"{path}: voxel values are not integer labels ({data.dtype}); "
                "threshold the image into a segmentation first"
            )
        data = data.astype(np.int32)
    header_affine = _RAS_TO_LPS @ np.asarray(image.affine, dtype=np.float64)
    overrides = {"spacing": spacing, "origin": origin, "direction": direction, "scale": scale}
    if affine_lps is not None:
        given = [name for name, value in overrides.items() if value is not None]
        if given:
            raise ConfigError(f"affine_lps replaces the whole frame; drop {', '.join(given)}")
        frame = np.asarray(affine_lps, dtype=np.float64)
    else:
        frame = override_frame(header_affine, **overrides)
    if not np.allclose(frame, header_affine):
        logger.info(
            "%s: header frame overridden; spacing now %s",
            path,
            np.round(np.linalg.norm(frame[:3, :3], axis=0), 6).tolist(),
        )
    return LabelVolume(labels=data, affine_lps=frame, source=str(path))
