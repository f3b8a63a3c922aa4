"""Specimen identifiers from file names, and pairing of meshes with their landmark files.

Real collections name the same specimen differently per file type (``152_10_Model.ply`` next to
``152_10_Landmarks_GT.fcsv``). Pairing by a shared identifier, and reporting every unpaired
file instead of dropping it, keeps a batch run from quietly landmarking fewer specimens than
the user thinks.
"""

from __future__ import annotations

import logging
import os
import re
from dataclasses import dataclass, field
from pathlib import Path

from ..errors import LandmarkError, MeshError, MorphvqError
from .meshes import MESH_FORMATS

__all__ = [
    "LANDMARK_EXTENSIONS",
    "Pairing",
    "find_landmark_files",
    "find_meshes",
    "pair_specimens",
    "specimen_id",
]

logger = logging.getLogger(__name__)

LANDMARK_EXTENSIONS: tuple[str, ...] = (".fcsv", ".mrk.json", ".json")

# Longest first so that "_Landmarks_GT" is removed whole rather than leaving "_Landmarks".
_SUFFIXES = (
    "_landmarks_malpaca_est",
    "_landmarks_est",
    "_landmarks_gt",
    "_malpaca_est",
    "_landmarks",
    "_fiducials",
    "_surface",
    "_model",
    "_mesh",
    "_est",
    "_lm",
    "_gt",
)
_DOUBLE_EXTENSIONS = (".mrk.json",)


def _strip_extension(name: str) -> str:
    lowered = name.lower()
    for extension in _DOUBLE_EXTENSIONS:
        if lowered.endswith(extension):
            return name[: -len(extension)]
    stem, _, _ = name.rpartition(".")
    return stem or name


def specimen_id(path: str | os.PathLike, pattern: str | None = None) -> str:
    """The specimen identifier a file name encodes, shared by its mesh and landmark files.

    Parameters
    ----------
    path : str or path
        Only the file name is used.
    pattern : str, optional
        Regular expression searched in the file name; its named group ``id``, or else its
        first group, is the identifier. Without it, the extension (``.mrk.json`` counts as one)
        and one common suffix such as ``_Model``, ``_Landmarks_GT`` or ``_LM`` (any case) are
        removed.

    Returns
    -------
    str

    Raises
    ------
    MorphvqError
        ``pattern`` is not a valid regex, has no group, or does not match the name.

    Examples
    --------
    >>> specimen_id("meshes/152_10_Model.ply"), specimen_id("152_10_Landmarks_GT.fcsv")
    ('152_10', '152_10')
    >>> specimen_id("a_17.mrk.json", pattern=r"a_(?P<id>\\d+)")
    '17'
    """
    name = Path(path).name
    if pattern is not None:
        try:
            regex = re.compile(pattern)
        except re.error as error:
            raise MorphvqError(
                f"specimen id pattern {pattern!r} is not a valid regex: {error}"
            ) from None
        if regex.groups == 0:
            raise MorphvqError(
                f"specimen id pattern {pattern!r} has no group; wrap the id part in "
                "parentheses or name it (?P<id>...)"
            )
        match = regex.search(name)
        if match is None:
            raise MorphvqError(
                f"{path}: file name {name!r} does not match the specimen id pattern {pattern!r}; "
                "fix the pattern or rename the file"
            )
        value = match.group("id") if "id" in regex.groupindex else match.group(1)
        if not value:
            raise MorphvqError(f"{path}: the specimen id pattern {pattern!r} matched an empty id")
        return value
    stem = _strip_extension(name)
    lowered = stem.lower()
    for suffix in _SUFFIXES:
        if lowered.endswith(suffix) and len(stem) > len(suffix):
            return stem[: -len(suffix)]
    return stem


def _has_extension(path: Path, extensions: tuple[str, ...]) -> bool:
    lowered = path.name.lower()
    return any(lowered.endswith(extension) for extension in extensions)


