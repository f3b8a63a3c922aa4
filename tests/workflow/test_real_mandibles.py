"""Real mouse mandibles (skipped without ../shared/data): the pipeline on real specimens."""

from __future__ import annotations

import shutil

import pytest

from morphvq.config import LandmarkConfig
from morphvq.workflow.evaluate import evaluate_folder
from morphvq.workflow.landmark import landmark_workdir
from morphvq.workflow.prepare import prepare_folder

SUBSET = ("152_1", "152_11", "152_12", "152_13", "152_14", "152_15", "152_19")


def _copy_subset(mandible_dir, tmp_path, ids):
    meshes, landmarks = tmp_path / "meshes", tmp_path / "landmarks"
    meshes.mkdir()
    landmarks.mkdir()
    for sid in ids:
        shutil.copy(mandible_dir / "test103" / "meshes" / f"{sid}_Model.ply", meshes)
        shutil.copy(mandible_dir / "test103" / "landmarks" / f"{sid}_Landmarks_GT.fcsv", landmarks)
    return meshes, landmarks


@pytest.mark.realdata
def test_seven_real_mandibles_leave_one_out(mandible_dir, tmp_path):
    """Each of 7 specimens from the other 6 (WKS baseline) beats the paper's 0.137 mm."""
    meshes, landmarks = _copy_subset(mandible_dir, tmp_path, SUBSET)
    work = tmp_path / "work"
    summary = prepare_folder(meshes, work, n_jobs=2)
    assert not summary.failed
    out = tmp_path / "out"
    landmark_workdir(work, landmarks, out, config=LandmarkConfig(n_jobs=2))
    report = evaluate_folder(out, landmarks, tmp_path / "report", mesh_dir=work / "meshes")
    result = report.results["morphvq"]
    assert result.n_specimens == len(SUBSET)
    # With 62 templates the same pipeline measures 0.111 mm (benchmarks/RESULTS.md); with 6
    # templates each, 0.117 mm was measured when this test was written (it is deterministic).
    assert result.mean_mm < 0.137, result.per_landmark_mm


@pytest.mark.realdata
@pytest.mark.slow
def test_all_63_dev_specimens_beat_malpaca(mandible_dir, tmp_path):
    """The benchmark claim itself (about 5 minutes): WKS baseline below MALPACA's 0.114 mm."""
    ids = sorted(
        p.name.split("_Landmarks")[0]
        for p in (mandible_dir / "test103" / "landmarks").glob("*.fcsv")
    )
    meshes, landmarks = _copy_subset(mandible_dir, tmp_path, ids)
    work = tmp_path / "work"
    prepare_folder(meshes, work, n_jobs=2)
    out = tmp_path / "out"
    landmark_workdir(work, landmarks, out)
    report = evaluate_folder(
        out, landmarks, tmp_path / "report", compare_dir=mandible_dir / "test103" / "malpaca"
    )
    assert report.results["morphvq"].mean_mm < report.results["MALPACA"].mean_mm
