"""Multi-specimen landmark tables for statistics software: long CSV, TPS and Morphologika.

Geometric morphometrics happens downstream in R (geomorph ``readland.tps``,
``read.morphologika``) or pandas, so these writers target those readers exactly. Landmark
identity is the row index, hence every writer refuses sets with different landmark counts.

Why one module of about 430 lines: the tabular landmark formats (CSV, TPS, Morphologika), each a reader and writer pair that round-trips with the others.
"""

from __future__ import annotations

import csv
import io
import logging
import os
from collections.abc import Mapping
from pathlib import Path

import numpy as np

from ..atomic import write_text_atomic
from ..errors import LandmarkError
from .landmarks import LandmarkSet

__all__ = [
    "read_landmark_csv",
    "read_landmark_csv_columns",
    "read_morphologika",
    "read_tps",
    "write_landmark_csv",
    "write_morphologika",
    "write_tps",
]

logger = logging.getLogger(__name__)

_CSV_COLUMNS = ("specimen", "landmark", "label", "x", "y", "z", "coordinate_system", "description")


def _check_sets(path: Path, sets: Mapping[str, LandmarkSet]) -> int:
    """The shared landmark count, or an error naming the specimens that differ."""
    if not sets:
        raise LandmarkError(f"{path}: no landmark sets to write; pass at least one specimen")
    counts = {name: len(landmarks) for name, landmarks in sets.items()}
    expected = next(iter(counts.values()))
    differing = {name: count for name, count in counts.items() if count != expected}
    if differing:
        raise LandmarkError(
            f"{path}: every specimen needs the same number of landmarks; the first has "
            f"{expected}, but {differing} differ. Fix or exclude those specimens"
        )
    for name in sets:
        if not str(name) or any(character in str(name) for character in "\n\r"):
            raise LandmarkError(f"{path}: specimen name {name!r} is empty or has a line break")
    return expected


def _number(text: str, where: str) -> float:
    try:
        value = float(text)
    except ValueError:
        raise LandmarkError(f"{where}: {text!r} is not a number; fix the value") from None
    if not np.isfinite(value):
        raise LandmarkError(f"{where}: coordinate {text!r} is not finite; fix or remove it")
    return value


def _read(path: Path, kind: str) -> str:
    if not path.is_file():
        raise LandmarkError(f"{path}: {kind} file not found; check the path")
    return path.read_text(encoding="utf-8-sig")


def write_landmark_csv(
    path: str | os.PathLike,
    sets: Mapping[str, LandmarkSet],
    extra_columns: Mapping[str, np.ndarray] | None = None,
) -> Path:
    """Write landmarks as one tidy row per specimen and landmark.

    Columns: ``specimen, landmark`` (1-based row index), ``label, x, y, z,
    coordinate_system, description``, then one column per ``extra_columns`` entry.

    Parameters
    ----------
    path : str or path
    sets : mapping of str to LandmarkSet
        Specimen name to its landmarks; all must have the same count.
    extra_columns : mapping of str to (n_specimens, n_landmarks) array, optional
        Per-landmark values such as ``uncertainty_mm`` or ``flagged``, rows in the order of
        ``sets``.

    Returns
    -------
    Path

    Raises
    ------
    LandmarkError
        Different landmark counts, or an extra column of the wrong shape or name.
    """
    path = Path(path)
    n_landmarks = _check_sets(path, sets)
    extras = {}
    for column, values in (extra_columns or {}).items():
        values = np.asarray(values)
        if column in _CSV_COLUMNS:
            raise LandmarkError(f"{path}: extra column {column!r} clashes with a standard column")
        if values.shape != (len(sets), n_landmarks):
            raise LandmarkError(
                f"{path}: extra column {column!r} has shape {values.shape}, expected "
                f"({len(sets)}, {n_landmarks}) = (n_specimens, n_landmarks)"
            )
        extras[column] = values.tolist()
    buffer = io.StringIO()
    writer = csv.writer(buffer, lineterminator="\n")
    writer.writerow([*_CSV_COLUMNS, *extras])
    for row, (name, landmarks) in enumerate(sets.items()):
        for index in range(n_landmarks):
            writer.writerow(
                [name, index + 1, landmarks.labels[index]]
                + [repr(value) for value in landmarks.points[index].tolist()]
                + [landmarks.coordinate_system, landmarks.descriptions[index]]
                + [_format_extra(values[row][index]) for values in extras.values()]
            )
    return write_text_atomic(path, buffer.getvalue())


