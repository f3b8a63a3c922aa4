"""``morphvq shape-space`` on a folder of synthetic landmarks: CSV tables, JSON, pictures, CLI."""

from __future__ import annotations

import csv
import json

import numpy as np
import pytest

from morphvq.cli.main import main
from morphvq.evaluation.shape_space import centroid_size
from morphvq.geometry.synthetic import make_specimens
from morphvq.io.landmarks import LandmarkSet, write_mrk_json
from morphvq.workflow.shape_space import shape_space_folder

N_SPECIMENS = 10
MISPLACED = "synth_004"


@pytest.fixture(scope="module")
def landmark_dir(tmp_path_factory):
    """Landmarks of 10 posed synthetic specimens; one has a landmark placed far off."""
    folder = tmp_path_factory.mktemp("landmarks")
    for specimen in make_specimens(N_SPECIMENS, n_vertices=500, random_state=1):
        points = specimen.landmarks.points.copy()
        if specimen.name == MISPLACED:
            points[2] += 0.4 * centroid_size(points)
        landmarks = LandmarkSet(points, specimen.landmarks.labels, name=specimen.name)
        write_mrk_json(folder / f"{specimen.name}.mrk.json", landmarks)
    return folder


def _read(path):
    with open(path, newline="") as handle:
        return list(csv.DictReader(handle))


def test_folder_writes_r_readable_tables_and_flags_the_misplaced(landmark_dir, tmp_path):
    report = tmp_path / "report"
    summary = shape_space_folder(landmark_dir, report)
    names = [f"synth_{i:03d}" for i in range(N_SPECIMENS)]

    scores = _read(report / "pc_scores.csv")
    assert [row["specimen"] for row in scores] == names
    assert list(scores[0]) == ["specimen"] + [f"PC{i}" for i in range(1, N_SPECIMENS)]
    np.testing.assert_allclose(
        [[float(row[f"PC{i}"]) for i in range(1, N_SPECIMENS)] for row in scores],
        summary.pca.scores,
        rtol=1e-8,
        atol=1e-12,
    )
    sizes = _read(report / "centroid_size.csv")
    assert list(sizes[0]) == ["specimen", "centroid_size"]
    assert all(float(row["centroid_size"]) > 0 for row in sizes)
    distances = _read(report / "procrustes_distance.csv")
    assert list(distances[0]) == ["specimen", "distance", "flagged"]
    flagged = [row["specimen"] for row in distances if row["flagged"] == "TRUE"]
    assert flagged == [MISPLACED]
    assert {row["flagged"] for row in distances} == {"TRUE", "FALSE"}
    # Plain CSV as R's read.csv expects it: header first, no index column, no quoting.
    lines = (report / "procrustes_distance.csv").read_text().splitlines()
    assert lines[0] == "specimen,distance,flagged"
    assert lines[1].startswith("synth_000,") and '"' not in lines[1]

    info = json.loads((report / "shape_space.json").read_text())
    assert info["n_specimens"] == N_SPECIMENS and info["n_landmarks"] == 13
    assert sum(info["variance_explained"].values()) == pytest.approx(1.0)
    assert info["flagged"] == [MISPLACED]

    page = (report / "index.html").read_text()
    for picture in ("pc_scatter.png", "variance_explained.png", "pc1_shapes.png"):
        assert (report / picture).read_bytes()[:8] == b"\x89PNG\r\n\x1a\n"
        assert f'src="{picture}"' in page
    assert MISPLACED in page and 'class="flag"' in page


def test_cli_exit_codes(landmark_dir, tmp_path, capsys):
    report = tmp_path / "cli_report"
    assert main(["shape-space", str(landmark_dir), "--report", str(report), "-q"]) == 0
    out = capsys.readouterr().out
    assert f"flagged (far from the mean shape, check its landmarks): {MISPLACED}" in out
    assert (report / "pc_scores.csv").exists()
    # Missing folder and too few specimens are input errors: exit 2 with one line.
    assert main(["shape-space", str(tmp_path / "nope"), "--report", str(report)]) == 2
    assert "no such folder of landmark files" in capsys.readouterr().err
    few = tmp_path / "few"
    for path in sorted(landmark_dir.glob("*.mrk.json"))[:2]:
        few.mkdir(exist_ok=True)
        (few / path.name).write_bytes(path.read_bytes())
    assert main(["shape-space", str(few), "--report", str(report)]) == 2
    assert "at least 3 specimens, found 2" in capsys.readouterr().err


def test_different_landmarks_are_refused_by_name(landmark_dir, tmp_path):
    from morphvq.errors import LandmarkError
    from morphvq.workflow.evaluate import load_predictions
    from morphvq.workflow.shape_space import shape_space_sets

    sets = load_predictions(landmark_dir)
    odd = sets["synth_003"]
    sets["synth_003"] = LandmarkSet(odd.points[:-1], odd.labels[:-1], name="synth_003")
    with pytest.raises(LandmarkError, match="specimen synth_003: landmark labels"):
        shape_space_sets(sets, tmp_path / "r")
