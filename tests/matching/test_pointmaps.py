import numpy as np
import pytest
from scipy.spatial import cKDTree

from morphvq.matching.pointmaps import (
    fmap_to_p2p,
    nearest_neighbors,
    p2p_to_fmap,
    query_p2p,
    query_p2p_12,
)

from ._shapes import pair


@pytest.fixture(scope="module")
def shapes():
    return pair()


def test_nearest_neighbors_matches_kdtree():
    rng = np.random.default_rng(0)
    points, queries = rng.normal(size=(500, 8)), rng.normal(size=(300, 8))
    index, distance = nearest_neighbors(queries, points, return_distance=True)
    expected_distance, expected = cKDTree(points).query(queries)
    assert np.array_equal(index, expected)
    assert np.allclose(distance, expected_distance, atol=1e-4)


def test_identity_fmap_maps_each_vertex_to_itself(shapes):
    ops = shapes["ops_1"]
    identity = np.eye(30)
    p2p_21 = fmap_to_p2p(identity, ops.evecs, ops.evecs)
    assert np.array_equal(p2p_21, np.arange(ops.n_vertices))
    some = np.array([0, 5, 17, 100])
    assert np.array_equal(query_p2p(identity, ops.evecs, ops.evecs, some), some)
    assert np.array_equal(query_p2p_12(identity, ops.evecs, ops.evecs, some), some)


def test_identity_p2p_gives_identity_fmap(shapes):
    ops = shapes["ops_1"]
    evecs = ops.evecs[:, :20].astype(np.float64)
    fmap = p2p_to_fmap(np.arange(ops.n_vertices), evecs, evecs, ops.mass)
    assert np.allclose(fmap, np.eye(20), atol=1e-4)
    assert np.allclose(p2p_to_fmap(np.arange(ops.n_vertices), evecs, evecs), np.eye(20), atol=1e-6)


def test_direction_convention(shapes):
    """fmap_12 from a true p2p_21 gives p2p_21 back, and query rows agree with dense rows."""
    ops_1, ops_2 = shapes["ops_1"], shapes["ops_2"]
    true = shapes["true_p2p_21"]
    fmap_12 = p2p_to_fmap(true, ops_1.evecs[:, :30], ops_2.evecs[:, :30], ops_2.mass)
    assert fmap_12.shape == (30, 30)
    p2p_21 = fmap_to_p2p(fmap_12, ops_1.evecs, ops_2.evecs)
    error = np.linalg.norm(shapes["vertices_1"][p2p_21] - shapes["vertices_1"][true], axis=1)
    assert np.median(error) < 0.06
    rows = np.array([3, 40, 200])
    assert np.array_equal(query_p2p(fmap_12, ops_1.evecs, ops_2.evecs, rows), p2p_21[rows])
    # the other direction: a vertex of shape 1 lands near the shape-2 vertices mapped onto it
    p2p_12 = query_p2p_12(fmap_12, ops_1.evecs, ops_2.evecs, np.arange(ops_1.n_vertices))
    back = np.linalg.norm(shapes["vertices_2_rest"][p2p_12] - shapes["vertices_1"], axis=1)
    assert np.median(back) < 0.06


def test_p2p_to_fmap_validates_length(shapes):
    ops = shapes["ops_1"]
    with pytest.raises(ValueError, match="entries"):
        p2p_to_fmap(np.arange(5), ops.evecs, ops.evecs)
