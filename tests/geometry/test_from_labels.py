"""Label volume to surface: synthetic spheres in known frames, and the real specimen 152_1."""

from __future__ import annotations

import numpy as np
import pytest

from morphvq.errors import ConfigError, MeshError
from morphvq.geometry.from_labels import mesh_from_labels, taubin_smooth
from morphvq.geometry.mesh_check import check_mesh
from morphvq.io.volumes import LabelVolume, override_frame, read_label_volume


def _ball(shape=(40, 40, 40), centre=(19.5, 19.5, 19.5), radius=12.0, value=1) -> np.ndarray:
    grid = np.indices(shape, dtype=np.float64)
    distance = np.sqrt(sum((grid[axis] - centre[axis]) ** 2 for axis in range(3)))
    return np.where(distance <= radius, value, 0).astype(np.int16)


def _write_nifti(path, labels, affine_ras):
    import nibabel

    nibabel.save(nibabel.Nifti1Image(labels, affine_ras), str(path))


def test_sphere_in_voxel_frame_has_right_radius():
    vertices, faces = mesh_from_labels(_ball(), np.eye(4), target_vertices=2000)
    report = check_mesh(vertices, faces)
    assert report.is_clean and report.genus == 0 and report.volume > 0
    assert abs(len(vertices) - 2000) <= 100
    radii = np.linalg.norm(vertices - 19.5, axis=1)
    assert abs(radii.mean() - 12.0) < 0.3 and radii.std() < 0.3


def test_physical_frame_with_spacing_and_flip(tmp_path):
    # Voxels 0.5 x 0.25 x 0.25 mm; the j axis points to -P; the ball is 6 mm across in i.
    offsets = (np.indices((30, 60, 60)).T - [14.5, 29.5, 29.5]) * [0.5, 0.25, 0.25]
    labels = (np.sum(offsets**2, axis=-1).T <= 3.0**2).astype(np.int16)  # 3 mm radius
    affine_ras = np.diag([-0.5, 0.25, 0.25, 1.0])  # i runs to -R = +L in LPS
    affine_ras[:3, 3] = [10.0, 20.0, 30.0]
    path = tmp_path / "ball.nii.gz"
    _write_nifti(path, labels, affine_ras)
    volume = read_label_volume(path, direction=np.diag([1.0, -1.0, 1.0]))
    np.testing.assert_allclose(volume.spacing, [0.5, 0.25, 0.25])
    np.testing.assert_allclose(volume.direction, np.diag([1.0, -1.0, 1.0]))
    np.testing.assert_allclose(volume.origin, [-10.0, -20.0, 30.0])  # RAS (10, 20, 30) in LPS
    vertices, faces = mesh_from_labels(volume.labels, volume.affine_lps, target_vertices=1500)
    centre_lps = volume.affine_lps @ [14.5, 29.5, 29.5, 1.0]
    np.testing.assert_allclose(centre_lps[:3], [-10 + 7.25, -20 - 7.375, 30 + 7.375])
    radii = np.linalg.norm(vertices - centre_lps[:3], axis=1)
    assert abs(radii.mean() - 3.0) < 0.1
    report = check_mesh(vertices, faces)
    assert report.is_clean and report.volume > 0  # outward despite the mirrored frame
    assert report.volume == pytest.approx(4 / 3 * np.pi * 27, rel=0.05)


def test_label_choice_and_missing_label():
    labels = _ball(radius=6.0, centre=(10, 10, 10), value=3) + _ball(
        radius=9.0, centre=(28, 28, 28), value=5
    )
    vertices, _ = mesh_from_labels(labels, np.eye(4), label=3, target_vertices=None)
    assert np.linalg.norm(vertices.mean(axis=0) - 10.0) < 0.2
    vertices, _ = mesh_from_labels(labels, np.eye(4), target_vertices=None)
    assert np.linalg.norm(vertices.mean(axis=0) - 28.0) < 0.2  # largest piece of "any label"
    with pytest.raises(MeshError, match=r"no voxel has label 7; labels present: \[0, 3, 5\]"):
        mesh_from_labels(labels, np.eye(4), label=7, source="seg.nii.gz")


def test_taubin_keeps_volume_and_removes_steps():
    vertices, faces = mesh_from_labels(
        _ball(), np.eye(4), target_vertices=None, smoothing_iterations=0
    )
    smoothed = taubin_smooth(vertices, faces, iterations=10)
    before, after = (np.linalg.norm(points - 19.5, axis=1) for points in (vertices, smoothed))
    assert after.std() < before.std()
    assert check_mesh(smoothed, faces).volume == pytest.approx(
        check_mesh(vertices, faces).volume, rel=0.02
    )


