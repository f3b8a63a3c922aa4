"""Landmark sets and their file formats (Slicer .fcsv and .mrk.json, CSV, TPS, Morphologika).

Why one module of about 470 lines: Slicer's two markup formats (.fcsv, .mrk.json) and the LandmarkSet they share, kept together so both stay in step.
"""

from __future__ import annotations

import csv
import io
import json
import logging
import math
import os
from dataclasses import dataclass, field
from pathlib import Path

import numpy as np

from ..atomic import write_text_atomic
from ..errors import LandmarkError
from .specimens import specimen_id

__all__ = [
    "MARKUPS_SCHEMA_URL",
    "LandmarkSet",
    "check_landmark_count",
    "read_fcsv",
    "read_landmarks",
    "read_mrk_json",
    "write_fcsv",
    "write_landmarks",
    "write_mrk_json",
]

logger = logging.getLogger(__name__)

_FRAMES = ("LPS", "RAS")


@dataclass(frozen=True)
class LandmarkSet:
    """Ordered landmarks of one specimen.

    Attributes
    ----------
    points : (n_landmarks, 3) float64
        Coordinates in ``coordinate_system`` (millimetres in the real data).
    labels : tuple of str
        One label per landmark (Slicer's ``label`` column); row order is the landmark identity.
    descriptions : tuple of str
        One description per landmark; ``"Semi"`` marks a semilandmark (Slicer convention).
    coordinate_system : {"LPS", "RAS"}
    name : str
        Specimen identifier.
    source : str or None
        File it was read from, for error messages.
    """

    points: np.ndarray
    labels: tuple[str, ...]
    descriptions: tuple[str, ...] = field(default=())
    coordinate_system: str = "LPS"
    name: str = ""
    source: str | None = None

    def __post_init__(self) -> None:
        where = self.source or self.name or "landmarks"
        points = np.array(self.points, dtype=np.float64)
        if points.ndim != 2 or points.shape[1] != 3:
            raise LandmarkError(f"{where}: points must be (n, 3), got shape {points.shape}")
        if not np.all(np.isfinite(points)):
            bad = np.flatnonzero(~np.all(np.isfinite(points), axis=1)) + 1
            raise LandmarkError(
                f"{where}: non-finite coordinates in landmark row(s) {bad.tolist()}"
            )
        labels = tuple(str(label) for label in self.labels)
        if len(labels) != len(points):
            raise LandmarkError(f"{where}: {len(labels)} labels for {len(points)} points")
        descriptions = tuple(str(d) for d in self.descriptions) or ("",) * len(points)
        if len(descriptions) != len(points):
            raise LandmarkError(
                f"{where}: {len(descriptions)} descriptions for {len(points)} points"
            )
        if self.coordinate_system not in _FRAMES:
            raise LandmarkError(
                f"{where}: coordinate system {self.coordinate_system!r} is not LPS or RAS"
            )
        points.setflags(write=False)
        object.__setattr__(self, "points", points)
        object.__setattr__(self, "labels", labels)
        object.__setattr__(self, "descriptions", descriptions)

    def __len__(self) -> int:
        return len(self.points)

    @property
    def is_semilandmark(self) -> np.ndarray:
        """(n_landmarks,) bool: rows whose description is ``"Semi"``."""
        return np.array([d.strip().lower() == "semi" for d in self.descriptions], dtype=bool)

    def to_frame(self, coordinate_system: str) -> LandmarkSet:
        """The same landmarks expressed in ``coordinate_system`` (LPS <-> RAS negates x and y)."""
        if coordinate_system not in _FRAMES:
            raise LandmarkError(f"coordinate system {coordinate_system!r} is not LPS or RAS")
        if coordinate_system == self.coordinate_system:
            return self
        flipped = self.points * np.array([-1.0, -1.0, 1.0])
        return self.with_points(flipped, coordinate_system=coordinate_system)

    def with_points(self, points: np.ndarray, **changes) -> LandmarkSet:
        """A copy with new coordinates (same labels/descriptions unless overridden)."""
        kwargs = dict(
            points=points,
            labels=self.labels,
            descriptions=self.descriptions,
            coordinate_system=self.coordinate_system,
            name=self.name,
            source=self.source,
        )
        kwargs.update(changes)
        return LandmarkSet(**kwargs)


