"""Correctness of the spectral operators and of the content-addressed cache."""

from __future__ import annotations

import logging

import numpy as np
import pytest
import trimesh

from morphvq.config import ShapeSettings
from morphvq.geometry.cache import OperatorCache, operator_cache_key
from morphvq.geometry.descriptors import wks
from morphvq.geometry.gradients import tangent_frames, vertex_gradient_operators
from morphvq.geometry.laplacian import cotan_laplacian, face_areas, lumped_mass
from morphvq.geometry.precompute import compute_operators

SMALL = ShapeSettings(n_basis=20, n_wks=16, n_complex_basis=10)


@pytest.fixture(scope="module")
def ellipsoid():
    mesh = trimesh.creation.icosphere(subdivisions=3)
    vertices = np.asarray(mesh.vertices) * np.array([3.0, 1.5, 1.0]) + np.array([5.0, -2.0, 1.0])
    return vertices, np.asarray(mesh.faces, dtype=np.int64)


@pytest.fixture(scope="module")
def operators(ellipsoid):
    return compute_operators(*ellipsoid, settings=SMALL)


def test_laplacian_is_symmetric_psd_with_constant_null_space(ellipsoid):
    stiffness = cotan_laplacian(*ellipsoid)
    assert abs(stiffness - stiffness.T).max() < 1e-12
    np.testing.assert_allclose(stiffness @ np.ones(len(ellipsoid[0])), 0.0, atol=1e-10)
    random = np.random.default_rng(0).standard_normal(len(ellipsoid[0]))
    assert random @ (stiffness @ random) > 0


def test_mass_sums_to_surface_area(ellipsoid):
    vertices, faces = ellipsoid
    assert lumped_mass(vertices, faces).sum() == pytest.approx(face_areas(vertices, faces).sum())


def test_eigenvectors_are_mass_orthonormal_and_sorted(operators):
    gram = operators.evecs.T.astype(np.float64) @ (
        operators.mass[:, None].astype(np.float64) * operators.evecs
    )
    np.testing.assert_allclose(gram, np.eye(SMALL.n_basis), atol=1e-4)
    assert np.all(np.diff(operators.evals) >= 0)
    assert operators.evals[0] == pytest.approx(0.0, abs=1e-5)
    # First eigenvector is constant: 1 / sqrt(total area) = 1 in the unit-area frame.
    np.testing.assert_allclose(np.abs(operators.evecs[:, 0]), 1.0, rtol=1e-3)


def test_eigenpairs_satisfy_generalized_problem(operators):
    residual = operators.laplacian @ operators.evecs - operators.mass[:, None] * (
        operators.evecs * operators.evals
    )
    assert np.abs(residual).max() < 1e-3 * max(1.0, float(operators.evals.max()))


def test_unit_area_normalisation_maps_back_to_input_frame(ellipsoid, operators):
    vertices, faces = ellipsoid
    assert face_areas(operators.vertices_normalized.astype(np.float64), faces).sum() == (
        pytest.approx(1.0, rel=1e-5)
    )
    np.testing.assert_allclose(operators.to_mm(operators.vertices_normalized), vertices, atol=1e-5)


def test_complex_basis_is_mass_orthonormal(operators):
    psi = operators.complex_evecs.astype(np.complex128)
    gram = psi.conj().T @ (operators.mass[:, None] * psi)
    np.testing.assert_allclose(gram, np.eye(SMALL.n_complex_basis), atol=1e-4)
    assert operators.spectral_gradient.shape == (SMALL.n_complex_basis, len(psi))


