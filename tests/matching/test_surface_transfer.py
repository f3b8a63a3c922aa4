import numpy as np
import pytest

from morphvq.matching.surface import MeshSurface, closest_point_on_triangles
from morphvq.matching.transfer import (
    FineSurface,
    TemplateLandmarks,
    apply_rigid,
    transfer_landmarks,
    weighted_rigid_fit,
)

from ._shapes import ellipsoid, rotation


def test_closest_point_on_triangle_regions():
    a, b, c = np.zeros(3), np.array([1.0, 0, 0]), np.array([0, 1.0, 0])
    points = np.array([[0.2, 0.2, 1.0], [-1, -1, 0], [2, -0.1, 0], [0.5, -1, 3], [1, 1, 0]])
    weights = closest_point_on_triangles(points, a, b, c)
    expected = np.array([[0.6, 0.2, 0.2], [1, 0, 0], [0, 1, 0], [0.5, 0.5, 0], [0, 0.5, 0.5]])
    assert np.allclose(weights, expected)


def test_closest_point_matches_dense_sampling():
    rng = np.random.default_rng(1)
    triangle = rng.normal(size=(3, 3))
    points = rng.normal(size=(50, 3)) * 2
    weights = closest_point_on_triangles(points, *triangle)
    closest = weights @ triangle
    grid = rng.dirichlet(np.ones(3), size=20000) @ triangle
    brute = np.min(np.linalg.norm(points[:, None] - grid[None], axis=2), axis=1)
    found = np.linalg.norm(points - closest, axis=1)
    assert np.all(found <= brute + 1e-9)
    assert np.allclose(found, brute, atol=0.05)


def test_projection_onto_mesh():
    vertices, faces = ellipsoid(3)
    surface = MeshSurface(vertices, faces)
    rng = np.random.default_rng(0)
    on_surface = rng.dirichlet(np.ones(3), size=30)
    chosen = rng.integers(len(faces), size=30)
    points = np.einsum("mk,mkd->md", on_surface, vertices[faces[chosen]])
    projected, surface_points, distance = surface.project(points)
    assert np.allclose(projected, points, atol=1e-9)
    assert np.allclose(distance, 0, atol=1e-9)
    assert np.allclose(surface_points.positions(vertices, faces), points, atol=1e-9)
    lifted = points * 1.05  # outside, roughly along the normal
    _, _, distance = surface.project(lifted)
    assert np.all(distance > 0) and np.all(
        distance < np.linalg.norm(lifted - points, axis=1) + 1e-9
    )


def test_rigid_fit_recovers_motion():
    rng = np.random.default_rng(2)
    source = rng.normal(size=(4, 10, 3))
    true_rotation = rotation(5)
    target = source @ true_rotation.T + np.array([1.0, 2, 3])
    fitted_rotation, translation = weighted_rigid_fit(source, target)
    assert np.allclose(fitted_rotation, true_rotation)
    assert np.allclose(apply_rigid(fitted_rotation, translation, source[:, 0]), target[:, 0])


@pytest.mark.parametrize("strategy", ["barycentric", "local_rigid"])
def test_transfer_is_exact_under_rigid_motion(strategy):
    vertices, faces = ellipsoid(3)
    rng = np.random.default_rng(3)
    chosen = rng.integers(len(faces), size=6)
    landmarks = np.einsum("mk,mkd->md", rng.dirichlet(np.ones(3), size=6), vertices[faces[chosen]])
    motion, shift = rotation(7), np.array([10.0, -4.0, 2.0])
    moved = vertices @ motion.T + shift
    template = TemplateLandmarks.build(vertices, faces, landmarks, radius_mm=0.3, max_neighbors=16)
    mapped = moved[template.query_vertices]  # the true correspondence (identity p2p)
    result = transfer_landmarks(template, mapped, strategy, MeshSurface(moved, faces))
    assert np.allclose(result, landmarks @ motion.T + shift, atol=1e-8)
    snapped = transfer_landmarks(template, mapped, "vertex")
    assert np.allclose(snapped, moved[template.nearest_vertex])


def test_unknown_transfer_lists_choices():
    vertices, faces = ellipsoid(1)
    template = TemplateLandmarks.build(vertices, faces, vertices[:2])
    with pytest.raises(ValueError, match="'vertex', 'barycentric', 'local_rigid'"):
        transfer_landmarks(template, vertices[template.query_vertices], "nearest")


def _landmarks_on(vertices, faces, seed, count=6):
    rng = np.random.default_rng(seed)
    chosen = rng.integers(len(faces), size=count)
    return np.einsum("mk,mkd->md", rng.dirichlet(np.ones(3), size=count), vertices[faces[chosen]])


def test_local_icp_is_exact_under_rigid_motion():
    from scipy.spatial import cKDTree

    vertices, faces = ellipsoid(3)
    landmarks = _landmarks_on(vertices, faces, 3)
    motion, shift = rotation(7), np.array([10.0, -4.0, 2.0])
    moved = vertices @ motion.T + shift
    template = TemplateLandmarks.build(
        vertices, faces, landmarks, radius_mm=0.3, max_neighbors=16, patch_radius_mm=0.4
    )
    mapped = moved[template.query_vertices]
    result = transfer_landmarks(
        template, mapped, "local_icp", MeshSurface(moved, faces), target_tree=cKDTree(moved)
    )
    assert np.allclose(result, landmarks @ motion.T + shift, atol=1e-6)