MARKUPS_SCHEMA_URL = (
    "https://raw.githubusercontent.com/slicer/slicer/master/Modules/Loadable/Markups/"
    "Resources/Schema/markups-schema-v1.0.3.json#"
)
_FCSV_COLUMNS = (
    "id", "x", "y", "z", "ow", "ox", "oy", "oz", "vis", "sel", "lock", "label", "desc",
    "associatedNodeID",
)  # fmt: skip
_FCSV_VERSION = "4.11"
# Slicer before 4.11 wrote the frame as a number: 0 = RAS, 1 = LPS.
_LEGACY_FRAME_CODES = {"0": "RAS", "1": "LPS"}
# Slicer stores a point's orientation as a row-major 3x3 matrix; this is "no rotation" per frame.
_ORIENTATION = {
    "LPS": [-1.0, -0.0, -0.0, -0.0, -1.0, -0.0, 0.0, 0.0, 1.0],
    "RAS": [1.0, 0.0, 0.0, 0.0, 1.0, 0.0, 0.0, 0.0, 1.0],
}


def _read_text(path: Path, kind: str) -> str:
    if not path.exists():
        raise LandmarkError(f"{path}: {kind} file not found; check the path and the folder name")
    if path.is_dir():
        raise LandmarkError(f"{path}: is a folder, not a {kind} file")
    try:
        return path.read_text(encoding="utf-8-sig")
    except UnicodeDecodeError as error:
        raise LandmarkError(
            f"{path}: not a UTF-8 text file ({error}); is it really a {kind} file?"
        ) from None


def _parse_frame(value: str, where: str) -> str:
    frame = value.strip().upper()
    frame = _LEGACY_FRAME_CODES.get(frame, frame)
    if frame not in _FRAMES:
        raise LandmarkError(
            f"{where}: unknown coordinate system {value.strip()!r}; expected LPS or RAS "
            "(or the legacy codes 0 = RAS, 1 = LPS). Re-save the file from Slicer"
        )
    return frame


def _coordinate(text: object, axis: str, where: str) -> float:
    """One finite coordinate, or an error that says which row and value are wrong."""
    if isinstance(text, bool) or not isinstance(text, int | float | str):
        raise LandmarkError(f"{where}: {axis} coordinate {text!r} is not a number; fix the value")
    try:
        value = float(text)
    except ValueError:
        raise LandmarkError(
            f"{where}: {axis} coordinate {text!r} is not a number; fix or remove the row"
        ) from None
    if not math.isfinite(value):
        raise LandmarkError(
            f"{where}: {axis} coordinate is {text!r}; the landmark was never placed, place it "
            "in Slicer or remove the row"
        )
    return value


def read_fcsv(path: str | os.PathLike, name: str | None = None) -> LandmarkSet:
    """Read a Slicer markups ``.fcsv`` file, keeping row order, labels and descriptions.

    Parameters
    ----------
    path : str or path
    name : str, optional
        Specimen name; defaults to :func:`~morphvq.io.specimens.specimen_id` of the file.

    Returns
    -------
    LandmarkSet
        In the file's coordinate system (``# CoordinateSystem`` header; the legacy codes
        0/1 mean RAS/LPS; a file without the header is read as RAS, Slicer's old default).

    Raises
    ------
    LandmarkError
        Missing file, unknown coordinate system, a row with the wrong number of fields
        (a truncated file), non-numeric or NaN coordinates, or no points at all.
    """
    path = Path(path)
    text = _read_text(path, "fcsv")
    frame: str | None = None
    columns = _FCSV_COLUMNS
    points, labels, descriptions = [], [], []
    for line_number, line in enumerate(text.splitlines(), start=1):
        if not line.strip():
            continue
        if line.lstrip().startswith("#"):
            key, _, value = line.lstrip()[1:].partition("=")
            key = key.strip().lower()
            if key == "coordinatesystem":
                frame = _parse_frame(value, f"{path} line {line_number}")
            elif key == "columns":
                columns = tuple(column.strip() for column in value.split(","))
                missing = [axis for axis in ("x", "y", "z") if axis not in columns]
                if missing:
                    raise LandmarkError(
                        f"{path} line {line_number}: the columns header lacks {missing}; "
                        "re-save the file from Slicer"
                    )
            continue
        where = f"{path} line {line_number}"
        fields = next(csv.reader([line]))
        if len(fields) != len(columns):
            raise LandmarkError(
                f"{where}: {len(fields)} fields where the header declares {len(columns)} "
                f"({','.join(columns)}); the file is truncated or was edited by hand, "
                "fix or remove that row"
            )
        row = dict(zip(columns, fields, strict=True))
        points.append([_coordinate(row[axis], axis, where) for axis in ("x", "y", "z")])
        labels.append(row.get("label", str(len(labels) + 1)))
        descriptions.append(row.get("desc", ""))
    if not points:
        raise LandmarkError(
            f"{path}: no landmark rows found (only a header, or an empty file); "
            "export the markups again from Slicer"
        )
    if frame is None:
        logger.warning("%s: no '# CoordinateSystem' header, assuming RAS (old Slicer)", path)
        frame = "RAS"
    return LandmarkSet(
        points=np.array(points),
        labels=tuple(labels),
        descriptions=tuple(descriptions),
        coordinate_system=frame,
        name=specimen_id(path) if name is None else name,
        source=str(path),
    )


