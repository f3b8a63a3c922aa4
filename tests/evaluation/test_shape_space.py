"""GPA, PCA and outlier flags against configurations whose similarity transforms are known."""

from __future__ import annotations

import numpy as np
import pytest

from morphvq.evaluation.shape_space import (
    centroid_size,
    flag_outliers,
    generalized_procrustes,
    pc_shape,
    procrustes_distances,
    shape_pca,
)


def _random_rotation(rng: np.random.Generator) -> np.ndarray:
    q, r = np.linalg.qr(rng.normal(size=(3, 3)))
    q = q * np.sign(np.diag(r))
    if np.linalg.det(q) < 0:
        q[:, 0] = -q[:, 0]
    return q


def _known_set(n=8, n_landmarks=12, noise=0.0, seed=0):
    """Copies of one configuration under random similarity transforms (row vectors: X @ Q)."""
    rng = np.random.default_rng(seed)
    base = rng.normal(size=(n_landmarks, 3)) * [3.0, 2.0, 1.0]
    rotations = np.stack([_random_rotation(rng) for _ in range(n)])
    scales = rng.uniform(0.5, 4.0, size=n)
    shifts = rng.normal(scale=20.0, size=(n, 3))
    # Shape noise is added before the transform, so it is the same relative to every size.
    noisy = base + rng.normal(scale=noise, size=(n, *base.shape))
    configs = np.stack(
        [s * x @ q + t for s, x, q, t in zip(scales, noisy, rotations, shifts, strict=True)]
    )
    return base, rotations, scales, configs


def test_gpa_recovers_rotation_scale_translation_of_exact_copies():
    base, rotations, scales, configs = _known_set()
    fit = generalized_procrustes(configs, [f"s{i}" for i in range(len(configs))])
    assert fit.converged
    # Sizes: centroid size of each copy is its scale times the base's.
    np.testing.assert_allclose(fit.centroid_sizes, scales * centroid_size(base), rtol=1e-10)
    np.testing.assert_allclose(fit.centroids, configs.mean(axis=1), atol=1e-10)
    # Each specimen's fitted rotation undoes its own: Q_i @ R_i is the same for every i.
    products = np.einsum("nij,njk->nik", rotations, fit.rotations)
    np.testing.assert_allclose(products, np.broadcast_to(products[0], products.shape), atol=1e-9)
    np.testing.assert_allclose(np.linalg.det(fit.rotations), 1.0, atol=1e-12)
    # The mean is the base shape up to a similarity, and every distance is 0.
    base_unit = (base - base.mean(axis=0)) / centroid_size(base)
    np.testing.assert_allclose(fit.mean, base_unit @ products[0], atol=1e-9)
    np.testing.assert_allclose(procrustes_distances(fit), 0.0, atol=1e-9)
    assert centroid_size(fit.mean) == pytest.approx(1.0)


def test_gpa_with_noise_mean_close_and_distances_small():
    base, rotations, _, configs = _known_set(n=15, noise=0.01, seed=2)
    fit = generalized_procrustes(configs)
    base_unit = (base - base.mean(axis=0)) / centroid_size(base)
    # Rotate the base onto the mean (a similarity), then compare.
    u, _, vt = np.linalg.svd(base_unit.T @ fit.mean)
    assert np.linalg.norm(base_unit @ (u @ vt) - fit.mean) < 0.01
    distances = procrustes_distances(fit)
    assert distances.max() < 0.02
    assert not flag_outliers(distances).any()


def test_gpa_never_mirrors():
    base, _, _, configs = _known_set(n=4, seed=5)
    mirrored = configs.copy()
    mirrored[0, :, 0] *= -1
    fit = generalized_procrustes(mirrored)
    np.testing.assert_allclose(np.linalg.det(fit.rotations), 1.0, atol=1e-12)
    # A mirror image cannot be rotated onto the others: it keeps a clear distance.
    distances = procrustes_distances(fit)
    assert distances[0] > 2 * distances[1:].max()


def test_planted_outlier_is_flagged():
    _, _, _, configs = _known_set(n=20, noise=0.02, seed=3)
    configs = configs.copy()
    size = centroid_size(configs[7])
    configs[7, 4] += [0.5 * size, 0.0, 0.0]  # one landmark placed far off
    fit = generalized_procrustes(configs)
    flagged = flag_outliers(procrustes_distances(fit))
    assert flagged.tolist() == [i == 7 for i in range(20)]


def test_flag_outliers_constant_distances_flags_nothing():
    assert not flag_outliers(np.zeros(6)).any()
    assert flag_outliers(np.array([0, 0, 0, 0, 0, 1.0])).tolist() == [False] * 5 + [True]


def test_pca_shapes_and_variance_explained():
    _, _, _, configs = _known_set(n=10, n_landmarks=9, noise=0.05, seed=4)
    fit = generalized_procrustes(configs)
    pca = shape_pca(fit)
    assert pca.scores.shape == (10, 9)
    assert pca.components.shape == (9, 27)
    assert pca.variance_ratio.sum() == pytest.approx(1.0)
    assert np.all(np.diff(pca.variance) <= 1e-15)
    np.testing.assert_allclose(pca.components @ pca.components.T, np.eye(9), atol=1e-10)
    # Scores reconstruct the tangent coordinates exactly with all components.
    tangent = fit.aligned.reshape(10, -1) - pca.mean.reshape(1, -1)
    np.testing.assert_allclose(pca.scores @ pca.components, tangent, atol=1e-10)
    np.testing.assert_allclose(pca.scores.mean(axis=0), 0.0, atol=1e-10)
    assert pc_shape(pca, 0, 2.0).shape == (9, 3)
    np.testing.assert_allclose(pc_shape(pca, 0, 0.0), pca.mean)
    np.testing.assert_allclose(pca.mean, fit.aligned.mean(axis=0))
    two = shape_pca(fit, n_components=2)
    assert two.scores.shape == (10, 2) and two.variance_ratio.sum() < 1.0


def test_nan_landmark_names_the_specimen():
    _, _, _, configs = _known_set(n=3)
    configs = configs.copy()
    configs[1, 2, 0] = np.nan
    with pytest.raises(ValueError, match=r"specimen b: landmark row\(s\) \[3\] are missing"):
        generalized_procrustes(configs, ["a", "b", "c"])


@pytest.mark.parametrize(
    ("shape", "message"),
    [((1, 5, 3), "at least 2 specimens"), ((3, 2, 3), "at least 3 landmarks"), ((3, 4), "must be")],
)
def test_bad_input_shapes(shape, message):
    with pytest.raises(ValueError, match=message):
        generalized_procrustes(np.ones(shape))


def test_coincident_points_refused():
    configs = np.random.default_rng(0).normal(size=(3, 4, 3))
    configs[2] = 1.0
    with pytest.raises(ValueError, match="specimen 2: all landmarks coincide"):
        generalized_procrustes(configs)
