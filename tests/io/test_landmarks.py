"""Slicer landmark files: .fcsv and .mrk.json."""

from __future__ import annotations

import json
from pathlib import Path

import jsonschema
import numpy as np
import pytest

from morphvq.errors import LandmarkError
from morphvq.io import (
    MARKUPS_SCHEMA_URL,
    LandmarkSet,
    check_landmark_count,
    read_fcsv,
    read_landmarks,
    read_mrk_json,
    write_fcsv,
    write_landmarks,
    write_mrk_json,
)

SCHEMA_PATH = (
    Path(__file__).resolve().parents[2] / "src/morphvq/io/schemas/markups-schema-subset.json"
)
HEADER = (
    "# Markups fiducial file version = 4.11\n# CoordinateSystem = {frame}\n"
    "# columns = id,x,y,z,ow,ox,oy,oz,vis,sel,lock,label,desc,associatedNodeID\n"
)
ROW = "vtkMRMLMarkupsFiducialNode_{i},{x},2.5,-3,0,0,0,1,1,1,1,{i},,\n"


def _fcsv(tmp_path, rows, frame="LPS", name="spec_LM.fcsv"):
    path = tmp_path / name
    path.write_text(HEADER.format(frame=frame) + "".join(rows))
    return path


def _same(first: LandmarkSet, second: LandmarkSet) -> None:
    np.testing.assert_array_equal(first.points, second.points)
    assert first.labels == second.labels
    assert first.descriptions == second.descriptions
    assert first.coordinate_system == second.coordinate_system


@pytest.mark.parametrize("suffix", [".fcsv", ".mrk.json", ".json"])
def test_round_trip(tmp_path, landmark_set, suffix):
    path = write_landmarks(tmp_path / f"spec_a{suffix}", landmark_set)
    again = read_landmarks(path)
    _same(landmark_set, again)
    assert again.name == "spec_a" and again.source == str(path)
    assert not list(tmp_path.glob(".*"))


def test_fcsv_header_and_quoted_label(tmp_path, landmark_set):
    text = write_fcsv(tmp_path / "a.fcsv", landmark_set).read_text()
    lines = text.splitlines()
    assert lines[0] == "# Markups fiducial file version = 4.11"
    assert lines[1] == "# CoordinateSystem = LPS"
    assert lines[2] == "# columns = id,x,y,z,ow,ox,oy,oz,vis,sel,lock,label,desc,associatedNodeID"
    assert lines[4].endswith(',"tip, ""left""",Semi,')


@pytest.mark.parametrize(("code", "frame"), [("0", "RAS"), ("1", "LPS"), ("ras", "RAS")])
def test_legacy_frame_codes(tmp_path, code, frame):
    path = _fcsv(tmp_path, [ROW.format(i=1, x=1.5)], frame=code)
    assert read_fcsv(path).coordinate_system == frame


def test_missing_frame_header_is_ras_with_warning(tmp_path, caplog):
    path = tmp_path / "old.fcsv"
    path.write_text(ROW.format(i=1, x=1.5))
    assert read_fcsv(path).coordinate_system == "RAS"
    assert "assuming RAS" in caplog.text


def test_ras_lps_conversion(tmp_path):
    ras = read_fcsv(_fcsv(tmp_path, [ROW.format(i=1, x=1.5)], frame="RAS"))
    lps = ras.to_frame("LPS")
    np.testing.assert_array_equal(lps.points, [[-1.5, -2.5, -3.0]])
    again = read_fcsv(write_fcsv(tmp_path / "lps.fcsv", lps))
    assert again.coordinate_system == "LPS"
    np.testing.assert_array_equal(again.to_frame("RAS").points, ras.points)


def test_semilandmark_flag_round_trips_through_mrk_json(tmp_path, landmark_set):
    again = read_mrk_json(write_mrk_json(tmp_path / "s.mrk.json", landmark_set))
    np.testing.assert_array_equal(again.is_semilandmark, [False, True, False])


def test_written_mrk_json_matches_schema(tmp_path, landmark_set):
    schema = json.loads(SCHEMA_PATH.read_text())
    jsonschema.Draft7Validator.check_schema(schema)
    for frame in ("LPS", "RAS"):
        path = write_mrk_json(tmp_path / f"{frame}.mrk.json", landmark_set.to_frame(frame))
        document = json.loads(path.read_text())
        jsonschema.validate(document, schema)
        assert document["@schema"] == MARKUPS_SCHEMA_URL
        point = document["markups"][0]["controlPoints"][1]
        assert point["description"] == "Semi" and point["positionStatus"] == "defined"
    document["markups"][0]["coordinateSystem"] = "XYZ"
    with pytest.raises(jsonschema.ValidationError):
        jsonschema.validate(document, schema)


