"""Symmetric-aware dense correspondence, and the extrinsic step landmarking shares with it."""

from __future__ import annotations

import numpy as np
import pytest
from scipy.spatial.transform import Rotation

from morphvq.config import LandmarkConfig, ShapeSettings
from morphvq.geometry.mesh_check import specimen_size
from morphvq.geometry.precompute import compute_operators
from morphvq.geometry.synthetic import make_specimens
from morphvq.io.landmarks import LandmarkSet
from morphvq.matching.dense import DenseSettings, dense_correspondence
from morphvq.matching.estimator import LandmarkTransfer
from morphvq.matching.extrinsic import (
    coverage_samples,
    extrinsic_fit,
    nonrigid_icp,
    robust_similarity,
    similarity_icp,
)
from morphvq.matching.specimen import Specimen
from morphvq.matching.spectral import SpectralMatcher
from morphvq.matching.symmetry import SWITCH_RATIO

from ._shapes import symmetric_bone

SETTINGS = ShapeSettings(n_basis=60, n_complex_basis=4)
MATCHER = dict(n_basis=20, zoomout_to=50, zoomout_samples=600)
SHIFT = np.array([10.0, -4.0, 2.0])


def posed(rest: np.ndarray, seed: int) -> tuple[np.ndarray, np.ndarray]:
    """``rest`` in a random proper pose, and the rotation (``rest @ R.T + SHIFT``)."""
    rotation = Rotation.random(random_state=seed).as_matrix()
    return rest @ rotation.T + SHIFT, rotation


@pytest.fixture(scope="module")
def bones():
    """A reference bone and two targets: one other bone, as it is and mirrored.

    The mirrored target is the same surface (the bone is symmetric) with its vertex labels
    reflected; its intrinsic geometry is exactly the unmirrored one's, so an intrinsic map
    cannot tell them apart: whatever it does, it swaps left and right on one of the two.
    """
    matcher = SpectralMatcher(**MATCHER)
    rest, faces = symmetric_bone(1)
    vertices, _ = posed(rest, 2)
    reference = matcher.shape(compute_operators(vertices, faces, SETTINGS), None, 0)
    other, other_faces = symmetric_bone(3)
    targets = {}
    for name, target_rest in (("direct", other), ("mirrored", other * [-1.0, 1.0, 1.0])):
        target_vertices, rotation = posed(target_rest, 4)
        side = matcher.shape(compute_operators(target_vertices, other_faces, SETTINGS), None, 0)
        targets[name] = dict(
            vertices=target_vertices,
            rest_x=((target_vertices - SHIFT) @ rotation)[:, 0],  # left: x > 0
            side=side,
            fmap=matcher.fmaps([reference], side)[0],
        )
    return dict(
        matcher=matcher,
        rest=rest,
        vertices=vertices,
        faces=faces,
        side=reference,
        size=specimen_size(vertices, faces),
        targets=targets,
    )


def _dense(bones, name, settings=DenseSettings()):
    target = bones["targets"][name]
    return dense_correspondence(
        target["fmap"],
        bones["side"],
        bones["vertices"],
        target["side"],
        target["vertices"],
        bones["size"],
        mirror=settings.mirror(target["vertices"], 0),
        settings=settings,
    )


def _left_share(bones, name, images) -> float:
    """Share of the reference's left vertices (x > 1) whose image lies on the target's left."""
    left = np.flatnonzero(bones["rest"][:, 0] > 1.0)
    return float(np.mean(bones["targets"][name]["rest_x"][images(left)] > 0.0))


def test_intrinsic_map_swaps_sides_where_the_symmetric_aware_one_does_not(bones):
    matcher = bones["matcher"]
    intrinsic = {}
    for name, target in bones["targets"].items():
        intrinsic[name] = _left_share(
            bones,
            name,
            lambda rows, t=target: matcher.images(t["fmap"], bones["side"], t["side"], rows),
        )
        dense = _dense(bones, name)
        assert dense.symmetric and dense.refined and np.isfinite(dense.fit)
        # A left-side point lands on the left, through either direction of the map.
        assert _left_share(bones, name, dense.images) > 0.95
        p2p = dense.p2p_to_reference()
        assert p2p.shape == (len(target["vertices"]),) and p2p.dtype == np.int64
        target_left = target["rest_x"] > 1.0
        assert np.mean(bones["rest"][p2p[target_left], 0] > 0.0) > 0.95
    # The intrinsic map is the same for both targets, so it swaps sides on one of them ...
    assert min(intrinsic.values()) < 0.05 and max(intrinsic.values()) > 0.95
    swapped = min(intrinsic, key=intrinsic.get)
    # ... and that is the one the symmetric-aware map mirrors back.
    assert _dense(bones, swapped).mirrored
    assert not _dense(bones, max(intrinsic, key=intrinsic.get)).mirrored


def test_orientation_only_without_the_extrinsic_step(bones):
    settings = DenseSettings(extrinsic="off")
    for name, target in bones["targets"].items():
        dense = _dense(bones, name, settings)
        assert dense.symmetric and not dense.refined and np.isnan(dense.fit)
        assert _left_share(bones, name, dense.images) > 0.95
        intrinsic = bones["matcher"].images(
            target["fmap"], bones["side"], target["side"], np.arange(len(bones["rest"]))
        )
        everything = dense.images(np.arange(len(bones["rest"])))
        expected = dense.mirror[intrinsic] if dense.mirrored else intrinsic
        np.testing.assert_array_equal(everything, expected)


