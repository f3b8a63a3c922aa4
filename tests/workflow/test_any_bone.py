"""Any bone, any mesh: formats, broken meshes, units, tiny meshes and templates in a wrong unit."""

from __future__ import annotations

import dataclasses
import logging
import shutil
from pathlib import Path

import numpy as np
import pytest
import trimesh

from morphvq.config import LandmarkConfig
from morphvq.errors import LandmarkError
from morphvq.geometry.synthetic import make_specimens
from morphvq.io.landmarks import read_landmarks, write_fcsv
from morphvq.io.meshes import read_mesh, write_mesh
from morphvq.workflow.evaluate import load_predictions
from morphvq.workflow.landmark import landmark_workdir
from morphvq.workflow.prepare import prepare_folder
from morphvq.workflow.workdir import WorkDir

FAST_LANDMARKS = LandmarkConfig(zoomout_to=60, zoomout_samples=500, n_jobs=1)


@pytest.fixture(scope="module")
def specimens():
    return make_specimens(5, n_vertices=1200, random_state=11)


def _write(folder: Path, specimens, scale: float = 1.0) -> tuple[Path, Path]:
    meshes, landmarks = folder / "meshes", folder / "landmarks"
    meshes.mkdir(parents=True)
    landmarks.mkdir(parents=True)
    for s in specimens:
        write_mesh(meshes / f"{s.name}.ply", s.vertices * scale, s.faces)
        points = dataclasses.replace(s.landmarks, points=s.landmarks.points * scale)
        write_fcsv(landmarks / f"{s.name}.fcsv", points)
    return meshes, landmarks


def _prepared_mesh(work: Path, specimen: str):
    return WorkDir(work).load().mesh(specimen)


@pytest.mark.parametrize("extension", [".obj", ".stl", ".stl-ascii", ".off", ".vtk", ".vtu"])
def test_every_listed_format_prepares_like_ply(tmp_path, specimens, extension):
    specimen = specimens[0]
    for name, ext in (("ply", ".ply"), ("other", extension)):
        folder = tmp_path / name
        folder.mkdir()
        path = folder / f"{specimen.name}{ext.split('-')[0]}"
        if ext == ".stl-ascii":
            mesh = trimesh.Trimesh(specimen.vertices, specimen.faces, process=False)
            path.write_text(trimesh.exchange.stl.export_stl_ascii(mesh))
        else:
            write_mesh(path, specimen.vertices, specimen.faces)
        summary = prepare_folder(folder, tmp_path / f"work_{name}", n_jobs=1)
        assert not summary.failed, summary.failed
    reference = _prepared_mesh(tmp_path / "work_ply", specimen.name)
    other = _prepared_mesh(tmp_path / "work_other", specimen.name)
    assert other.faces.shape == reference.faces.shape
    assert len(other.vertices) == len(reference.vertices)
    # STL stores float32: the same surface up to that precision.
    np.testing.assert_allclose(
        other.vertices[other.faces], reference.vertices[reference.faces], atol=1e-4
    )


def test_stl_triangle_soup_becomes_one_surface(tmp_path, specimens):
    specimen = specimens[0]
    path = write_mesh(tmp_path / "bone.stl", specimen.vertices, specimen.faces)
    mesh = read_mesh(path)
    assert len(mesh.vertices) == len(specimen.vertices)  # not 3 per triangle


