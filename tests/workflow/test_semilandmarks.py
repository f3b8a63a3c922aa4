"""Semilandmarks: evenly spaced points on the reference, carried onto every target's surface."""

from __future__ import annotations

import json

import numpy as np
import pytest
from scipy.spatial import cKDTree

from morphvq.cli.main import main
from morphvq.geometry.synthetic import make_specimen, write_synthetic_dataset
from morphvq.io.landmarks import read_landmarks
from morphvq.matching.surface import MeshSurface
from morphvq.workflow.prepare import prepare_folder
from morphvq.workflow.semilandmarks import (
    carry_points,
    farthest_point_sampling,
    semilandmark_workdir,
)


@pytest.fixture(scope="module")
def specimen():
    return make_specimen(0, n_vertices=1200, random_state=3, pose=False)


def _mean_edge(vertices, faces):
    edges = vertices[faces] - vertices[np.roll(faces, 1, axis=1)]
    return float(np.linalg.norm(edges, axis=2).mean())


def test_farthest_point_sampling_spreads_points_evenly(specimen):
    vertices = specimen.vertices
    chosen = farthest_point_sampling(vertices, 60)
    assert len(set(chosen.tolist())) == 60
    np.testing.assert_array_equal(chosen, farthest_point_sampling(vertices, 60))
    # The greedy rule guarantees: no two points closer than the farthest any vertex lies from
    # its nearest point (separation >= covering radius).
    points = vertices[chosen]
    separation = np.sort(cKDTree(points).query(points, k=2)[0][:, 1])[0]
    covering = cKDTree(points).query(vertices)[0].max()
    assert separation >= covering - 1e-12
    with pytest.raises(ValueError, match="between 1 and 1"):
        farthest_point_sampling(vertices[:1], 2)


def test_carry_points_follows_a_rigid_motion_onto_the_surface(specimen):
    vertices, faces = specimen.vertices, specimen.faces
    angle = np.radians(40.0)
    rotation = np.array(
        [[np.cos(angle), -np.sin(angle), 0], [np.sin(angle), np.cos(angle), 0], [0, 0, 1.0]]
    )
    moved = vertices @ rotation.T + [5.0, -2.0, 1.0]
    chosen = farthest_point_sampling(vertices, 40)
    carried = carry_points(vertices, chosen, lambda rows: rows, moved, faces)
    np.testing.assert_allclose(carried, moved[chosen], atol=1e-9)


def test_carry_points_lands_on_the_surface_between_vertices(specimen):
    vertices, faces = specimen.vertices, specimen.faces
    stretched = vertices * [1.15, 0.9, 1.0]  # no similarity fits exactly
    chosen = farthest_point_sampling(vertices, 40)
    carried = carry_points(vertices, chosen, lambda rows: rows, stretched, faces)
    edge = _mean_edge(stretched, faces)
    assert np.linalg.norm(carried - stretched[chosen], axis=1).max() < 0.5 * edge
    _, _, distance = MeshSurface(stretched, faces).project(carried)
    assert distance.max() < 1e-9
    # Not only vertices: points land between them (barycentric placement).
    assert np.median(cKDTree(stretched).query(carried)[0]) > 1e-3 * edge


def test_carry_points_ignores_one_stray_match(specimen):
    vertices, faces = specimen.vertices, specimen.faces
    chosen = farthest_point_sampling(vertices, 20)
    far = int(np.argmax(np.linalg.norm(vertices - vertices[chosen[0]], axis=1)))

    def images(rows):
        out = rows.copy()
        out[1] = far  # the second neighbour of the first point matches the far side
        return out

    carried = carry_points(vertices, chosen, images, vertices, faces)
    np.testing.assert_allclose(carried, vertices[chosen], atol=1e-9)


@pytest.fixture(scope="module")
def work(tmp_path_factory):
    root = tmp_path_factory.mktemp("semi")
    data = write_synthetic_dataset(root / "data", 3, n_vertices=1200, random_state=3)
    prepare_folder(data.mesh_dir, root / "work", n_jobs=1)
    return root / "work", data


def test_semilandmarks_written_on_every_surface(work, tmp_path):
    from morphvq.workflow.workdir import WorkDir

    work_dir, data = work
    reference = data.names[0]
    summary = semilandmark_workdir(work_dir, reference, tmp_path / "semi", n_points=30)
    prepared = WorkDir(work_dir).load()
    assert summary.specimens[0] == reference and len(summary.specimens) == 3
    for name in data.names:
        landmarks = read_landmarks(tmp_path / "semi" / f"{name}.mrk.json")
        assert landmarks.labels == tuple(f"S{i}" for i in range(1, 31))
        assert landmarks.is_semilandmark.all()
        mesh = prepared.mesh(name)
        _, _, distance = MeshSurface(mesh.vertices, mesh.faces).project(landmarks.points)
        assert distance.max() < 1e-6
    ref_mesh = prepared.mesh(reference)
    ref_points = read_landmarks(tmp_path / "semi" / f"{reference}.mrk.json").points
    np.testing.assert_allclose(ref_points, ref_mesh.vertices[summary.reference_vertices])
    index = json.loads((tmp_path / "semi" / "semilandmarks.json").read_text())
    assert index["n_points"] == 30 and index["descriptors"] == "wks"
    assert index["seconds_per_specimen"] > 0


def test_fixed_landmarks_come_first_and_cli_runs(work, tmp_path):
    work_dir, data = work
    out = tmp_path / "merged"
    code = main(
        [
            "semilandmarks",
            str(work_dir),
            "--descriptors",
            "wks",
            "--reference",
            data.names[0],
            "--out",
            str(out),
            "--points",
            "12",
            "--fixed",
            str(data.landmark_dir),
            "-q",
        ]
    )
    assert code == 0
    merged = read_landmarks(out / f"{data.names[1]}.mrk.json")
    assert len(merged) == 13 + 12
    assert merged.is_semilandmark.tolist() == [False] * 13 + [True] * 12
    assert main(["semilandmarks", str(work_dir), "--descriptors", "wks", "--reference", "nope",
                 "--out", str(out)]) == 2  # fmt: skip
    assert main(["semilandmarks", str(work_dir), "--descriptors", "wks", "--reference",
                 data.names[0], "--out", str(out), "--points", "0"]) == 2  # fmt: skip