def _skip_reason(path: Path, extensions: tuple[str, ...], kind: str) -> str | None:
    """Why a folder entry is not an input (None when it is one); every skip is said aloud."""
    try:
        if path.is_symlink() and not path.exists():
            return "a broken symbolic link (or a link loop)"
        if path.is_dir():
            return "folder"
        if not path.is_file():
            return "not a regular file (a pipe, socket or device)"
    except OSError as error:  # e.g. a symlink loop: ELOOP
        return f"cannot be inspected ({error.strerror or type(error).__name__})"
    if not _has_extension(path, extensions):
        return f"not a {kind} file (extension not one of {', '.join(extensions)})"
    return None


def _collect(
    folder: str | os.PathLike,
    extensions: tuple[str, ...],
    pattern: str | None,
    kind: str,
    error: type[MorphvqError],
    skipped: dict[Path, str] | None = None,
) -> dict[str, Path]:
    folder = Path(folder)
    if not folder.is_dir():
        raise error(f"{folder}: {kind} folder not found; check the path")
    found: dict[str, Path] = {}
    for path in sorted(folder.iterdir()):
        # Hidden names include the temporary files of interrupted atomic writes.
        if path.name.startswith("."):
            continue
        reason = _skip_reason(path, extensions, kind)
        if reason:
            if reason != "folder":
                logger.warning("%s: skipped, %s", path, reason)
                if skipped is not None:
                    skipped[path] = reason
            continue
        identifier = specimen_id(path, pattern)
        if identifier in found:
            raise error(
                f"{found[identifier]} and {path} both map to specimen id {identifier!r}; "
                "remove or rename one, or pass a `pattern` that tells them apart"
            )
        found[identifier] = path
    return dict(sorted(found.items()))


def find_meshes(
    folder: str | os.PathLike, pattern: str | None = None, skipped: dict | None = None
) -> dict[str, Path]:
    """Mesh files directly in ``folder``, keyed by specimen id (see :func:`specimen_id`).

    ``skipped``, when given, receives every entry that is not a mesh, with the reason.

    Raises
    ------
    MeshError
        The folder is missing, or two files map to the same id (both are named).
    """
    return _collect(folder, MESH_FORMATS.choices(), pattern, "mesh", MeshError, skipped)


def find_landmark_files(folder: str | os.PathLike, pattern: str | None = None) -> dict[str, Path]:
    """Landmark files (``.fcsv``, ``.mrk.json``, ``.json``) in ``folder``, keyed by specimen id.

    Raises
    ------
    LandmarkError
        The folder is missing, or two files map to the same id (both are named).
    """
    return _collect(folder, LANDMARK_EXTENSIONS, pattern, "landmark", LandmarkError)


@dataclass(frozen=True)
class Pairing:
    """Meshes matched to landmark files by specimen id, with everything left unmatched.

    Attributes
    ----------
    paired : dict of str to (Path, Path)
        Specimen id to ``(mesh_path, landmark_path)``, sorted by id.
    meshes_only : dict of str to Path
        Meshes without landmarks: the specimens to landmark, or a naming mismatch to log.
    landmarks_only : dict of str to Path
        Landmark files without a mesh; usually a naming mismatch the caller should report.
    """

    paired: dict[str, tuple[Path, Path]] = field(default_factory=dict)
    meshes_only: dict[str, Path] = field(default_factory=dict)
    landmarks_only: dict[str, Path] = field(default_factory=dict)


def pair_specimens(meshes: dict[str, Path], landmarks: dict[str, Path]) -> Pairing:
    """Match meshes and landmark files that share a specimen id, keeping both leftovers.

    Parameters
    ----------
    meshes, landmarks : dict of str to Path
        As returned by :func:`find_meshes` and :func:`find_landmark_files`.

    Returns
    -------
    Pairing
    """
    paired = {
        key: (Path(meshes[key]), Path(landmarks[key]))
        for key in sorted(meshes.keys() & landmarks.keys())
    }
    meshes_only = {key: Path(meshes[key]) for key in sorted(meshes.keys() - landmarks.keys())}
    landmarks_only = {key: Path(landmarks[key]) for key in sorted(landmarks.keys() - meshes.keys())}
    return Pairing(paired=paired, meshes_only=meshes_only, landmarks_only=landmarks_only)