@pytest.mark.realdata
def test_all_real_fcsv_round_trip(mandible_dir, tmp_path):
    paths = sorted((mandible_dir / "test103" / "landmarks").glob("*_Landmarks_GT.fcsv"))
    assert len(paths) == 63
    for path in paths:
        landmarks = read_fcsv(path)
        assert len(landmarks) == 13 and landmarks.coordinate_system == "LPS"
        assert landmarks.labels == tuple(str(k) for k in range(1, 14))
        assert landmarks.name == path.name.removesuffix("_Landmarks_GT.fcsv")
        # Same header version and lock flags as the real files: byte-identical output.
        out = write_fcsv(tmp_path / path.name, landmarks, version="4.13", locked=True)
        assert out.read_bytes() == path.read_bytes()
        _same(landmarks, read_mrk_json(write_mrk_json(tmp_path / "x.mrk.json", landmarks)))


def test_truncated_fcsv_names_the_row(tmp_path):
    text = HEADER.format(frame="LPS") + ROW.format(i=1, x=1.5) + ROW.format(i=2, x=2)
    path = tmp_path / "cut.fcsv"
    path.write_text(text[:-12])
    with pytest.raises(LandmarkError, match=r"cut\.fcsv line 5: 8 fields .*declares 14.*truncated"):
        read_fcsv(path)


def test_wrong_column_count(tmp_path):
    path = _fcsv(tmp_path, [ROW.format(i=1, x=1.5).replace(",,\n", ",,,extra\n")])
    with pytest.raises(LandmarkError, match="line 4: 15 fields"):
        read_fcsv(path)


@pytest.mark.parametrize(
    ("value", "message"), [("abc", "'abc' is not a number"), ("nan", "never placed")]
)
def test_bad_coordinates(tmp_path, value, message):
    path = _fcsv(tmp_path, [ROW.format(i=1, x=1.5), ROW.format(i=2, x=value)])
    with pytest.raises(LandmarkError, match=rf"line 5: x coordinate .*{message}"):
        read_fcsv(path)


def test_no_points(tmp_path):
    with pytest.raises(LandmarkError, match="no landmark rows"):
        read_fcsv(_fcsv(tmp_path, []))


def test_unknown_coordinate_system(tmp_path):
    with pytest.raises(LandmarkError, match="line 2: unknown coordinate system 'IJK'"):
        read_fcsv(_fcsv(tmp_path, [ROW.format(i=1, x=1.5)], frame="IJK"))


def test_missing_file(tmp_path):
    with pytest.raises(LandmarkError, match="fcsv file not found"):
        read_fcsv(tmp_path / "none.fcsv")
    with pytest.raises(LandmarkError, match="markups JSON file not found"):
        read_landmarks(tmp_path / "none.mrk.json")


def test_unknown_extension(tmp_path, landmark_set):
    with pytest.raises(LandmarkError, match=r"unsupported landmark extension; use \.fcsv"):
        read_landmarks(tmp_path / "a.txt")
    with pytest.raises(LandmarkError, match="unsupported landmark extension"):
        write_landmarks(tmp_path / "a.pts", landmark_set)


def test_wrong_landmark_count(landmark_set):
    check_landmark_count(landmark_set, 3)
    with pytest.raises(LandmarkError, match="a.fcsv: 3 landmarks, expected 13"):
        check_landmark_count(landmark_set, 13, source="a.fcsv")


def _mrk(tmp_path, document, name="m.mrk.json"):
    path = tmp_path / name
    path.write_text(json.dumps(document))
    return path


def test_mrk_json_truncated(tmp_path, landmark_set):
    path = write_mrk_json(tmp_path / "t.mrk.json", landmark_set)
    path.write_text(path.read_text()[:200])
    with pytest.raises(LandmarkError, match=r"t\.mrk\.json: not valid JSON at line .*truncated"):
        read_mrk_json(path)


@pytest.mark.parametrize(
    ("change", "message"),
    [
        ({"coordinateSystem": "IJK"}, "unknown coordinate system 'IJK'"),
        ({"coordinateUnits": "um"}, "coordinateUnits is 'um'"),
        ({"controlPoints": []}, "holds no control points"),
        ({"type": "Curve"}, r"found 0 \(types: \['Curve'\]\)"),
    ],
)
def test_mrk_json_errors(tmp_path, landmark_set, change, message):
    document = json.loads(write_mrk_json(tmp_path / "a.mrk.json", landmark_set).read_text())
    document["markups"][0].update(change)
    with pytest.raises(LandmarkError, match=message):
        read_mrk_json(_mrk(tmp_path, document))


@pytest.mark.parametrize(
    ("point_change", "message"),
    [
        ({"position": [1.0, 2.0]}, "control point 2: 'position' must be a list of 3"),
        ({"position": [1.0, "x", 2.0]}, "control point 2: y coordinate 'x' is not a number"),
        ({"position": [1.0, 2.0, float("nan")]}, "control point 2: z coordinate is nan"),
        ({"positionStatus": "missing"}, "positionStatus is 'missing'"),
    ],
)
def test_mrk_json_point_errors(tmp_path, landmark_set, point_change, message):
    document = json.loads(write_mrk_json(tmp_path / "a.mrk.json", landmark_set).read_text())
    document["markups"][0]["controlPoints"][1].update(point_change)
    with pytest.raises(LandmarkError, match=message):
        read_mrk_json(_mrk(tmp_path, document))


def test_not_markups(tmp_path):
    with pytest.raises(LandmarkError, match="no 'markups' list"):
        read_mrk_json(_mrk(tmp_path, {"points": []}))
