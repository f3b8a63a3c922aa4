import logging

import numpy as np
import pytest

from morphvq.config import LandmarkConfig, ShapeSettings
from morphvq.errors import NotFittedError
from morphvq.geometry.precompute import compute_operators
from morphvq.geometry.synthetic import make_specimens
from morphvq.matching.base import clone
from morphvq.matching.estimator import LandmarkPrediction, LandmarkTransfer
from morphvq.matching.specimen import Specimen

logger = logging.getLogger(__name__)

N_SPECIMENS = 6
# Mean euclidean leave-one-out error allowed on the synthetic specimens (about 12 mm long,
# 2,000 vertices, mean edge ~0.2 mm), untrained pipeline (WKS descriptors); measured at
# writing: 0.125 mm (local_rigid) and 0.176 mm (vertex).
TOLERANCE_MM = 0.3


@pytest.fixture(scope="module")
def specimens():
    items = make_specimens(N_SPECIMENS, n_vertices=2000, random_state=0)
    settings = ShapeSettings(n_basis=60, n_complex_basis=4)
    operators = [compute_operators(s.vertices, s.faces, settings) for s in items]
    return items, operators


def _estimator(**changes):
    options = dict(n_basis=20, zoomout_to=50, zoomout_samples=600, local_radius=0.06)
    options.update(changes)
    return LandmarkTransfer(**options)


def _records(specimens, landmarks=None, scale=1.0, operators=None):
    items, computed = specimens
    landmarks = landmarks or [s.landmarks for s in items]
    return [
        Specimen(
            s.name,
            ops,
            s.vertices * scale,
            s.faces,
            landmarks=lm.with_points(lm.points * scale),
        )
        for s, ops, lm in zip(items, operators or computed, landmarks, strict=True)
    ]


def _fit(estimator, specimens, landmarks=None):
    return estimator.fit(_records(specimens, landmarks))


def _target(specimens, index, scale=1.0, operators=None):
    return _records(specimens, scale=scale, operators=operators)[index]


def test_estimator_follows_the_scikit_learn_protocol(specimens):
    estimator = _estimator(transfer="vertex", n_templates=3)
    params = estimator.get_params()
    assert params["transfer"] == "vertex" and params["n_templates"] == 3
    assert set(params) >= {"n_basis", "zoomout_to", "extrinsic", "symmetry", "random_state"}
    copy = clone(estimator)
    assert copy is not estimator and copy.get_params() == params
    assert _fit(estimator, specimens) is estimator  # fit returns self
    assert not hasattr(clone(estimator), "sides_")  # a clone is unfitted
    assert estimator.get_params() == params  # fit changes no parameter
    assert estimator.set_params(n_templates=2) is estimator and estimator.n_templates == 2
    with pytest.raises(ValueError, match="no parameter 'bogus'"):
        estimator.set_params(bogus=1)
    assert "n_templates=2" in repr(estimator)


def test_predict_before_fit_raises(specimens):
    items, operators = specimens
    with pytest.raises(NotFittedError, match="fit"):
        _estimator().predict(_target(specimens, 0))


def test_init_stores_hyperparameters_only():
    estimator = LandmarkTransfer(transfer="nearest")  # validated in fit, not __init__
    assert estimator.transfer == "nearest" and not hasattr(estimator, "sides_")
    config = LandmarkTransfer.from_config(LandmarkConfig(zoomout_to=60))
    assert config.zoomout_to == 60 and config.transfer == LandmarkConfig().transfer


def test_bad_option_is_rejected_in_fit(specimens):
    with pytest.raises(ValueError, match="'vertex', 'barycentric', 'local_rigid'"):
        _fit(_estimator(transfer="nearest"), specimens)


def test_leave_one_out_lands_near_truth(specimens):
    items, _ = specimens
    truth = np.stack([s.landmarks.points for s in items])
    errors = {}
    for transfer in ("vertex", "local_rigid"):
        result = _fit(_estimator(transfer=transfer), specimens).leave_one_out()
        assert result.points_mm.shape == truth.shape
        assert np.all(np.isnan(result.estimates[np.arange(N_SPECIMENS), np.arange(N_SPECIMENS)]))
        errors[transfer] = float(np.linalg.norm(result.points_mm - truth, axis=2).mean())
    logger.info("synthetic leave-one-out mean error (mm): %s", errors)
    assert errors["local_rigid"] < TOLERANCE_MM, errors
    assert errors["vertex"] < 1.5 * TOLERANCE_MM, errors


