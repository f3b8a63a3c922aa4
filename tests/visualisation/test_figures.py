"""Figures render headless to non-blank PNGs of the requested pixel size."""

from __future__ import annotations

import numpy as np
import pytest
import trimesh

from morphvq.evaluation import evaluate_sets
from morphvq.io.landmarks import LandmarkSet
from morphvq.visualisation import (
    correspondence_figure,
    landmark_boxplot_figure,
    landmark_overlay_figure,
    render_mesh,
    uncertainty_figure,
    view_rotation,
)
from morphvq.visualisation.render import _cluster_decimate


@pytest.fixture(scope="module")
def capsule():
    mesh = trimesh.creation.capsule(height=3.0, radius=0.6, count=[24, 24])
    vertices = np.asarray(mesh.vertices) * np.array([1.0, 0.6, 1.0])  # three distinct spreads
    return vertices, np.asarray(mesh.faces)


def _read_png(path):
    from matplotlib.image import imread

    assert path.is_file() and path.stat().st_size > 0
    return imread(path)


def _assert_picture(path, size_px):
    image = _read_png(path)
    assert image.shape[:2] == (size_px[1], size_px[0])
    assert float(image[..., :3].var()) > 1e-4  # not blank


def _landmarks(vertices, n=5, seed=0):
    rng = np.random.default_rng(seed)
    return vertices[rng.choice(len(vertices), n, replace=False)]


def test_view_rotation_is_proper_and_broadside(capsule):
    vertices, _ = capsule
    rotation = view_rotation(vertices)
    np.testing.assert_allclose(rotation @ rotation.T, np.eye(3), atol=1e-12)
    assert np.linalg.det(rotation) == pytest.approx(1.0)
    spread = ((vertices - vertices.mean(0)) @ rotation.T).std(axis=0)
    assert spread[0] > spread[1] > spread[2]  # longest axis horizontal, thinnest along sight
    back = view_rotation(vertices, "back")
    np.testing.assert_allclose(back[2], -rotation[2])
    with pytest.raises(ValueError, match="front"):
        view_rotation(vertices, "top")


def test_visibility_front_and_back(capsule):
    vertices, faces = capsule
    from morphvq.visualisation._figure import _new_figure

    ax = _new_figure((3, 3), 50).add_subplot(1, 1, 1)
    view = render_mesh(ax, vertices, faces)
    depth = view.project(vertices)[:, 2]
    near, far = vertices[np.argmax(depth)], vertices[np.argmin(depth)]
    assert view.visible(np.array([near, far])).tolist() == [True, False]


def test_decimation_bounds_face_count(capsule):
    vertices, faces = capsule
    colors = np.ones((len(vertices), 3))
    new_vertices, new_faces, new_colors = _cluster_decimate(vertices, faces, colors, 300)
    assert 0 < len(new_faces) <= 300
    assert new_faces.max() < len(new_vertices) and len(new_colors) == len(new_vertices)


def test_correspondence_figure(tmp_path, capsule):
    vertices, faces = capsule
    path = correspondence_figure(
        tmp_path / "corr.png",
        vertices,
        faces,
        vertices,
        faces,
        np.arange(len(vertices)),
        figsize=(6, 4),
        dpi=50,
    )
    _assert_picture(path, (300, 200))


def test_correspondence_figure_rejects_bad_map(tmp_path, capsule):
    vertices, faces = capsule
    with pytest.raises(ValueError, match="one source vertex per target"):
        correspondence_figure(tmp_path / "c.png", vertices, faces, vertices, faces, np.arange(3))
    with pytest.raises(ValueError, match="outside the source"):
        correspondence_figure(
            tmp_path / "c.png", vertices, faces, vertices, faces, np.full(len(vertices), 10**6)
        )


def test_overlay_figure(tmp_path, capsule):
    vertices, faces = capsule
    truth = _landmarks(vertices)
    path = landmark_overlay_figure(
        tmp_path / "overlay.png",
        vertices,
        faces,
        truth,
        truth + 0.05,
        truth - 0.05,
        labels=list("12345"),
        figsize=(8, 6),
        dpi=50,
    )
    _assert_picture(path, (400, 300))
    with pytest.raises(ValueError, match=r"ours must be \(5, 3\)"):
        landmark_overlay_figure(tmp_path / "x.png", vertices, faces, truth, truth[:2])


def test_uncertainty_figure(tmp_path, capsule):
    vertices, faces = capsule
    points = _landmarks(vertices)
    spread = np.array([0.1, 0.2, 0.05, 0.4, 0.1])
    path = uncertainty_figure(
        tmp_path / "unc.png",
        vertices,
        faces,
        points,
        spread,
        flagged=spread > 0.3,
        figsize=(6, 3),
        dpi=50,
    )
    _assert_picture(path, (300, 150))


def test_boxplot_figure(tmp_path):
    rng = np.random.default_rng(1)
    labels = ("1", "2", "3")
    truth = {f"s{k}": LandmarkSet(points=rng.normal(size=(3, 3)), labels=labels) for k in range(6)}

    def noisy(scale):
        return {k: v.with_points(v.points + rng.normal(scale=scale, size=(3, 3)))
                for k, v in truth.items()}  # fmt: skip

    results = {
        "ours": evaluate_sets(noisy(0.1), truth, method="ours"),
        "MALPACA": evaluate_sets(noisy(0.2), truth, method="MALPACA"),
    }
    path = landmark_boxplot_figure(tmp_path / "box.png", results, figsize=(6, 3), dpi=50)
    _assert_picture(path, (300, 150))
    with pytest.raises(ValueError, match="1 to 3 methods"):
        landmark_boxplot_figure(tmp_path / "b.png", {**results, "c": results["ours"],
                                                     "d": results["ours"]})  # fmt: skip


def test_figures_require_png_suffix(tmp_path, capsule):
    vertices, faces = capsule
    with pytest.raises(ValueError, match=".png"):
        correspondence_figure(
            tmp_path / "c.jpg",
            vertices,
            faces,
            vertices,
            faces,
            np.arange(len(vertices)),
            figsize=(2, 2),
            dpi=20,
        )