def _format_extra(value: object) -> str:
    return repr(value) if isinstance(value, float) else str(value)


def _csv_rows(path: Path) -> tuple[list[str], list[tuple[int, dict[str, str]]]]:
    reader = csv.reader(io.StringIO(_read(path, "landmark CSV")))
    header = next(reader, None)
    if header is None:
        raise LandmarkError(f"{path}: the file is empty; write it with write_landmark_csv")
    missing = [column for column in ("specimen", "landmark", "x", "y", "z") if column not in header]
    if missing:
        raise LandmarkError(f"{path}: header lacks column(s) {missing}; found {header}")
    rows = []
    for line_number, fields in enumerate(reader, start=2):
        if not fields:
            continue
        if len(fields) != len(header):
            raise LandmarkError(
                f"{path} line {line_number}: {len(fields)} fields, header has {len(header)}; "
                "the file is truncated or was edited by hand"
            )
        rows.append((line_number, dict(zip(header, fields, strict=True))))
    if not rows:
        raise LandmarkError(f"{path}: no landmark rows below the header")
    return header, rows


def _grouped(path: Path, rows: list[tuple[int, dict[str, str]]]) -> dict[str, list]:
    """Rows per specimen in landmark order, checking the indices run 1..n without gaps."""
    groups: dict[str, list] = {}
    for line_number, row in rows:
        groups.setdefault(row["specimen"], []).append((line_number, row))
    for name, members in groups.items():
        try:
            members.sort(key=lambda member: int(member[1]["landmark"]))
            indices = [int(member[1]["landmark"]) for member in members]
        except ValueError:
            raise LandmarkError(
                f"{path}: specimen {name!r} has a non-integer landmark index"
            ) from None
        if indices != list(range(1, len(indices) + 1)):
            raise LandmarkError(
                f"{path}: specimen {name!r} has landmark indices {indices}, "
                f"expected 1..{len(indices)}; a row is missing or duplicated"
            )
    return groups


def read_landmark_csv(path: str | os.PathLike) -> dict[str, LandmarkSet]:
    """Read a table written by :func:`write_landmark_csv` (extra columns are ignored here).

    Returns
    -------
    dict of str to LandmarkSet
        In order of first appearance.

    Raises
    ------
    LandmarkError
        Missing columns, wrong field counts, non-numeric coordinates, gaps in landmark indices.
    """
    path = Path(path)
    _, rows = _csv_rows(path)
    sets = {}
    for name, members in _grouped(path, rows).items():
        points = [
            [_number(row[axis], f"{path} line {line}, column {axis}") for axis in "xyz"]
            for line, row in members
        ]
        frames = {row.get("coordinate_system", "LPS") or "LPS" for _, row in members}
        if len(frames) != 1:
            raise LandmarkError(f"{path}: specimen {name!r} mixes coordinate systems {frames}")
        sets[name] = LandmarkSet(
            points=np.array(points),
            labels=tuple(row.get("label", str(k + 1)) for k, (_, row) in enumerate(members)),
            descriptions=tuple(row.get("description", "") for _, row in members),
            coordinate_system=frames.pop(),
            name=name,
            source=str(path),
        )
    return sets


def read_landmark_csv_columns(path: str | os.PathLike) -> dict[str, np.ndarray]:
    """The extra per-landmark columns of a landmark CSV, as (n_specimens, n_landmarks) arrays.

    Values parse as float where every entry is numeric, as bool where every entry is
    ``True``/``False``, and stay strings otherwise.
    """
    path = Path(path)
    header, rows = _csv_rows(path)
    groups = _grouped(path, rows)
    extras = [column for column in header if column not in _CSV_COLUMNS]
    result = {}
    for column in extras:
        table = [[row[column] for _, row in members] for members in groups.values()]
        if len({len(values) for values in table}) != 1:
            raise LandmarkError(f"{path}: specimens have different landmark counts")
        flat = {value for values in table for value in values}
        if flat <= {"True", "False"}:
            result[column] = np.array(table) == "True"
            continue
        try:
            result[column] = np.array(table, dtype=np.float64)
        except ValueError:
            result[column] = np.array(table, dtype=str)
    return result


