"""Where the files of a landmark output folder go: one subfolder per format.

SlicerMorph's GPA module (and any tool that reads "every file of this type in a folder")
wants a folder of landmark files and nothing else, so each format has its own subfolder::

    OUT/
      mrk/<id>.mrk.json         Slicer markups JSON, one per specimen (open in SlicerMorph GPA)
      fcsv/<id>.fcsv            the same landmarks as Slicer .fcsv
      tables/landmarks.csv      every specimen, long table (uncertainty_mm, flagged)
      tables/landmarks.tps      geomorph ``readland.tps(..., specID = "ID")``
      tables/landmarks_morphologika.txt    geomorph ``read.morphologika``
      run.json  flags.json  estimates.npz  figures/  targets/<id>.npz   (bookkeeping, on top)

``morphvq semilandmarks`` uses the same ``mrk/`` and ``tables/`` names. Older morphvq
versions wrote every file flat into ``OUT``; `prediction_files` still reads such a folder and
`move_flat_layout` moves one into the subfolders. Every writer and reader of these folders
takes its paths from here, so the layout is defined once.
"""

from __future__ import annotations

import logging
import os
from dataclasses import dataclass
from pathlib import Path

__all__ = [
    "ESTIMATES_NPZ",
    "FCSV_DIR",
    "FIGURES_DIR",
    "FLAGS_JSON",
    "MORPHOLOGIKA_TABLE",
    "MRK_DIR",
    "OutputLayout",
    "PREDICTIONS_CSV",
    "RUN_JSON",
    "TABLES_DIR",
    "TARGETS_DIR",
    "TPS_TABLE",
    "move_flat_layout",
    "prediction_files",
]

logger = logging.getLogger(__name__)

MRK_DIR = "mrk"
FCSV_DIR = "fcsv"
TABLES_DIR = "tables"
TARGETS_DIR = "targets"
FIGURES_DIR = "figures"

MRK_SUFFIX = ".mrk.json"
FCSV_SUFFIX = ".fcsv"

PREDICTIONS_CSV = "landmarks.csv"
TPS_TABLE = "landmarks.tps"
MORPHOLOGIKA_TABLE = "landmarks_morphologika.txt"
TABLES = (PREDICTIONS_CSV, TPS_TABLE, MORPHOLOGIKA_TABLE)

RUN_JSON = "run.json"
FLAGS_JSON = "flags.json"
ESTIMATES_NPZ = "estimates.npz"


@dataclass(frozen=True)
class OutputLayout:
    """The paths of one landmark output folder ``root``."""

    root: Path

    def __post_init__(self) -> None:
        object.__setattr__(self, "root", Path(self.root))

    @property
    def mrk_dir(self) -> Path:
        return self.root / MRK_DIR

    @property
    def fcsv_dir(self) -> Path:
        return self.root / FCSV_DIR

    @property
    def tables_dir(self) -> Path:
        return self.root / TABLES_DIR

    @property
    def targets_dir(self) -> Path:
        return self.root / TARGETS_DIR

    def mrk(self, specimen: str) -> Path:
        return self.mrk_dir / f"{specimen}{MRK_SUFFIX}"

    def fcsv(self, specimen: str) -> Path:
        return self.fcsv_dir / f"{specimen}{FCSV_SUFFIX}"

    def table(self, name: str) -> Path:
        return self.tables_dir / name

    def target_result(self, specimen: str) -> Path:
        return self.targets_dir / f"{specimen}.npz"

    @property
    def predictions_csv(self) -> Path:
        return self.table(PREDICTIONS_CSV)

    @property
    def tps(self) -> Path:
        return self.table(TPS_TABLE)

    @property
    def morphologika(self) -> Path:
        return self.table(MORPHOLOGIKA_TABLE)

    @property
    def run_json(self) -> Path:
        return self.root / RUN_JSON

    @property
    def flags_json(self) -> Path:
        return self.root / FLAGS_JSON

    @property
    def estimates(self) -> Path:
        return self.root / ESTIMATES_NPZ

    @property
    def correspondence_figure(self) -> Path:
        return self.root / FIGURES_DIR / "correspondence.png"

    def find_table(self, name: str) -> Path | None:
        """``tables/<name>``, else ``<name>`` on top (the flat layout), else None."""
        for path in (self.table(name), self.root / name):
            if path.is_file():
                return path
        return None


def _by_suffix(folder: Path, suffix: str) -> dict[str, Path]:
    if not folder.is_dir():
        return {}
    return {
        p.name[: -len(suffix)]: p
        for p in sorted(folder.glob(f"*{suffix}"))
        if p.is_file() and len(p.name) > len(suffix) and not p.name.startswith(".")
    }  # a leading dot: an atomic write's temporary (see morphvq.atomic), never a specimen


def prediction_files(out_dir: str | os.PathLike) -> dict[str, Path] | None:
    """The per-specimen landmark files of a morphvq output folder, keyed by specimen id.

    Looks in ``mrk/``, then ``fcsv/`` (a folder whose ``mrk/`` was removed), then for
    ``<id>.mrk.json`` on top (the flat layout of older versions). None when there are none:
    ``out_dir`` is then a plain folder of landmark files (another tool's), for
    :func:`morphvq.evaluation.loading.load_landmark_folder` and its id rules.
    """
    layout = OutputLayout(Path(out_dir))
    for folder, suffix in (
        (layout.mrk_dir, MRK_SUFFIX),
        (layout.fcsv_dir, FCSV_SUFFIX),
        (layout.root, MRK_SUFFIX),
    ):
        files = _by_suffix(folder, suffix)
        if files:
            return files
    return None


def move_flat_layout(out_dir: str | os.PathLike) -> list[Path]:
    """Move an older, flat landmark output folder's files into the per-format subfolders.

    Only a folder that a ``morphvq landmark`` run wrote (it has ``run.json`` or ``targets/``)
    is touched, so a folder of someone's own landmark files is never rearranged. Each file
    moves with one ``os.replace`` (atomic; an interrupted move leaves every file whole, in
    one place or the other, and the next run finishes it). Where the subfolder already holds
    the same name, that copy was written later and the flat one is deleted.

    Returns
    -------
    list of Path
        The new paths of the files moved.
    """
    layout = OutputLayout(Path(out_dir))
    if not (layout.run_json.is_file() or layout.targets_dir.is_dir()):
        return []
    moves = [(p, layout.mrk(sid)) for sid, p in _by_suffix(layout.root, MRK_SUFFIX).items()]
    moves += [(p, layout.fcsv(sid)) for sid, p in _by_suffix(layout.root, FCSV_SUFFIX).items()]
    moves += [(layout.root / n, layout.table(n)) for n in TABLES if (layout.root / n).is_file()]
    moved = []
    for old, new in moves:
        if new.exists():
            old.unlink()
            continue
        new.parent.mkdir(parents=True, exist_ok=True)
        os.replace(old, new)
        moved.append(new)
    if moves:
        logger.info(
            "%s: moved %d files of the older flat layout into %s/, %s/ and %s/",
            layout.root,
            len(moved),
            MRK_DIR,
            FCSV_DIR,
            TABLES_DIR,
        )
    return moved