def test_predict_details_and_exclude(specimens):
    items, operators = specimens
    estimator = _fit(_estimator(), specimens)
    prediction = estimator.predict(_target(specimens, 2), exclude=2)
    assert isinstance(prediction, LandmarkPrediction)
    assert np.all(np.isnan(prediction.estimates[2])) and np.isnan(prediction.map_error[2])
    assert prediction.spread_mm.shape == (13,) and np.all(prediction.spread_mm >= 0)
    again = estimator.predict(_target(specimens, 2), exclude=2)  # deterministic
    assert np.array_equal(again.points_mm, prediction.points_mm)


def test_planted_wrong_template_landmark_is_flagged(specimens):
    items, _ = specimens
    landmarks = [s.landmarks for s in items]
    wrong = landmarks[1].points.copy()
    wrong[4] = landmarks[1].points[0]  # landmark 5 of specimen 1 placed on landmark 1
    landmarks[1] = landmarks[1].with_points(wrong)
    result = _fit(_estimator(), specimens, landmarks).leave_one_out()
    assert np.argwhere(result.suspicious).tolist() == [[1, 4]]
    assert result.names[1] == items[1].name
    # on most targets the planted template estimate is the flagged one
    others = [t for t in range(N_SPECIMENS) if t != 1]
    assert result.template_flags[others, 1, 4].mean() >= 0.5


def test_surface_modes_place_points_as_documented(specimens):
    """ "project" lands on the surface; "free" keeps the fits' placement; "offset" in between."""
    from morphvq.matching.surface import MeshSurface

    items, operators = specimens
    target = items[3]
    surface = MeshSurface(target.vertices, target.faces)
    distances = {}
    for mode in ("project", "free", "offset", "auto"):
        estimator = _fit(_estimator(surface=mode), specimens)
        points = estimator.predict(_target(specimens, 3), exclude=3).points_mm
        distances[mode] = surface.project(points)[2]
    assert np.allclose(distances["project"], 0.0, atol=1e-9)
    assert distances["free"].max() > 1e-4
    # The synthetic landmarks lie exactly on their surface: template offsets are tiny.
    assert distances["offset"].max() < 0.05


def test_unknown_surface_mode_lists_choices(specimens):
    with pytest.raises(ValueError, match="'auto', 'offset', 'project', 'free'"):
        _fit(_estimator(surface="snap"), specimens)


def test_extrinsic_refinement_lands_near_truth_and_ranks_templates_by_fit(specimens):
    items, operators = specimens
    target = items[4]
    truth = target.landmarks.points
    estimator = _fit(_estimator(extrinsic="on", extrinsic_keep=0.5), specimens)
    prediction = estimator.predict(_target(specimens, 4), exclude=4)
    error = np.linalg.norm(prediction.points_mm - truth, axis=1).mean()
    assert error < TOLERANCE_MM, error
    kept = np.isfinite(prediction.estimates[:, 0, 0])
    assert kept.sum() == round(0.5 * (N_SPECIMENS - 1))  # the better-fitting half
    assert np.all(
        prediction.map_error[kept]
        <= np.nanmin(
            prediction.map_error[~kept & np.isfinite(prediction.map_error)], initial=np.inf
        )
    )


def test_preselect_bounds_the_templates_mapped_per_target(specimens):
    items, operators = specimens
    estimator = _fit(_estimator(preselect=2), specimens)
    prediction = estimator.predict(_target(specimens, 0), exclude=0)
    assert np.isfinite(prediction.map_error).sum() == 2
    assert np.isfinite(prediction.points_mm).all()


def test_same_specimens_in_metres_give_the_same_landmarks_up_to_scale(specimens):
    items, operators = specimens
    from morphvq.config import ShapeSettings
    from morphvq.geometry.precompute import compute_operators

    settings = ShapeSettings(n_basis=60, n_complex_basis=4)
    scaled_ops = [compute_operators(s.vertices * 1e-3, s.faces, settings) for s in items]
    metres = _estimator().fit(_records(specimens, scale=1e-3, operators=scaled_ops))
    millimetres = _fit(_estimator(), specimens)
    a = millimetres.predict(_target(specimens, 1), exclude=1).points_mm
    b = metres.predict(_target(specimens, 1, 1e-3, scaled_ops), exclude=1).points_mm
    np.testing.assert_allclose(b * 1e3, a, atol=1e-3)
