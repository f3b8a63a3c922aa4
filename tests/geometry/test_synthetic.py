"""Synthetic specimens: reproducible, clean genus-0 meshes, exact landmarks, real variation."""

from __future__ import annotations

import logging
import time

import numpy as np
import pytest

from morphvq.geometry.synthetic import (
    LANDMARK_NAMES,
    make_specimen,
    make_specimens,
    write_synthetic_dataset,
)

logger = logging.getLogger(__name__)
N_VERTICES = 2000


@pytest.fixture(scope="module")
def specimens():
    start = time.perf_counter()
    result = make_specimens(10, n_vertices=N_VERTICES, random_state=0)
    elapsed = time.perf_counter() - start
    logger.info("10 synthetic specimens at %d vertices: %.2f s", N_VERTICES, elapsed)
    assert elapsed < 60.0
    return result


def _topology(faces: np.ndarray) -> dict:
    """Edge counts, Euler characteristic and component count, from numpy alone."""
    directed = np.concatenate([faces[:, [0, 1]], faces[:, [1, 2]], faces[:, [2, 0]]])
    undirected, counts = np.unique(np.sort(directed, axis=1), axis=0, return_counts=True)
    n_vertices = len(np.unique(faces))
    labels = np.arange(faces.max() + 1)  # union-find over edges for components
    for _ in range(64):
        low = np.minimum(labels[undirected[:, 0]], labels[undirected[:, 1]])
        np.minimum.at(labels, undirected[:, 0], low)
        np.minimum.at(labels, undirected[:, 1], low)
        labels = labels[labels]
    return {
        "edge_face_counts": counts,
        "unique_directed": len(np.unique(directed, axis=0)) == len(directed),
        "euler": n_vertices - len(undirected) + len(faces),
        "components": len(np.unique(labels[np.unique(faces)])),
    }


def _point_triangle_distance(points: np.ndarray, triangles: np.ndarray) -> np.ndarray:
    """Distance from each point to the nearest triangle (dense, fine for a few points)."""
    best = np.full(len(points), np.inf)
    a, b, c = triangles[:, 0], triangles[:, 1], triangles[:, 2]
    normal = np.cross(b - a, c - a)
    normal /= np.linalg.norm(normal, axis=1, keepdims=True)
    for i, point in enumerate(points):
        projected = point - ((point - a) * normal).sum(1)[:, None] * normal
        inside = np.ones(len(a), dtype=bool)
        for p, q in ((a, b), (b, c), (c, a)):
            inside &= (np.cross(q - p, projected - p) * normal).sum(1) >= 0.0
        candidates = [np.where(inside, np.linalg.norm(point - projected, axis=1), np.inf)]
        for p, q in ((a, b), (b, c), (c, a)):
            edge = q - p
            t = np.clip(((point - p) * edge).sum(1) / (edge * edge).sum(1), 0.0, 1.0)
            candidates.append(np.linalg.norm(point - (p + t[:, None] * edge), axis=1))
        best[i] = np.min(candidates)
    return best


def _procrustes_distance(first: np.ndarray, second: np.ndarray) -> float:
    """RMS landmark distance after optimal rotation and translation (no scaling)."""
    first, second = first - first.mean(0), second - second.mean(0)
    u, _, vt = np.linalg.svd(second.T @ first)
    correction = np.diag([1.0, 1.0, np.sign(np.linalg.det(u @ vt))])
    rotation = u @ correction @ vt
    return float(np.sqrt(((second @ rotation - first) ** 2).sum(1).mean()))


def test_same_seed_identical_and_prefix_consistent(specimens):
    again = make_specimens(3, n_vertices=N_VERTICES, random_state=0)
    for first, second in zip(again, specimens[:3], strict=False):
        np.testing.assert_array_equal(first.vertices, second.vertices)
        np.testing.assert_array_equal(first.faces, second.faces)
        np.testing.assert_array_equal(first.landmarks.points, second.landmarks.points)
    by_name = make_specimen("synth_004", n_vertices=N_VERTICES, random_state=0)
    np.testing.assert_array_equal(by_name.vertices, specimens[4].vertices)


def test_different_seed_differs(specimens):
    other = make_specimen(0, n_vertices=N_VERTICES, random_state=1)
    assert not np.allclose(other.landmarks.points, specimens[0].landmarks.points)
    unposed = [make_specimen(0, random_state=seed, pose=False) for seed in (0, 1)]
    assert _procrustes_distance(*(s.landmarks.points for s in unposed)) > 1e-3


def test_meshes_closed_manifold_genus_zero(specimens):
    for specimen in specimens:
        assert specimen.vertices.dtype == np.float64 and specimen.faces.dtype == np.int64
        topology = _topology(specimen.faces)
        assert np.all(topology["edge_face_counts"] == 2), specimen.name
        assert topology["unique_directed"], specimen.name  # consistently oriented
        assert topology["euler"] == 2, specimen.name
        assert topology["components"] == 1, specimen.name
        assert abs(len(specimen.vertices) - N_VERTICES) <= 0.1 * N_VERTICES
        # Outward orientation: the signed volume is positive.
        a, b, c = (specimen.vertices[specimen.faces[:, i]] for i in range(3))
        assert np.einsum("ij,ij->i", a, np.cross(b, c)).sum() > 0.0


