"""Multi-specimen tables: long CSV, TPS and Morphologika."""

from __future__ import annotations

import numpy as np
import pytest

from morphvq.errors import LandmarkError
from morphvq.io import (
    LandmarkSet,
    read_fcsv,
    read_landmark_csv,
    read_landmark_csv_columns,
    read_morphologika,
    read_tps,
    write_landmark_csv,
    write_morphologika,
    write_tps,
)


@pytest.fixture
def sets(landmark_set) -> dict[str, LandmarkSet]:
    other = landmark_set.with_points(landmark_set.points * -2.0 + 1.0 / 7.0, name="spec_b")
    return {"spec_a": landmark_set, "spec_b": other}


def _same_points(first: dict, second: dict) -> None:
    assert list(first) == list(second)
    for name in first:
        np.testing.assert_array_equal(first[name].points, second[name].points)


def test_csv_round_trip_with_extra_columns(tmp_path, sets):
    uncertainty = np.array([[0.1, 0.25, 1.0 / 3.0], [0.0, 2.0, 3.5]])
    flagged = np.array([[False, True, False], [False, False, True]])
    path = write_landmark_csv(
        tmp_path / "table.csv", sets, {"uncertainty_mm": uncertainty, "flagged": flagged}
    )
    header = path.read_text().splitlines()[0]
    assert header == (
        "specimen,landmark,label,x,y,z,coordinate_system,description,uncertainty_mm,flagged"
    )
    again = read_landmark_csv(path)
    _same_points(sets, again)
    assert again["spec_a"].labels == sets["spec_a"].labels
    np.testing.assert_array_equal(again["spec_a"].is_semilandmark, [False, True, False])
    columns = read_landmark_csv_columns(path)
    np.testing.assert_array_equal(columns["uncertainty_mm"], uncertainty)
    assert columns["flagged"].dtype == bool
    np.testing.assert_array_equal(columns["flagged"], flagged)


def test_csv_extra_column_shape_is_checked(tmp_path, sets):
    with pytest.raises(
        LandmarkError, match=r"'uncertainty_mm' has shape \(3,\), expected \(2, 3\)"
    ):
        write_landmark_csv(tmp_path / "t.csv", sets, {"uncertainty_mm": np.zeros(3)})


def test_csv_errors(tmp_path, sets):
    path = write_landmark_csv(tmp_path / "t.csv", sets)
    lines = path.read_text().splitlines()
    path.write_text("\n".join(lines[:3] + [lines[3][:20]]) + "\n")
    with pytest.raises(LandmarkError, match="t.csv line 4: .* fields, header has 8"):
        read_landmark_csv(path)
    path.write_text("\n".join(lines[:2] + lines[3:]) + "\n")
    with pytest.raises(LandmarkError, match=r"landmark indices \[1, 3\], expected 1..2"):
        read_landmark_csv(path)
    path.write_text(lines[0] + "\n" + lines[1].replace("-17.75", "abc", 1) + "\n")
    with pytest.raises(LandmarkError, match="line 2, column x: 'abc.*' is not a number"):
        read_landmark_csv(path)


def test_tps_round_trip_and_format(tmp_path, sets):
    path = write_tps(tmp_path / "all.tps", sets)
    lines = path.read_text().splitlines()
    assert lines[0] == "LM3=3" and lines[4] == "ID=spec_a" and lines[5] == "LM3=3"
    _same_points(sets, read_tps(path))


def test_tps_scale_and_errors(tmp_path):
    path = tmp_path / "s.tps"
    path.write_text("LM3=2\n1 2 3\n4 5 6\nIMAGE=x.jpg\nID=a\nSCALE=0.5\n")
    np.testing.assert_array_equal(read_tps(path)["a"].points, [[0.5, 1, 1.5], [2, 2.5, 3]])
    path.write_text("LM3=3\n1 2 3\n4 5 6\n")
    with pytest.raises(LandmarkError, match="declares 3 landmarks .*truncated"):
        read_tps(path)
    path.write_text("LM=2\n1 2\n4 5\nID=a\n")
    with pytest.raises(LandmarkError, match="line 2: expected 3 coordinates, got 2"):
        read_tps(path)
    path.write_text("LM3=1\n1 2 3\n")
    with pytest.raises(LandmarkError, match="no 'ID=' line"):
        read_tps(path)


def test_morphologika_round_trip_and_format(tmp_path, sets):
    path = write_morphologika(tmp_path / "all.txt", sets)
    text = path.read_text()
    assert text.startswith("[individuals]\n2\n[landmarks]\n3\n[dimensions]\n3\n[names]\nspec_a\n")
    assert "[rawpoints]\n'spec_a\n" in text
    _same_points(sets, read_morphologika(path))


def test_morphologika_errors(tmp_path, sets):
    path = write_morphologika(tmp_path / "all.txt", sets)
    path.write_text("\n".join(path.read_text().splitlines()[:-1]) + "\n")
    with pytest.raises(LandmarkError, match="holds 5 rows, expected 2 individuals x 3"):
        read_morphologika(path)
    path.write_text("[individuals]\n1\n")
    with pytest.raises(LandmarkError, match=r"missing section\(s\) \['landmarks', 'rawpoints'\]"):
        read_morphologika(path)


@pytest.mark.parametrize("writer", [write_landmark_csv, write_tps, write_morphologika])
def test_writers_require_equal_counts(tmp_path, sets, writer):
    short = LandmarkSet(points=np.zeros((2, 3)), labels=("1", "2"), name="short")
    with pytest.raises(LandmarkError, match=r"first has 3, but \{'short': 2\} differ"):
        writer(tmp_path / "out.txt", {**sets, "short": short})
    assert not (tmp_path / "out.txt").exists()


@pytest.mark.parametrize("reader", [read_landmark_csv, read_tps, read_morphologika])
def test_readers_missing_file(tmp_path, reader):
    with pytest.raises(LandmarkError, match="file not found"):
        reader(tmp_path / "absent.txt")


@pytest.mark.realdata
def test_real_landmarks_through_every_table(mandible_dir, tmp_path):
    paths = sorted((mandible_dir / "test103" / "landmarks").glob("*.fcsv"))[:10]
    real = {read_fcsv(path).name: read_fcsv(path) for path in paths}
    _same_points(real, read_landmark_csv(write_landmark_csv(tmp_path / "t.csv", real)))
    _same_points(real, read_tps(write_tps(tmp_path / "t.tps", real)))
    _same_points(real, read_morphologika(write_morphologika(tmp_path / "t.txt", real)))