def write_fcsv(
    path: str | os.PathLike,
    landmarks: LandmarkSet,
    *,
    version: str = _FCSV_VERSION,
    locked: bool = False,
) -> Path:
    """Write ``landmarks`` atomically as a Slicer ``.fcsv`` file Slicer 4.11+ opens directly.

    Coordinates are written with ``repr`` precision, so reading the file back gives the same
    float64 values. Labels containing commas are quoted.

    Parameters
    ----------
    path : str or path
    landmarks : LandmarkSet
        Written in its own ``coordinate_system``.
    version : str, default "4.11"
        Version number in the first header line.
    locked : bool, default False
        Value of every row's ``lock`` column; unlocked lets users drag estimates in Slicer.

    Returns
    -------
    Path
    """
    buffer = io.StringIO()
    buffer.write(f"# Markups fiducial file version = {version}\n")
    buffer.write(f"# CoordinateSystem = {landmarks.coordinate_system}\n")
    buffer.write(f"# columns = {','.join(_FCSV_COLUMNS)}\n")
    writer = csv.writer(buffer, lineterminator="\n")
    for index, (point, label, description) in enumerate(
        zip(landmarks.points.tolist(), landmarks.labels, landmarks.descriptions, strict=True)
    ):
        writer.writerow(
            [f"vtkMRMLMarkupsFiducialNode_{index}", *(repr(value) for value in point)]
            + [0, 0, 0, 1, 1, 1, int(locked), label, description, ""]
        )
    return write_text_atomic(path, buffer.getvalue())


def read_mrk_json(path: str | os.PathLike, name: str | None = None) -> LandmarkSet:
    """Read the fiducial list of a Slicer ``.mrk.json`` markups file.

    Descriptions are kept, so semilandmarks (description ``"Semi"``) stay flagged.

    Raises
    ------
    LandmarkError
        Missing or truncated file, no or several fiducial lists, unknown coordinate system or
        units, a point whose position is missing, non-numeric or NaN, or no points.
    """
    path = Path(path)
    text = _read_text(path, "markups JSON")
    try:
        document = json.loads(text)
    except json.JSONDecodeError as error:
        raise LandmarkError(
            f"{path}: not valid JSON at line {error.lineno} column {error.colno} ({error.msg}); "
            "the file is truncated or corrupt, save it again from Slicer"
        ) from None
    if not isinstance(document, dict) or not isinstance(document.get("markups"), list):
        raise LandmarkError(f"{path}: no 'markups' list; this is not a Slicer markups JSON file")
    fiducials = [
        m for m in document["markups"] if isinstance(m, dict) and m.get("type") == "Fiducial"
    ]
    if len(fiducials) != 1:
        found = [m.get("type") for m in document["markups"] if isinstance(m, dict)]
        raise LandmarkError(
            f"{path}: expected exactly one 'Fiducial' markup, found {len(fiducials)} "
            f"(types: {found}); keep one point list per file"
        )
    markup = fiducials[0]
    frame = _parse_frame(str(markup.get("coordinateSystem", "LPS")), str(path))
    units = markup.get("coordinateUnits", "mm")
    if units != "mm":
        raise LandmarkError(
            f"{path}: coordinateUnits is {units!r}; morphvq expects millimetres ('mm'), "
            "convert the points in Slicer first"
        )
    control_points = markup.get("controlPoints") or []
    points, labels, descriptions = [], [], []
    for index, point in enumerate(control_points):
        where = f"{path} control point {index + 1}"
        if not isinstance(point, dict):
            raise LandmarkError(f"{where}: is not a JSON object; save the file again from Slicer")
        status = point.get("positionStatus", "defined")
        if status != "defined":
            raise LandmarkError(
                f"{where} ({point.get('label', '')!r}): positionStatus is {status!r}; "
                "place the landmark in Slicer or remove it"
            )
        position = point.get("position")
        if not isinstance(position, list) or len(position) != 3:
            raise LandmarkError(
                f"{where}: 'position' must be a list of 3 numbers, got {position!r}"
            )
        points.append([_coordinate(v, a, where) for v, a in zip(position, "xyz", strict=True)])
        labels.append(str(point.get("label", index + 1)))
        descriptions.append(str(point.get("description", "")))
    if not points:
        raise LandmarkError(f"{path}: the fiducial list holds no control points")
    return LandmarkSet(
        points=np.array(points),
        labels=tuple(labels),
        descriptions=tuple(descriptions),
        coordinate_system=frame,
        name=specimen_id(path) if name is None else name,
        source=str(path),
    )