def test_symmetry_off_leaves_the_intrinsic_map(bones):
    settings = DenseSettings(symmetry="off")
    target = bones["targets"]["mirrored"]
    assert settings.mirror(target["vertices"], 0) is None
    dense = _dense(bones, "mirrored", settings)
    assert not (dense.symmetric or dense.mirrored or dense.refined)
    _, p2p = bones["matcher"].dense_map(bones["side"], target["side"])
    np.testing.assert_array_equal(dense.p2p_to_reference(), p2p)


def test_settings_come_from_the_landmark_config():
    config = LandmarkConfig(symmetry="off", extrinsic="on", extrinsic_widths=(0.3, 0.1))
    settings = DenseSettings.from_config(config)
    assert settings.params() == {
        "symmetry": "off",
        "extrinsic": "on",
        "samples": config.extrinsic_samples,
        "widths": [0.3, 0.1],
        "coverage": config.extrinsic_coverage,
        "steps": config.extrinsic_steps,
    }
    assert settings.refines(None) and not DenseSettings().refines(None)
    with pytest.raises(ValueError, match="extrinsic='yes' is not one of"):
        DenseSettings(extrinsic="yes")


def test_asymmetric_bone_keeps_the_intrinsic_map_exactly():
    """Mandible-like specimens have no mirror: the defaults give the spectral map, bit for bit."""
    items = make_specimens(2, n_vertices=1500, random_state=0)
    matcher = SpectralMatcher(**MATCHER)
    sides = [
        matcher.shape(compute_operators(s.vertices, s.faces, SETTINGS), None, 0) for s in items
    ]
    settings = DenseSettings()
    target = np.asarray(items[1].vertices, dtype=np.float64)
    mirror = settings.mirror(target, 0)
    assert mirror is None
    fmap, p2p = matcher.dense_map(sides[0], sides[1])
    dense = dense_correspondence(
        fmap,
        sides[0],
        items[0].vertices,
        sides[1],
        target,
        specimen_size(items[0].vertices, items[0].faces),
        mirror=mirror,
        settings=settings,
    )
    assert not (dense.symmetric or dense.mirrored or dense.refined)
    np.testing.assert_array_equal(dense.p2p_to_reference(), p2p)
    rows = np.arange(0, len(items[0].vertices), 7)
    np.testing.assert_array_equal(dense.images(rows), matcher.images(fmap, *sides, rows))


def _steps_one_by_one(fmap, source, source_vertices, target, target_vertices, tree, mirror, size):
    """The extrinsic step written out from its parts, as landmarking did before sharing it."""
    samples = source.samples.samples
    images = SpectralMatcher.images(fmap, source, target, samples)
    points = source_vertices[samples]
    pose, residual = robust_similarity(points, target_vertices[images])
    mirrored = False
    flipped, flipped_residual = robust_similarity(points, target_vertices[mirror[images]])
    if flipped_residual < SWITCH_RATIO * residual:
        pose, mirrored = flipped, True
    pose = similarity_icp(points, tree, target_vertices, pose)
    warp = nonrigid_icp(
        points[:1000],
        tree,
        target_vertices,
        pose,
        size=size,
        steps_per_width=6,
        target_samples=coverage_samples(target_vertices),
        back_weight=0.5,
    )
    fit = float(np.mean(tree.query(warp.apply(points))[0])) / size
    return warp, mirrored, fit


def test_landmarking_uses_the_shared_extrinsic_step_exactly(bones):
    """``LandmarkTransfer._extrinsic_images`` is ``extrinsic_fit``, equal to its parts."""
    names = ("direct", "mirrored")
    records = []
    for name in (None, *names):
        if name is None:
            vertices, faces = bones["vertices"], bones["faces"]
        else:
            vertices, faces = bones["targets"][name]["vertices"], bones["faces"]
        points = vertices[[0, 300, 900, 1500, 2400]]
        records.append(
            Specimen(
                name or "reference",
                compute_operators(vertices, faces, SETTINGS),
                vertices,
                faces,
                landmarks=LandmarkSet(points, tuple("abcde"), name=name or "reference"),
            )
        )
    estimator = LandmarkTransfer(**MATCHER, extrinsic="on").fit(records)
    seen = set()
    # Reference -> either target, direct target -> mirrored target.
    for index, target_index in ((0, 1), (0, 2), (1, 2)):
        target = estimator._as_target(target_index)
        assert target.mirror is not None
        side = estimator.sides_[index]
        fmap = estimator.matcher_.fmaps([side.spectral], target.spectral)[0]
        image, mirrored, fit = estimator._extrinsic_images(index, target, fmap)
        tree = target.surface.tree
        warp, mirrored_2, fit_2 = _steps_one_by_one(
            fmap,
            side.spectral,
            side.vertices_mm,
            target.spectral,
            target.vertices_mm,
            tree,
            target.mirror,
            estimator.size_,
        )
        template = estimator.templates_[index]
        _, expected = tree.query(warp.apply(side.vertices_mm[template.query_vertices]))
        np.testing.assert_array_equal(image, expected)
        assert (mirrored, fit) == (mirrored_2, fit_2)
        shared = extrinsic_fit(
            fmap,
            side.spectral,
            side.vertices_mm,
            target.spectral,
            target.vertices_mm,
            tree,
            estimator.size_,
            mirror=target.mirror,
        )
        np.testing.assert_array_equal(shared.images(template.query_vertices), image)
        seen.add(mirrored)
    # The two targets share their intrinsic geometry, so the reference's map to one of them
    # swaps sides: both branches of the orientation were compared.
    assert seen == {True, False}
