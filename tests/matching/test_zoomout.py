import numpy as np
import pytest

from morphvq.matching.pointmaps import fmap_to_p2p, p2p_to_fmap
from morphvq.matching.zoomout import zoomout, zoomout_schedule

from ._shapes import pair


@pytest.fixture(scope="module")
def shapes():
    return pair()


def _error(shapes, fmap):
    p2p_21 = fmap_to_p2p(fmap, shapes["ops_1"].evecs, shapes["ops_2"].evecs)
    return np.mean(np.linalg.norm(shapes["vertices_1"][p2p_21] - shapes["vertices_2_rest"], axis=1))


def test_schedule():
    assert zoomout_schedule(10, 30, 5) == [15, 20, 25, 30]
    assert zoomout_schedule(10, 32, 10) == [20, 30, 32]
    assert zoomout_schedule(30, 30, 5) == []


@pytest.mark.parametrize("samples", [None, 400])
def test_zoomout_improves_noisy_map(shapes, samples):
    ops_1, ops_2 = shapes["ops_1"], shapes["ops_2"]
    exact = p2p_to_fmap(shapes["true_p2p_21"], ops_1.evecs[:, :8], ops_2.evecs[:, :8], ops_2.mass)
    noisy = exact + 0.15 * np.random.default_rng(0).normal(size=exact.shape)
    refined = zoomout(noisy, ops_1.evecs, ops_2.evecs, ops_2.mass, 40, step=4, samples=samples)
    assert refined.shape == (40, 40)
    before, after = _error(shapes, noisy), _error(shapes, refined)
    assert after < 0.6 * before, (before, after)


def test_zoomout_rejects_too_large_basis(shapes):
    ops = shapes["ops_1"]
    with pytest.raises(ValueError, match="k_final"):
        zoomout(np.eye(5), ops.evecs, ops.evecs, ops.mass, 500)