def test_size_is_mandible_like(specimens):
    for specimen in specimens:
        extent = np.sort(np.ptp(specimen.unposed().vertices, axis=0))[::-1]
        assert 10.0 < extent[0] < 14.0
        assert extent[2] < extent[1] < extent[0]


def test_triangulations_differ(specimens):
    template = [make_specimen(i, variation=0.0, pose=False) for i in (0, 1)]
    # Same shape, different grid offsets: vertices are not the same points.
    first, second = (s.vertices for s in template)
    assert len(first) != len(second) or not np.allclose(first, second, atol=1e-3)
    np.testing.assert_allclose(
        template[0].landmarks.points, template[1].landmarks.points, atol=1e-12
    )


def test_landmarks_on_mesh_surface(specimens):
    worst = []
    for specimen in specimens:
        assert len(specimen.landmarks) == len(LANDMARK_NAMES) == 13
        assert specimen.landmarks.labels == tuple(str(i) for i in range(1, 14))
        assert not specimen.landmarks.is_semilandmark.any()
        size = np.ptp(specimen.vertices, axis=0).max()
        distance = _point_triangle_distance(
            specimen.landmarks.points, specimen.vertices[specimen.faces]
        )
        worst.append(distance.max() / size)
        assert distance.max() < 0.02 * size, (specimen.name, distance.max())
    logger.info("landmark-to-mesh distance: max %.4f of the shape size", max(worst))


def test_landmarks_follow_pose_exactly(specimens):
    unposed = make_specimen(2, n_vertices=N_VERTICES, random_state=0, pose=False)
    posed = specimens[2]
    rotation, translation = posed.pose[:3, :3], posed.pose[:3, 3]
    np.testing.assert_allclose(rotation @ rotation.T, np.eye(3), atol=1e-12)
    assert np.linalg.det(rotation) == pytest.approx(1.0)
    moved = unposed.landmarks.points @ rotation.T + translation
    np.testing.assert_allclose(moved, posed.landmarks.points, atol=1e-9)
    np.testing.assert_allclose(
        unposed.vertices @ rotation.T + translation, posed.vertices, atol=1e-9
    )
    np.testing.assert_allclose(
        posed.unposed().landmarks.points, unposed.landmarks.points, atol=1e-9
    )
    np.testing.assert_array_equal(unposed.pose, np.eye(4))


def test_shapes_vary_a_little(specimens):
    reference = specimens[0].landmarks.points
    size = np.ptp(reference, axis=0).max()
    distances = [_procrustes_distance(reference, s.landmarks.points) for s in specimens[1:]]
    assert min(distances) > 0.005 * size  # real variation, not rigid copies
    assert max(distances) < 0.1 * size  # but the same anatomy
    assert all(p > 0.1 for p in np.linalg.norm(np.diff(reference, axis=0), axis=1))


def test_shape_is_asymmetric():
    points = make_specimen(0, pose=False, variation=0.0).landmarks.points
    mirrored = make_specimen(0, pose=False, variation=0.0, mirror=True).landmarks.points
    np.testing.assert_allclose(mirrored, points * [1.0, 1.0, -1.0])
    # No rigid motion maps the specimen onto its mirror image with the same landmark order.
    size = np.ptp(points, axis=0).max()
    assert _procrustes_distance(points, mirrored) > 0.02 * size


def test_mirror_keeps_outward_faces():
    specimen = make_specimen(1, mirror=True)
    a, b, c = (specimen.vertices[specimen.faces[:, i]] for i in range(3))
    assert np.einsum("ij,ij->i", a, np.cross(b, c)).sum() > 0.0
    assert _topology(specimen.faces)["euler"] == 2


@pytest.mark.parametrize(
    ("arguments", "message"),
    [
        ({"index_or_name": "mouse_1"}, "not of the form"),
        ({"index_or_name": -1}, "must be >= 0"),
        ({"index_or_name": 0, "n_vertices": 10}, "at least 500"),
        ({"index_or_name": 0, "variation": 5.0}, "variation"),
    ],
)
def test_bad_arguments(arguments, message):
    with pytest.raises(ValueError, match=message):
        make_specimen(**arguments)


def test_write_dataset(tmp_path):
    from morphvq.io.landmarks import read_fcsv
    from morphvq.io.meshes import read_mesh

    dataset = write_synthetic_dataset(tmp_path, n_specimens=2, n_vertices=800, random_state=3)
    assert dataset.names == ("synth_000", "synth_001")
    specimen = make_specimen(1, n_vertices=800, random_state=3)
    mesh = read_mesh(dataset.mesh_dir / "synth_001_Model.ply")
    np.testing.assert_allclose(mesh.vertices, specimen.vertices)
    landmarks = read_fcsv(dataset.landmark_dir / "synth_001_Landmarks_GT.fcsv")
    np.testing.assert_allclose(landmarks.points, specimen.landmarks.points, atol=1e-6)