def write_tps(path: str | os.PathLike, sets: Mapping[str, LandmarkSet]) -> Path:
    """Write landmarks in the TPS format geomorph's ``readland.tps`` reads (``LM3=``, ``ID=``).

    TPS stores no labels or frame; coordinates are written as they are.

    Raises
    ------
    LandmarkError
        Different landmark counts or an unusable specimen name.
    """
    path = Path(path)
    n_landmarks = _check_sets(path, sets)
    lines = []
    for name, landmarks in sets.items():
        lines.append(f"LM3={n_landmarks}")
        lines.extend(
            " ".join(repr(value) for value in point) for point in landmarks.points.tolist()
        )
        lines.append(f"ID={name}")
    return write_text_atomic(path, "\n".join(lines) + "\n")


def read_tps(path: str | os.PathLike, coordinate_system: str = "LPS") -> dict[str, LandmarkSet]:
    """Read a 3D TPS file; ``SCALE=`` multiplies the coordinates, as in geomorph.

    Parameters
    ----------
    path : str or path
    coordinate_system : {"LPS", "RAS"}, default "LPS"
        TPS does not record a frame; this is the one the points are in.

    Raises
    ------
    LandmarkError
        Truncated blocks, 2D coordinates, non-numeric values, missing or duplicate ``ID=``.
    """
    path = Path(path)
    lines = [line.strip() for line in _read(path, "TPS").splitlines()]
    sets: dict[str, LandmarkSet] = {}
    position = 0
    while position < len(lines):
        line = lines[position]
        if not line:
            position += 1
            continue
        key, _, value = line.partition("=")
        if key.upper() not in ("LM", "LM3"):
            raise LandmarkError(
                f"{path} line {position + 1}: expected 'LM3=<count>' to start a specimen, "
                f"got {line!r}"
            )
        try:
            count = int(value)
        except ValueError:
            raise LandmarkError(
                f"{path} line {position + 1}: bad landmark count {value!r}"
            ) from None
        start = position + 1
        block = lines[start : start + count]
        points = []
        for offset, row in enumerate(block):
            fields = row.split()
            where = f"{path} line {start + offset + 1}"
            if len(fields) != 3:
                raise LandmarkError(
                    f"{where}: expected 3 coordinates, got {len(fields)} ({row!r}); only 3D "
                    "landmarks are supported, and the block may be truncated"
                )
            points.append([_number(field, where) for field in fields])
        if len(points) != count:
            raise LandmarkError(
                f"{path}: block at line {position + 1} declares {count} landmarks but the file "
                f"ends after {len(points)}; the file is truncated"
            )
        position = start + count
        identifier, scale = None, 1.0
        while position < len(lines) and not lines[position].upper().startswith("LM"):
            key, _, value = lines[position].partition("=")
            if key.upper() == "ID":
                identifier = value.strip()
            elif key.upper() == "SCALE":
                scale = _number(value, f"{path} line {position + 1}")
            position += 1
        if not identifier:
            raise LandmarkError(f"{path}: the block at line {start} has no 'ID=' line; add one")
        if identifier in sets:
            raise LandmarkError(f"{path}: specimen ID {identifier!r} appears twice")
        if scale != 1.0:
            logger.info("%s: scaling specimen %s by SCALE=%g", path, identifier, scale)
        sets[identifier] = LandmarkSet(
            points=np.array(points) * scale,
            labels=tuple(str(k + 1) for k in range(count)),
            coordinate_system=coordinate_system,
            name=identifier,
            source=str(path),
        )
    if not sets:
        raise LandmarkError(f"{path}: no 'LM3=' blocks found; the file is empty or not TPS")
    return sets


