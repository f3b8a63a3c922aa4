"""Mirror planes, left/right swap detection and the extrinsic pose + non-rigid refinement."""

from __future__ import annotations

import numpy as np
import pytest
import trimesh
from scipy.spatial import cKDTree
from scipy.spatial.transform import Rotation

from morphvq.evaluation.symmetry import bilateral_partners, swapped_landmarks
from morphvq.matching.extrinsic import (
    Similarity,
    nonrigid_icp,
    robust_similarity,
    similarity_icp,
)
from morphvq.matching.symmetry import choose_orientation, find_mirror, similarity_residual


def _symmetric_bone(seed: int = 0) -> np.ndarray:
    """An ellipsoid with two bumps, mirror-symmetric about the x = 0 plane, then posed."""
    sphere = trimesh.creation.icosphere(subdivisions=4)
    v = np.asarray(sphere.vertices) * [4.0, 9.0, 3.0]
    bump = np.exp(-np.sum((np.abs(v) - [3.0, 4.0, 0.0]) ** 2, axis=1) / 4.0)
    v = v * (1 + 0.3 * bump[:, None])
    rotation = Rotation.random(random_state=seed).as_matrix()
    return v @ rotation.T + [10.0, -4.0, 2.0]


def test_mirror_of_a_symmetric_shape_is_found():
    vertices = _symmetric_bone()
    mirror = find_mirror(vertices)
    assert mirror is not None and mirror.residual < 0.02
    # Reflecting twice comes back (up to sampling) and the map is not the identity.
    assert np.mean(mirror.vertex_map[mirror.vertex_map] == np.arange(len(vertices))) > 0.6
    assert np.mean(mirror.vertex_map == np.arange(len(vertices))) < 0.2


def test_asymmetric_shape_has_no_mirror():
    box = trimesh.creation.box(extents=(1.0, 2.0, 3.0))
    mesh = trimesh.Trimesh(*trimesh.remesh.subdivide_to_size(box.vertices, box.faces, 0.1))
    v = np.asarray(mesh.vertices)
    v = v + 0.8 * np.exp(-np.sum((v - [0.5, 1.0, 1.5]) ** 2, axis=1) / 0.3)[:, None]  # one corner
    v[:, 2] += 0.3 * v[:, 0] ** 2 * v[:, 1]
    assert find_mirror(v) is None


def test_similarity_residual_refuses_reflections():
    rng = np.random.default_rng(0)
    points = rng.normal(size=(20, 3))
    rotation = Rotation.random(random_state=1).as_matrix()
    posed = 2.0 * points @ rotation + [1.0, 2.0, 3.0]
    mirrored = posed * [-1.0, 1.0, 1.0]
    residual = similarity_residual(points, np.stack([posed, mirrored]))
    assert residual[0] < 1e-6 and residual[1] > 0.5
    assert choose_orientation(points, mirrored, posed)
    assert not choose_orientation(points, posed, mirrored)


def test_bilateral_partners_and_swaps():
    rng = np.random.default_rng(2)
    left = rng.normal(size=(5, 3)) + [3.0, 0.0, 0.0]
    right = left * [-1.0, 1.0, 1.0]
    midline = rng.normal(size=(3, 3)) * [0.0, 1.0, 1.0]
    base = np.vstack([left, right, midline])
    configs = [
        base @ Rotation.random(random_state=s).as_matrix() + rng.normal(scale=0.02, size=base.shape)
        for s in range(4)
    ]
    partner = bilateral_partners(configs)
    np.testing.assert_array_equal(partner, [5, 6, 7, 8, 9, 0, 1, 2, 3, 4, 10, 11, 12])
    truth = np.stack(configs)
    predicted = truth.copy()
    predicted[0, [0, 5]] = truth[0, [5, 0]]  # one pair swapped in specimen 0
    swapped = swapped_landmarks(predicted, truth, partner)
    assert swapped.sum() == 2 and swapped[0, 0] and swapped[0, 5]


def test_robust_similarity_ignores_wrong_correspondences():
    rng = np.random.default_rng(3)
    source = rng.normal(size=(400, 3))
    truth = Similarity(1.7, Rotation.random(random_state=4).as_matrix(), np.array([5.0, 0, 1]))
    target = truth.apply(source)
    wrong = rng.choice(400, 120, replace=False)
    target[wrong] = rng.normal(scale=3.0, size=(120, 3))  # 30% of the map is wrong
    found, residual = robust_similarity(source, target)
    assert found.scale == pytest.approx(1.7, rel=1e-6)
    np.testing.assert_allclose(found.rotation, truth.rotation, atol=1e-6)
    assert residual < 1e-6


def test_icp_and_nonrigid_icp_bring_the_template_onto_the_target():
    target = _symmetric_bone(seed=5)
    template = _symmetric_bone(seed=6)
    # A smooth bend the rigid part cannot explain.
    centred = template - template.mean(axis=0)
    template = template + 0.15 * np.sin(centred[:, [1]] / 3.0) * [1.0, 0.0, 0.0]
    tree = cKDTree(target)
    rng = np.random.default_rng(0)
    samples = template[rng.choice(len(template), 600, replace=False)]
    # A rough pose from a few true correspondences (the map's job), then ICP.
    start, _ = robust_similarity(template[:50], target[:50])
    pose = similarity_icp(samples, tree, target, start)
    rigid = np.mean(tree.query(pose.apply(samples))[0])
    warp = nonrigid_icp(
        samples,
        tree,
        target,
        pose,
        size=float(
            np.sqrt(trimesh.Trimesh(target, trimesh.creation.icosphere(subdivisions=4).faces).area)
        ),
    )
    deformed = np.mean(tree.query(warp.apply(samples))[0])
    assert deformed < rigid
    assert np.all(np.isfinite(warp.apply(template)))


def test_backward_pulls_make_the_template_cover_a_longer_target():
    """One-way closest points leave a template that already lies on the target as it is;
    with the target pulling back, the short template stretches over the longer target."""
    rng = np.random.default_rng(1)

    def tube(length: float, n: int) -> np.ndarray:
        angle = rng.uniform(0.0, 2.0 * np.pi, n)
        return np.column_stack([np.cos(angle), np.sin(angle), rng.uniform(0.0, length, n)])

    template, target = tube(10.0, 800), tube(14.0, 3000)
    tree = cKDTree(target)
    identity = Similarity(1.0, np.eye(3), np.zeros(3))
    size = float(np.sqrt(2.0 * np.pi * 14.0))
    one_way = nonrigid_icp(template, tree, target, identity, size=size)
    both = nonrigid_icp(
        template, tree, target, identity, size=size, target_samples=target[::3], back_weight=0.5
    )
    reach_one_way = one_way.apply(template)[:, 2].max()
    reach_both = both.apply(template)[:, 2].max()
    assert reach_one_way < 10.5
    assert reach_both > 11.2  # (trimmed pulls: the farthest tenth of the target waits)
    # Still on the tube's surface.
    assert np.mean(tree.query(both.apply(template))[0]) < 0.1
