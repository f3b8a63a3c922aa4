import numpy as np
import pytest

from morphvq.matching.fmap_solvers import (
    descriptor_coefficients,
    resolvent_mask,
    solve_regularized_fmap,
    solve_regularized_fmaps,
)
from morphvq.matching.pointmaps import fmap_to_p2p
from morphvq.matching.quality import orthogonality_error

from ._shapes import pair


@pytest.fixture(scope="module")
def shapes():
    return pair()


def test_resolvent_mask_is_zero_on_equal_eigenvalues():
    evals = np.array([0.0, 1.0, 2.0, 5.0])
    mask = resolvent_mask(evals, evals)
    assert mask.shape == (4, 4)
    assert np.allclose(np.diag(mask), 0.0)
    assert np.all(mask[~np.eye(4, dtype=bool)] > 0)


def test_identity_on_shape_versus_itself(shapes):
    ops = shapes["ops_1"]
    coefs = descriptor_coefficients(ops.evecs, ops.mass, shapes["features_1"], 20)
    fmap = solve_regularized_fmap(coefs, coefs, ops.evals[:20], ops.evals[:20])
    assert fmap.shape == (20, 20)
    assert np.allclose(fmap, np.eye(20), atol=1e-6)


def test_near_permutation_on_remeshed_moved_copy(shapes):
    ops_1, ops_2 = shapes["ops_1"], shapes["ops_2"]
    k = 20
    coefs_1 = descriptor_coefficients(ops_1.evecs, ops_1.mass, shapes["features_1"], k)
    coefs_2 = descriptor_coefficients(ops_2.evecs, ops_2.mass, shapes["features_2"], k)
    fmap_12 = solve_regularized_fmap(coefs_1, coefs_2, ops_1.evals[:k], ops_2.evals[:k])
    # near an orthogonal (signed-permutation-like) matrix, dominant entries on the low rows
    assert orthogonality_error(fmap_12) < 0.3
    assert np.all(np.abs(fmap_12[:4]).max(axis=1) > 0.9)
    p2p_21 = fmap_to_p2p(fmap_12, ops_1.evecs, ops_2.evecs)
    error = np.linalg.norm(shapes["vertices_1"][p2p_21] - shapes["vertices_2_rest"], axis=1)
    assert np.median(error) < 0.1  # ellipsoid is 2 x 1.4 x 0.9


def test_batched_solver_matches_single(shapes):
    ops_1, ops_2 = shapes["ops_1"], shapes["ops_2"]
    coefs_1 = descriptor_coefficients(ops_1.evecs, ops_1.mass, shapes["features_1"], 10)
    coefs_2 = descriptor_coefficients(ops_2.evecs, ops_2.mass, shapes["features_2"], 12)
    batch = solve_regularized_fmaps(
        np.stack([coefs_1, 2 * coefs_1]),
        coefs_2,
        np.stack([ops_1.evals[:10]] * 2),
        ops_2.evals[:12],
    )
    assert batch.shape == (2, 12, 10)
    single = solve_regularized_fmap(coefs_1, coefs_2, ops_1.evals[:10], ops_2.evals[:12])
    assert np.allclose(batch[0], single)


def test_descriptor_coefficients_validates():
    with pytest.raises(ValueError, match="same vertices"):
        descriptor_coefficients(np.ones((5, 3)), np.ones(4), np.ones((5, 2)), 2)
    with pytest.raises(ValueError, match="n_basis"):
        descriptor_coefficients(np.ones((5, 3)), np.ones(5), np.ones((5, 2)), 4)