def test_broken_meshes_go_through_prepare(tmp_path, specimens):
    """NaN vertex, a fin on an edge (non-manifold) and a stray piece larger than the bone."""
    folder = tmp_path / "meshes"
    folder.mkdir()
    bone = specimens[0]
    # NaN vertex, as in the raw skulls: a binary PLY written by hand (the writers refuse NaN).
    vertices = np.vstack([bone.vertices, [[np.nan, np.nan, np.nan]]]).astype("<f4")
    nan_face = [[bone.faces[0, 0], bone.faces[0, 1], len(vertices) - 1]]
    faces = np.vstack([bone.faces, nan_face]).astype("<i4")
    header = (
        "ply\nformat binary_little_endian 1.0\n"
        f"element vertex {len(vertices)}\nproperty float x\nproperty float y\nproperty float z\n"
        f"element face {len(faces)}\nproperty list uchar int vertex_indices\nend_header\n"
    )
    rows = np.zeros(len(faces), dtype=[("n", "u1"), ("v", "<i4", 3)])
    rows["n"], rows["v"] = 3, faces
    (folder / "nan.ply").write_bytes(header.encode() + vertices.tobytes() + rows.tobytes())
    # Fin: a third face on one edge, and a face pinching one vertex.
    a, b = bone.faces[0, 0], bone.faces[0, 1]
    tip = bone.vertices.max(axis=0) + 3.0
    fin_vertices = np.vstack([bone.vertices, [tip, tip + [0.0, 0.3, 0.0]]])
    n = len(fin_vertices)
    fin_faces = np.vstack([bone.faces, [[b, a, n - 2], [a, n - 1, n - 2]]])
    write_mesh(folder / "fin.ply", fin_vertices, fin_faces)
    # A stray piece with three times the bone's area.
    stray = trimesh.creation.icosphere(subdivisions=3)
    area = trimesh.Trimesh(bone.vertices, bone.faces, process=False).area
    stray_vertices = (
        stray.vertices * np.sqrt(3 * area / stray.area) + bone.vertices.max(axis=0) + 30
    )
    write_mesh(
        folder / "stray.ply",
        np.vstack([bone.vertices, stray_vertices]),
        np.vstack([bone.faces, stray.faces + len(bone.vertices)]),
    )
    summary = prepare_folder(folder, tmp_path / "work", n_jobs=1)
    assert not summary.failed, summary.failed
    work = WorkDir(tmp_path / "work").load()
    steps = {sid: {r["step"] for r in work.records[sid].repairs} for sid in work.specimen_ids()}
    assert "nonfinite_vertices" in steps["nan"]
    assert "non_manifold_edges" in steps["fin"]
    assert "large_components" in steps["stray"]
    for sid in ("nan", "fin"):
        report = work.records[sid].report_after
        assert report["is_manifold"] and report["is_closed"] and report["n_components"] == 1
    kept = work.mesh("stray")
    assert len(kept.vertices) >= len(bone.vertices) + len(stray.vertices)  # the bone is kept
    report_csv = (tmp_path / "work" / "prepare_report.csv").read_text()
    assert "kept 2 large separate pieces" in report_csv and "area_change_percent" in report_csv


def test_too_small_mesh_fails_in_prepare_and_landmark_goes_on(tmp_path, specimens):
    meshes, landmarks = _write(tmp_path / "data", specimens)
    tiny = trimesh.creation.icosphere(subdivisions=1)  # 42 vertices
    write_mesh(meshes / "tiny.ply", tiny.vertices, tiny.faces)
    summary = prepare_folder(meshes, tmp_path / "work", n_jobs=1)
    assert set(summary.failed) == {"tiny"}
    message = summary.failed["tiny"]
    assert "tiny.ply" in message and "only 42 vertices" in message and "\n" not in message
    result = landmark_workdir(tmp_path / "work", landmarks, tmp_path / "out", config=FAST_LANDMARKS)
    assert set(result.targets) == {s.name for s in specimens}
    assert (tmp_path / "out" / "mrk" / f"{specimens[1].name}.mrk.json").exists()