def write_morphologika(path: str | os.PathLike, sets: Mapping[str, LandmarkSet]) -> Path:
    """Write landmarks in the Morphologika format geomorph's ``read.morphologika`` reads.

    Raises
    ------
    LandmarkError
        Different landmark counts, or a specimen name with spaces (Morphologika splits on them).
    """
    path = Path(path)
    n_landmarks = _check_sets(path, sets)
    spaced = [name for name in sets if any(character.isspace() for character in name)]
    if spaced:
        raise LandmarkError(f"{path}: Morphologika names cannot contain spaces: {spaced}")
    lines = ["[individuals]", str(len(sets)), "[landmarks]", str(n_landmarks), "[dimensions]", "3"]
    lines += ["[names]", *sets]
    lines.append("[rawpoints]")
    for name, landmarks in sets.items():
        lines.append(f"'{name}")
        lines.extend(
            " ".join(repr(value) for value in point) for point in landmarks.points.tolist()
        )
    return write_text_atomic(path, "\n".join(lines) + "\n")


def read_morphologika(
    path: str | os.PathLike, coordinate_system: str = "LPS"
) -> dict[str, LandmarkSet]:
    """Read a 3D Morphologika file (``[individuals]``, ``[landmarks]``, ``[rawpoints]``, ...).

    Raises
    ------
    LandmarkError
        Missing sections, counts that disagree with the points, non-3D data, bad numbers.
    """
    path = Path(path)
    sections: dict[str, list[tuple[int, str]]] = {}
    current = None
    for line_number, raw in enumerate(_read(path, "Morphologika").splitlines(), start=1):
        line = raw.strip()
        if not line:
            continue
        if line.startswith("[") and line.endswith("]"):
            current = line[1:-1].strip().lower()
            sections[current] = []
        elif current is not None:
            sections[current].append((line_number, line))
    missing = [name for name in ("individuals", "landmarks", "rawpoints") if name not in sections]
    if missing:
        raise LandmarkError(f"{path}: missing section(s) {missing}; is this a Morphologika file?")

    def single_int(section: str) -> int:
        entries = sections.get(section, [])
        try:
            return int(entries[0][1])
        except (IndexError, ValueError):
            raise LandmarkError(f"{path}: section [{section}] must hold one integer") from None

    n_individuals, n_landmarks = single_int("individuals"), single_int("landmarks")
    if "dimensions" in sections and single_int("dimensions") != 3:
        raise LandmarkError(f"{path}: only 3D landmarks are supported ([dimensions] must be 3)")
    point_rows = [(n, line) for n, line in sections["rawpoints"] if not line.startswith("'")]
    expected = n_individuals * n_landmarks
    if len(point_rows) != expected:
        raise LandmarkError(
            f"{path}: [rawpoints] holds {len(point_rows)} rows, expected {n_individuals} "
            f"individuals x {n_landmarks} landmarks = {expected}; the file is truncated or "
            "a count is wrong"
        )
    coordinates = []
    for line_number, line in point_rows:
        fields = line.split()
        where = f"{path} line {line_number}"
        if len(fields) != 3:
            raise LandmarkError(f"{where}: expected 3 coordinates, got {len(fields)} ({line!r})")
        coordinates.append([_number(field, where) for field in fields])
    names = [line for _, line in sections.get("names", [])]
    if not names:
        names = [line[1:].strip() for _, line in sections["rawpoints"] if line.startswith("'")]
    if len(names) != n_individuals or len(set(names)) != n_individuals:
        raise LandmarkError(
            f"{path}: need {n_individuals} distinct specimen names, found {len(names)} "
            f"({len(set(names))} distinct) in [names]"
        )
    blocks = np.array(coordinates).reshape(n_individuals, n_landmarks, 3)
    return {
        name: LandmarkSet(
            points=block,
            labels=tuple(str(k + 1) for k in range(n_landmarks)),
            coordinate_system=coordinate_system,
            name=name,
            source=str(path),
        )
        for name, block in zip(names, blocks, strict=True)
    }