def test_override_frame_and_errors(tmp_path):
    affine = override_frame(np.eye(4), spacing=(1, 2, 3), origin=(1, 1, 1), scale=(-2, 1, 1))
    np.testing.assert_allclose(affine @ [1, 1, 1, 1], [-4, 3, 4, 1])
    with pytest.raises(ConfigError, match="spacing must be one number or three"):
        override_frame(np.eye(4), spacing=(1, 2))
    with pytest.raises(ConfigError, match="singular"):
        override_frame(np.eye(4), direction=np.zeros((3, 3)) + 1)
    path = tmp_path / "ball.nii.gz"
    _write_nifti(path, _ball(shape=(8, 8, 8), radius=2), np.eye(4))
    with pytest.raises(ConfigError, match="drop scale"):
        read_label_volume(path, affine_lps=np.eye(4), scale=2.0)
    volume = read_label_volume(path, affine_lps=np.diag([2.0, 2.0, 2.0, 1.0]))
    np.testing.assert_allclose(volume.spacing, 2.0)
    with pytest.raises(MeshError, match="no such label volume"):
        read_label_volume(tmp_path / "missing.nii.gz")
    (tmp_path / "junk.nii.gz").write_bytes(b"not a volume")
    with pytest.raises(MeshError, match="junk.nii.gz: cannot read"):
        read_label_volume(tmp_path / "junk.nii.gz")
    fractional = tmp_path / "intensity.nii.gz"
    _write_nifti(fractional, np.full((4, 4, 4), 0.5, dtype=np.float32), np.eye(4))
    with pytest.raises(MeshError, match="not integer labels"):
        read_label_volume(fractional)
    with pytest.raises(MeshError, match="3D integer"):
        LabelVolume(np.zeros((4, 4), dtype=np.int8), np.eye(4))


def _closest_distances(points, vertices, faces, n_samples=300_000):
    """Distance from points to a surface, via a dense uniform sample of it (about 0.01 mm off)."""
    from scipy.spatial import cKDTree

    rng = np.random.default_rng(0)
    corners = vertices[faces]
    areas = 0.5 * np.linalg.norm(
        np.cross(corners[:, 1] - corners[:, 0], corners[:, 2] - corners[:, 0]), axis=1
    )
    chosen = rng.choice(len(faces), size=n_samples, p=areas / areas.sum())
    u, v = rng.random((2, n_samples))
    flip = u + v > 1
    u, v = np.where(flip, 1 - u, u), np.where(flip, 1 - v, v)
    tri = corners[chosen]
    samples = (
        tri[:, 0] + u[:, None] * (tri[:, 1] - tri[:, 0]) + v[:, None] * (tri[:, 2] - tri[:, 0])
    )
    distances, _ = cKDTree(np.vstack([samples, vertices])).query(points)
    return distances


@pytest.mark.realdata
def test_specimen_152_1_matches_the_shipped_mesh_and_landmarks(mandible_dir):
    import trimesh

    segmentation = mandible_dir / "segmentations" / "152_1_smooth.nii.gz"
    if not segmentation.is_file():
        pytest.skip(f"{segmentation} not found")
    volume = read_label_volume(segmentation, scale=0.036)
    vertices, faces = mesh_from_labels(
        volume.labels, volume.affine_lps, target_vertices=12000, source=str(segmentation)
    )
    # (timing lives in benchmarks, not in unit tests)
    report = check_mesh(vertices, faces)
    assert report.is_closed and report.is_manifold and report.volume > 0
    assert abs(len(vertices) - 12000) <= 600

    shipped = trimesh.load(mandible_dir / "test103" / "meshes" / "152_1_Model.ply", process=False)
    shipped_vertices = np.asarray(shipped.vertices, dtype=np.float64)
    shipped_faces = np.asarray(shipped.faces, dtype=np.int64)
    to_shipped = _closest_distances(vertices, shipped_vertices, shipped_faces)
    to_ours = _closest_distances(shipped_vertices, vertices, faces)
    symmetric_mean = 0.5 * (to_shipped.mean() + to_ours.mean())
    assert symmetric_mean < 0.06, symmetric_mean  # measured 0.035 mm (mean edge 0.19 mm)

    truth = np.loadtxt(
        mandible_dir / "test103" / "landmarks" / "152_1_Landmarks_GT.fcsv",
        delimiter=",",
        comments="#",
        usecols=(1, 2, 3),
    )
    raw = np.loadtxt(
        mandible_dir / "segmentations" / "152-1.fcsv",
        delimiter=",",
        comments="#",
        usecols=(1, 2, 3),
    )
    np.testing.assert_allclose(raw * [-0.036, -0.036, 0.036], truth, atol=1e-9)
    landmark_distances = _closest_distances(truth, vertices, faces)
    assert landmark_distances.mean() < 0.05 and landmark_distances.max() < 0.1  # 0.017 / 0.027