def test_decimated_specimens_keep_their_full_resolution_for_landmarking(tmp_path, specimens):
    """prepare keeps the repaired mesh before decimation; landmark ends its local ICP on it;
    a folder prepared before that (record without it) is prepared again, operators reused."""
    meshes, landmarks = _write(tmp_path / "data", specimens)
    prepare_folder(meshes, tmp_path / "work", target_vertices=700, n_jobs=1)
    work = WorkDir(tmp_path / "work").load()
    name = specimens[0].name
    record = work.records[name]
    assert record.fine_mesh == f"meshes_full/{name}.ply"
    fine = work.fine_mesh(name)
    assert len(fine.vertices) == len(specimens[0].vertices)
    assert len(work.mesh(name).vertices) < 800
    key = record.cache_key
    older = dataclasses.replace(record, fine_mesh=None)  # as an older version wrote it
    work.put(older)
    (tmp_path / "work" / record.fine_mesh).unlink()
    summary = prepare_folder(meshes, tmp_path / "work", target_vertices=700, n_jobs=1)
    assert summary.prepared == (name,) and len(summary.reused) == len(specimens) - 1
    again = WorkDir(tmp_path / "work").load()
    assert again.records[name].cache_key == key and again.fine_mesh(name) is not None
    result = landmark_workdir(tmp_path / "work", landmarks, tmp_path / "out", config=FAST_LANDMARKS)
    off = dataclasses.replace(FAST_LANDMARKS, fine_icp_iterations=0)
    landmark_workdir(tmp_path / "work", landmarks, tmp_path / "off", config=off)
    fine_points, coarse_points = (
        load_predictions(tmp_path / "out"),
        load_predictions(tmp_path / "off"),
    )
    assert set(result.targets) == {s.name for s in specimens}
    moved = [np.abs(fine_points[s].points - coarse_points[s].points).max() for s in fine_points]
    assert max(moved) > 1e-3  # the full-resolution step changed the landmarks

    undecimated = WorkDir(tmp_path / "work_full")
    prepare_folder(meshes, undecimated.root, n_jobs=1)  # 1,200 < 12,000: nothing to keep
    assert undecimated.load().fine_mesh(name) is None
    assert not (undecimated.root / "meshes_full").exists()


@pytest.fixture(scope="module")
def by_unit(specimens, tmp_path_factory):
    """The same specimens in millimetres, metres and micrometres, prepared and landmarked."""
    out = {}
    for unit, scale in (("mm", 1.0), ("m", 1e-3), ("um", 1e3)):
        root = tmp_path_factory.mktemp(unit)
        meshes, landmarks = _write(root / "data", specimens, scale)
        prepare_folder(meshes, root / "work", n_jobs=1)
        landmark_workdir(root / "work", landmarks, root / "out", config=FAST_LANDMARKS)
        predicted = load_predictions(root / "out")
        out[unit] = (scale, {sid: lm.points / scale for sid, lm in predicted.items()})
    return out


@pytest.mark.parametrize("unit", ["m", "um"])
def test_landmarks_do_not_depend_on_the_unit(by_unit, specimens, unit):
    _, reference = by_unit["mm"]
    _, other = by_unit[unit]
    assert set(other) == set(reference)
    for sid in reference:
        # Same landmarks up to the scale (float32 operators: tiny differences only).
        np.testing.assert_allclose(other[sid], reference[sid], atol=1e-3)
    truth = {s.name: s.landmarks.points for s in specimens}
    error = {
        u: np.mean([np.linalg.norm(p[s] - truth[s], axis=1).mean() for s in truth])
        for u, (_, p) in by_unit.items()
    }
    assert error[unit] == pytest.approx(error["mm"], rel=1e-3)


def test_templates_in_the_wrong_unit_fail_before_any_work(tmp_path, specimens, caplog):
    meshes, landmarks = _write(tmp_path / "data", specimens)
    prepare_folder(meshes, tmp_path / "work", n_jobs=1)
    bad = landmarks / f"{specimens[2].name}.fcsv"
    lm = read_landmarks(bad)
    write_fcsv(bad, dataclasses.replace(lm, points=lm.points * 1000.0))
    with pytest.raises(LandmarkError) as caught:
        landmark_workdir(tmp_path / "work", landmarks, tmp_path / "out", config=FAST_LANDMARKS)
    message = str(caught.value)
    assert str(bad) in message and "another unit" in message and "\n" not in message
    assert not (tmp_path / "out").exists()  # nothing was written


def test_templates_in_the_other_frame_are_recognised(tmp_path, specimens):
    meshes, landmarks = _write(tmp_path / "data", specimens)
    prepare_folder(meshes, tmp_path / "work", n_jobs=1)
    bad = landmarks / f"{specimens[0].name}.fcsv"
    lm = read_landmarks(bad)
    # Coordinates really in RAS, but the file claims LPS.
    write_fcsv(bad, dataclasses.replace(lm, points=lm.points * [-1.0, -1.0, 1.0]))
    with pytest.raises(LandmarkError, match="really in RAS"):
        landmark_workdir(tmp_path / "work", landmarks, tmp_path / "out", config=FAST_LANDMARKS)