def test_wks_matches_direct_formula(operators):
    evals = operators.evals.astype(np.float64)
    evecs = operators.evecs.astype(np.float64)
    result = wks(evals, evecs, n_energies=8, variance_factor=7.0)
    keep = evals > 1e-8
    log_l = np.log(evals[keep])
    sigma = 7.0 * (log_l[-1] - log_l[0]) / 8
    energies = np.linspace(log_l[0] + 2 * sigma, log_l[-1] - 2 * sigma, 8)
    expected = np.zeros((len(evecs), 8))
    for t, energy in enumerate(energies):
        weights = np.exp(-((energy - log_l) ** 2) / (2 * sigma**2))
        for k, weight in enumerate(weights):
            expected[:, t] += weight * evecs[:, keep][:, k] ** 2
        expected[:, t] /= weights.sum()
    np.testing.assert_allclose(result, expected, rtol=1e-8, atol=1e-12)


def test_gradient_of_linear_function_is_exact_on_a_plane():
    xs, ys = np.meshgrid(np.linspace(0, 1, 12), np.linspace(0, 1, 9))
    jitter = np.random.default_rng(1).uniform(-0.02, 0.02, size=(2, *xs.shape))
    planar = np.column_stack(
        [(xs + jitter[0]).ravel(), (ys + jitter[1]).ravel(), np.zeros(xs.size)]
    )
    from scipy.spatial import Delaunay

    faces = Delaunay(planar[:, :2]).simplices.astype(np.int64)
    frames = tangent_frames(planar, faces)
    grad_x, grad_y = vertex_gradient_operators(planar, faces, frames)
    direction = np.array([0.7, -1.3, 0.0])
    field = planar @ direction
    expected_x = frames[:, 0] @ direction
    expected_y = frames[:, 1] @ direction
    np.testing.assert_allclose(grad_x @ field, expected_x, atol=1e-6)
    np.testing.assert_allclose(grad_y @ field, expected_y, atol=1e-6)


def test_cache_hit_returns_identical_operators(tmp_path, ellipsoid, operators):
    cache = OperatorCache(tmp_path)
    first = cache.get_or_compute(*ellipsoid, settings=SMALL)
    second = cache.get_or_compute(*ellipsoid, settings=SMALL)
    np.testing.assert_array_equal(first.evecs, second.evecs)
    assert abs(first.grad_x - second.grad_x).max() == 0
    assert len(list(tmp_path.glob("*.npz"))) == 1


def test_cache_key_changes_with_mesh_and_settings(ellipsoid):
    vertices, faces = ellipsoid
    key = operator_cache_key(vertices, faces, SMALL)
    moved = vertices.copy()
    moved[0, 0] += 1e-9
    assert operator_cache_key(moved, faces, SMALL) != key
    assert (
        operator_cache_key(vertices, faces, ShapeSettings(n_basis=21, n_wks=16, n_complex_basis=10))
        != key
    )
    assert operator_cache_key(vertices, faces[:, [0, 2, 1]], SMALL) != key


def test_corrupt_cache_entry_is_recomputed_with_warning(tmp_path, ellipsoid, caplog):
    cache = OperatorCache(tmp_path)
    good = cache.get_or_compute(*ellipsoid, settings=SMALL)
    path = cache.path_for(operator_cache_key(*ellipsoid, SMALL))
    data = bytearray(path.read_bytes())
    data[len(data) // 2] ^= 0xFF  # flip bits in the middle of the payload
    path.write_bytes(bytes(data))
    with caplog.at_level(logging.WARNING):
        again = cache.get_or_compute(*ellipsoid, settings=SMALL)
    assert "recomputing" in caplog.text
    np.testing.assert_allclose(np.abs(again.evecs), np.abs(good.evecs), atol=1e-5)
    assert cache.load(operator_cache_key(*ellipsoid, SMALL)) is not None


def test_truncated_cache_entry_is_recomputed(tmp_path, ellipsoid):
    cache = OperatorCache(tmp_path)
    cache.get_or_compute(*ellipsoid, settings=SMALL)
    path = cache.path_for(operator_cache_key(*ellipsoid, SMALL))
    path.write_bytes(path.read_bytes()[:1000])
    assert cache.load(operator_cache_key(*ellipsoid, SMALL)) is None