def test_local_icp_corrects_a_sliding_map():
    """A map sliding every correspondence along the surface is pulled back by the geometry."""
    from scipy.spatial import cKDTree

    from morphvq.geometry.synthetic import make_specimen

    specimen = make_specimen(0, n_vertices=3000, pose=False)
    vertices, faces = specimen.vertices, specimen.faces
    landmarks = specimen.landmarks.points
    template = TemplateLandmarks.build(vertices, faces, landmarks, radius_mm=1.0, max_neighbors=32)
    tree = cKDTree(vertices)
    shifted = vertices[template.query_vertices] + np.array([0.2, 0.1, 0.0])
    slid = vertices[tree.query(shifted)[1]]  # images moved ~0.2 mm, kept on the surface
    surface = MeshSurface(vertices, faces)
    rigid = transfer_landmarks(template, slid, "local_rigid", surface)
    icp = transfer_landmarks(
        template, slid, "local_icp", surface, target_tree=tree, icp_anchor=0.05
    )
    error_rigid = np.linalg.norm(rigid - landmarks, axis=1)
    error_icp = np.linalg.norm(icp - landmarks, axis=1)
    # At a sharp tip (landmark 1, the incisor tip) the patch geometry pins the position; on
    # smooth regions ICP has nothing to hold on to, so overall it must merely not be worse.
    assert error_icp[0] < 0.5 * error_rigid[0]
    assert error_icp.mean() <= error_rigid.mean()


def test_local_icp_needs_a_target_tree():
    vertices, faces = ellipsoid(2)
    template = TemplateLandmarks.build(vertices, faces, vertices[:2])
    with pytest.raises(ValueError, match="target_tree"):
        transfer_landmarks(template, vertices[template.query_vertices], "local_icp")


def test_surface_offset_is_signed_along_outward_normal():
    vertices, faces = ellipsoid(4, radii=(1.0, 1.0, 1.0))
    directions = np.array([[1.0, 0, 0], [0, 1.0, 0], [0, 0, -1.0]])
    landmarks = directions * np.array([[1.05], [0.95], [1.0]])
    template = TemplateLandmarks.build(vertices, faces, landmarks, radius_mm=0.2)
    assert template.surface_offset_mm[0] == pytest.approx(0.05, abs=0.01)
    assert template.surface_offset_mm[1] == pytest.approx(-0.05, abs=0.01)
    assert template.surface_offset_mm[2] == pytest.approx(0.0, abs=0.01)


def test_fine_local_icp_finds_detail_the_prepared_mesh_lost():
    """The last ICP against the full-resolution surface pins what the prepared one cannot.

    Template and target are the same synthetic bone; the map slides every correspondence by
    ~0.2 mm. The local ICP on the prepared mesh (1,500 vertices) leaves every landmark off;
    ending with full-resolution patches (12,000 vertices) puts the sharp ones (tips, a
    notch) back and lowers the mean error.
    """
    from scipy.spatial import cKDTree

    from morphvq.geometry.synthetic import make_specimen

    fine = make_specimen(0, n_vertices=12000, pose=False)
    coarse = make_specimen(0, n_vertices=1500, pose=False)
    vertices, faces, landmarks = coarse.vertices, coarse.faces, fine.landmarks.points
    template = TemplateLandmarks.build(
        vertices,
        faces,
        landmarks,
        radius_mm=1.0,
        max_neighbors=32,
        patch_radius_mm=1.0,
        fine_vertices_mm=fine.vertices,
        fine_patch_radius_mm=0.5,
    )
    (wide, wide_weights), (patch, weights) = template.fine_patches
    for points, real, radius in ((wide, wide_weights > 0, 1.0), (patch, weights > 0, 0.5)):
        assert np.all(np.linalg.norm(points - landmarks[:, None], axis=2)[real] <= radius)
    assert wide_weights.sum() > weights.sum()
    tree = cKDTree(vertices)
    slid = vertices[tree.query(vertices[template.query_vertices] + np.array([0.2, 0.1, 0.0]))[1]]
    options = dict(target_tree=tree, icp_anchor=0.05)
    coarse_only = transfer_landmarks(template, slid, "local_icp", **options)
    surface = FineSurface.from_mesh(fine.vertices, fine.faces)
    refined = transfer_landmarks(template, slid, "local_icp", fine=surface, **options)
    error_coarse = np.linalg.norm(coarse_only - landmarks, axis=1)
    error_fine = np.linalg.norm(refined - landmarks, axis=1)
    assert np.sum(error_coarse < 0.005) == 0
    assert np.sum(error_fine < 0.005) >= 3, error_fine
    assert error_fine.mean() < 0.7 * error_coarse.mean(), (error_fine, error_coarse)
    off = transfer_landmarks(
        template,
        slid,
        "local_icp",
        fine=surface,
        fine_iterations=0,
        **options,
    )
    np.testing.assert_allclose(off, coarse_only)  # 0 iterations: the prepared resolution only


def test_fine_surface_normals_point_outward_on_a_sphere():
    import trimesh

    sphere = trimesh.creation.icosphere(subdivisions=3)
    surface = FineSurface.from_mesh(sphere.vertices, sphere.faces)
    radial = sphere.vertices / np.linalg.norm(sphere.vertices, axis=1, keepdims=True)
    assert np.min(np.einsum("ij,ij->i", surface.normals, radial)) > 0.99