def test_template_landmark_on_a_removed_piece_is_an_error(tmp_path, specimens, caplog):
    meshes, landmarks = _write(tmp_path / "data", specimens)
    bone = specimens[3]
    crumb = trimesh.creation.icosphere(subdivisions=1)
    crumb_vertices = crumb.vertices * 0.3 + bone.vertices.max(axis=0) + 8.0
    write_mesh(
        meshes / f"{bone.name}.ply",
        np.vstack([bone.vertices, crumb_vertices]),
        np.vstack([bone.faces, crumb.faces + len(bone.vertices)]),
    )
    path = landmarks / f"{bone.name}.fcsv"
    lm = read_landmarks(path)
    points = lm.points.copy()
    points[0] = crumb_vertices[0]  # an expert clicked on the fragment
    write_fcsv(path, dataclasses.replace(lm, points=points))
    with caplog.at_level(logging.INFO):
        prepare_folder(meshes, tmp_path / "work", n_jobs=1)
    with pytest.raises(LandmarkError, match="part that prepare removed"):
        landmark_workdir(tmp_path / "work", landmarks, tmp_path / "out", config=FAST_LANDMARKS)


def test_a_few_real_skulls_prepare_and_landmark_untuned(skull_dir, tmp_path):
    """Raw skulls (duplicate faces, non-manifold edges, fragments, NaN) with the defaults."""
    names = ["A_J", "BALB_CBYJ", "C57L_J"]
    meshes, landmarks = tmp_path / "meshes", tmp_path / "landmarks"
    meshes.mkdir()
    landmarks.mkdir()
    for name in names:
        shutil.copy(skull_dir / "meshes" / f"{name}.ply", meshes)
        shutil.copy(skull_dir / "landmarks" / f"{name}.mrk.json", landmarks)
    summary = prepare_folder(meshes, tmp_path / "work", n_jobs=2)
    assert not summary.failed, summary.failed
    work = WorkDir(tmp_path / "work").load()
    for name in names:
        report = work.records[name].report_after
        assert report["is_manifold"] and report["n_non_manifold_edges"] == 0
        assert abs(report["n_vertices"] - 12000) < 1500
    landmark_workdir(tmp_path / "work", landmarks, tmp_path / "out", targets=["A_J"])
    predicted = load_predictions(tmp_path / "out")["A_J"].points
    truth = read_landmarks(landmarks / "A_J.mrk.json").points
    alpaca = float(np.sqrt(np.mean(np.sum((predicted - truth) ** 2, axis=1))))
    assert alpaca < SKULL_TWO_TEMPLATE_BOUND_MM, alpaca


# Measured (WKS, two templates) plus margin; see benchmarks/RESULTS.md for the 20-template figure.
SKULL_TWO_TEMPLATE_BOUND_MM = 1.0


def test_unreadable_mesh_does_not_stop_prepare_and_exit_code_says_so(
    tmp_path, specimens, monkeypatch, capsys
):
    import morphvq.workflow.prepare as prepare_module
    from morphvq.cli.main import main

    meshes, _ = _write(tmp_path / "data", specimens[:3])
    locked = meshes / f"{specimens[1].name}.ply"
    real = prepare_module._sha256

    def sha256(path):
        if path == locked:
            raise PermissionError(13, "Permission denied", str(path))
        return real(path)

    monkeypatch.setattr(prepare_module, "_sha256", sha256)
    code = main(["prepare", str(meshes), "--work", str(tmp_path / "work"), "--jobs", "1", "-q"])
    out = capsys.readouterr().out
    assert code == 1
    assert f"FAILED {specimens[1].name}" in out and "Permission denied" in out
    assert "fix its permissions" in out
    assert set(WorkDir(tmp_path / "work").load().specimen_ids()) == {
        specimens[0].name,
        specimens[2].name,
    }
