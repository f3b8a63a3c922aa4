"""Folders of landmark files in, specimen-keyed :class:`LandmarkSet` mappings out."""

from __future__ import annotations

import logging
import os

from ..errors import LandmarkError
from ..io.landmarks import LandmarkSet, read_landmarks
from ..io.specimens import find_landmark_files

__all__ = ["load_landmark_folder"]

logger = logging.getLogger(__name__)


def load_landmark_folder(
    folder: str | os.PathLike, pattern: str | None = None
) -> dict[str, LandmarkSet]:
    """Read every landmark file of ``folder``, keyed by specimen id.

    Ids come from :func:`morphvq.io.specimens.specimen_id`, so ``152_1_Landmarks_GT.fcsv`` and
    ``152_1_Landmarks_MALPACA_EST.fcsv`` both map to ``"152_1"`` and pair up for evaluation.

    Parameters
    ----------
    folder : path-like
        Folder of ``.fcsv`` / ``.mrk.json`` files (not searched recursively).
    pattern : str, optional
        Regular expression for the id, passed to :func:`~morphvq.io.specimens.find_landmark_files`.

    Returns
    -------
    dict of str to LandmarkSet
        Sorted by id; each set's ``name`` is its specimen id.

    Raises
    ------
    LandmarkError
        The folder is missing or holds no landmark file, two files share an id, or a file is
        unreadable (the error names it).
    """
    files = find_landmark_files(folder, pattern)
    if not files:
        raise LandmarkError(f"{folder}: no landmark files (.fcsv, .mrk.json, .json) found")
    sets = {sid: read_landmarks(path, name=sid) for sid, path in sorted(files.items())}
    logger.info("read %d landmark files from %s", len(sets), folder)
    return sets