def write_mrk_json(path: str | os.PathLike, landmarks: LandmarkSet) -> Path:
    """Write ``landmarks`` atomically as a Slicer markups JSON (schema v1.0.3) fiducial list.

    Returns
    -------
    Path
    """
    control_points = [
        {
            "id": str(index + 1),
            "label": label,
            "description": description,
            "associatedNodeID": "",
            "position": point,
            "orientation": _ORIENTATION[landmarks.coordinate_system],
            "selected": True,
            "locked": False,
            "visibility": True,
            "positionStatus": "defined",
        }
        for index, (point, label, description) in enumerate(
            zip(landmarks.points.tolist(), landmarks.labels, landmarks.descriptions, strict=True)
        )
    ]
    document = {
        "@schema": MARKUPS_SCHEMA_URL,
        "markups": [
            {
                "type": "Fiducial",
                "coordinateSystem": landmarks.coordinate_system,
                "coordinateUnits": "mm",
                "locked": False,
                "fixedNumberOfControlPoints": False,
                "labelFormat": "%N-%d",
                "lastUsedControlPointNumber": len(control_points),
                "controlPoints": control_points,
                "measurements": [],
            }
        ],
    }
    return write_text_atomic(path, json.dumps(document, indent=4, allow_nan=False) + "\n")


def _landmark_format(path: Path) -> str:
    lowered = path.name.lower()
    if lowered.endswith(".fcsv"):
        return "fcsv"
    if lowered.endswith(".json"):
        return "json"
    raise LandmarkError(
        f"{path}: unsupported landmark extension; use .fcsv, .mrk.json or .json "
        "(tables: write_landmark_csv, write_tps, write_morphologika)"
    )


def read_landmarks(path: str | os.PathLike, name: str | None = None) -> LandmarkSet:
    """Read a landmark file, choosing the reader from the extension (.fcsv, .mrk.json, .json).

    Raises
    ------
    LandmarkError
        Unsupported extension, or any error of :func:`read_fcsv` / :func:`read_mrk_json`.
    """
    path = Path(path)
    if _landmark_format(path) == "fcsv":
        return read_fcsv(path, name=name)
    return read_mrk_json(path, name=name)


def write_landmarks(path: str | os.PathLike, landmarks: LandmarkSet) -> Path:
    """Write a landmark file, choosing the format from the extension (.fcsv, .mrk.json, .json).

    Raises
    ------
    LandmarkError
        Unsupported extension.
    """
    path = Path(path)
    if _landmark_format(path) == "fcsv":
        return write_fcsv(path, landmarks)
    return write_mrk_json(path, landmarks)


def check_landmark_count(
    landmarks: LandmarkSet, expected: int, source: str | os.PathLike | None = None
) -> None:
    """Fail early when a specimen has a different number of landmarks than the scheme.

    Landmark identity is the row index, so one missing row shifts every later landmark.

    Raises
    ------
    LandmarkError
        Naming the file, both counts and the fix.
    """
    if len(landmarks) != expected:
        where = source or landmarks.source or landmarks.name or "landmarks"
        raise LandmarkError(
            f"{where}: {len(landmarks)} landmarks, expected {expected}; every specimen must "
            "use the same landmark scheme in the same order, fix or exclude this file"
        )
