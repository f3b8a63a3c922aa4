import numpy as np
import pytest

from morphvq.matching.combine import (
    COMBINE_METHODS,
    combine_estimates,
    estimate_outliers,
    flag_outliers,
    suspicious_template_landmarks,
)


@pytest.fixture()
def planted():
    rng = np.random.default_rng(0)
    truth = rng.normal(size=(5, 3)) * 10
    estimates = truth[None] + 0.05 * rng.normal(size=(12, 5, 3))
    estimates[3, 2] += np.array([4.0, 0, 0])  # one wrong template landmark
    estimates[7, :] += 3.0  # one badly mapped template
    return truth, estimates


@pytest.mark.parametrize("method", COMBINE_METHODS)
def test_methods_resist_planted_outliers(planted, method):
    truth, estimates = planted
    weights = np.ones(12)
    weights[7] = 0.0
    points, spread = combine_estimates(estimates, method, weights=weights)
    assert points.shape == (5, 3) and spread.shape == (5,)
    assert np.max(np.linalg.norm(points - truth, axis=1)) < 0.1
    assert np.all(spread < 0.2)
    assert np.linalg.norm(estimates.mean(0) - truth, axis=1).max() > 0.25  # the mean is not


def test_spread_is_median_distance():
    estimates = np.zeros((3, 1, 3))
    estimates[:, 0, 0] = [0.0, 1.0, 2.0]
    points, spread = combine_estimates(estimates, "median")
    assert np.allclose(points, [[1.0, 0, 0]]) and np.allclose(spread, [1.0])


def test_nan_estimates_are_ignored(planted):
    truth, estimates = planted
    estimates = estimates.copy()
    estimates[0] = np.nan
    for method in COMBINE_METHODS:
        points, spread = combine_estimates(estimates, method)
        assert np.all(np.isfinite(points)) and np.all(np.isfinite(spread))


def test_bad_method_lists_choices(planted):
    with pytest.raises(ValueError, match="'median', 'geometric_median'"):
        combine_estimates(planted[1], "mean")


def test_planted_template_estimates_are_flagged(planted):
    truth, estimates = planted
    points, _ = combine_estimates(estimates, "median")
    flags, _ = estimate_outliers(estimates, points)
    expected = np.zeros_like(flags)
    expected[3, 2] = True
    expected[7, :] = True
    assert np.array_equal(flags, expected)


def test_flag_outliers_on_spread_table():
    rng = np.random.default_rng(1)
    table = np.exp(rng.normal(np.log(0.1), 0.1, size=(30, 6)))
    table[4, 2] = 1.5  # one abnormal landmark
    table[9] *= 6.0  # one abnormal specimen
    flags = flag_outliers(table)
    assert flags.landmark[4, 2] and flags.landmark[9].all()
    assert flags.landmark.sum() == 7
    assert np.flatnonzero(flags.specimen).tolist() == [9]


def test_suspicious_template_landmarks():
    flags = np.zeros((6, 6, 4), dtype=bool)
    flags[:, 2, 1] = True
    flags[2, 2, 1] = False  # the template is not its own target
    flags[0, 4, 3] = True  # a one-off
    assert np.argwhere(suspicious_template_landmarks(flags)).tolist() == [[2, 1]]
