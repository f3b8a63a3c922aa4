"""Landmark RMSE as the paper defines it, its aggregation, and the evaluation's error paths."""

from __future__ import annotations

import json
import logging

import numpy as np
import pytest

from morphvq.errors import LandmarkError
from morphvq.evaluation import (
    compare_methods,
    evaluate_sets,
    landmark_rmse,
    load_landmark_folder,
    table_markdown,
)
from morphvq.io.landmarks import LandmarkSet

LABELS = ("1", "2", "3")


def _set(points, frame="LPS", name=""):
    return LandmarkSet(
        points=np.asarray(points, float),
        labels=LABELS[: len(points)],
        coordinate_system=frame,
        name=name,
    )


def test_rmse_matches_hand_computation():
    truth = np.zeros((2, 3))
    predicted = np.array([[1.0, 2.0, 2.0], [0.0, 0.0, 0.5]])
    # landmark 1: squared errors 1, 4, 4 -> mean 3 -> sqrt 3; euclidean 3 -> 3/sqrt(3)
    expected = np.array([np.sqrt(3.0), np.sqrt(0.25 / 3)])
    np.testing.assert_allclose(landmark_rmse(predicted, truth), expected)
    np.testing.assert_allclose(
        landmark_rmse(predicted, truth), np.linalg.norm(predicted - truth, axis=1) / np.sqrt(3)
    )


def test_rmse_rejects_mismatched_shapes():
    with pytest.raises(LandmarkError, match="2 predicted landmarks for 3 ground-truth"):
        landmark_rmse(np.zeros((2, 3)), np.zeros((3, 3)))
    with pytest.raises(LandmarkError, match=r"\(n, 3\)"):
        landmark_rmse(np.zeros((3, 2)), np.zeros((3, 2)))


def test_aggregation_per_landmark_and_mean():
    truth = {"a": _set(np.zeros((3, 3))), "b": _set(np.zeros((3, 3)))}
    offsets_a = np.array([[3.0, 0, 0], [0, 0, 0], [0, 6.0, 0]])
    offsets_b = np.array([[0, 0, 0], [0, 0, 3.0], [0, 0, 0]])
    predictions = {"a": _set(offsets_a), "b": _set(offsets_b)}
    result = evaluate_sets(predictions, truth, method="m")
    root3 = np.sqrt(3.0)
    np.testing.assert_allclose(result.rmse_mm, [[3 / root3, 0, 6 / root3], [0, 3 / root3, 0]])
    np.testing.assert_allclose(result.euclidean_mm, [[3, 0, 6], [0, 3, 0]])
    np.testing.assert_allclose(result.per_landmark_mm, [1.5 / root3, 1.5 / root3, 3 / root3])
    assert result.mean_mm == pytest.approx(2 / root3)
    np.testing.assert_allclose(result.per_specimen_mm, [3 / root3, 1 / root3])
    payload = json.loads(json.dumps(result.to_json_dict()))
    assert payload["mean_rmse_mm"] == pytest.approx(2 / root3)
    assert payload["per_specimen_rmse_mm"]["b"][1] == pytest.approx(3 / root3)


def test_missing_specimens_are_listed_and_logged(caplog):
    truth = {"a": _set(np.zeros((3, 3))), "b": _set(np.zeros((3, 3)))}
    predictions = {"a": _set(np.ones((3, 3))), "c": _set(np.ones((3, 3)))}
    with caplog.at_level(logging.WARNING):
        result = evaluate_sets(predictions, truth, method="m")
    assert result.specimen_ids == ("a",)
    assert result.missing_predictions == ("b",)
    assert result.missing_truth == ("c",)
    assert "b" in caplog.text and "c" in caplog.text


def test_no_common_specimen_is_an_error():
    with pytest.raises(LandmarkError, match="no specimen has both"):
        evaluate_sets({"x": _set(np.zeros((3, 3)))}, {"y": _set(np.zeros((3, 3)))})


def test_landmark_count_mismatch_names_the_specimen():
    truth = {"a": _set(np.zeros((3, 3)))}
    predictions = {"a": _set(np.zeros((2, 3)))}
    with pytest.raises(LandmarkError, match=r"estimate of a .* 2 landmarks .* has 3"):
        evaluate_sets(predictions, truth, method="m")


def test_ground_truth_count_mismatch_across_specimens():
    truth = {"a": _set(np.zeros((3, 3))), "b": _set(np.zeros((2, 3)))}
    predictions = {"a": _set(np.zeros((3, 3))), "b": _set(np.zeros((2, 3)))}
    with pytest.raises(LandmarkError, match="same landmarks"):
        evaluate_sets(predictions, truth)


def test_ras_predictions_are_reconciled_with_lps_truth():
    rng = np.random.default_rng(0)
    points_lps = rng.normal(size=(3, 3))
    noise = rng.normal(scale=0.1, size=(3, 3))
    truth = {"a": _set(points_lps, "LPS")}
    same_frame = evaluate_sets({"a": _set(points_lps + noise, "LPS")}, truth)
    ras = (points_lps + noise) * np.array([-1.0, -1.0, 1.0])
    other_frame = evaluate_sets({"a": _set(ras, "RAS")}, truth)
    np.testing.assert_allclose(other_frame.rmse_mm, same_frame.rmse_mm)
    assert other_frame.mean_mm < 0.2


def test_compare_methods_uses_common_specimens_and_table():
    truth = {k: _set(np.zeros((3, 3))) for k in "abc"}
    ours = evaluate_sets({k: _set(np.full((3, 3), 1.0)) for k in "abc"}, truth, method="ours")
    other = evaluate_sets({k: _set(np.full((3, 3), 2.0)) for k in "ab"}, truth, method="other")
    comparison = compare_methods({"ours": ours, "MALPACA": other})
    assert comparison.specimen_ids == ("a", "b")
    assert comparison.excluded == {"ours": ("c",), "MALPACA": ()}
    text = table_markdown(comparison)
    lines = text.strip().splitlines()
    assert lines[0].startswith("| Method | n | LM1 | LM2 | LM3 | Mean |")
    assert lines[2] == "| ours | 2 | 1.000 | 1.000 | 1.000 | **1.000** |"
    assert lines[3] == "| MALPACA | 2 | 2.000 | 2.000 | 2.000 | **2.000** |"


def test_compare_methods_rejects_different_landmark_counts():
    truth3 = {"a": _set(np.zeros((3, 3)))}
    truth2 = {"a": _set(np.zeros((2, 3)))}
    r3 = evaluate_sets(truth3, truth3, method="3")
    r2 = evaluate_sets(truth2, truth2, method="2")
    with pytest.raises(LandmarkError, match="different numbers of landmarks"):
        compare_methods({"3": r3, "2": r2})


PAPER_MALPACA = [0.107, 0.152, 0.066, 0.143, 0.115, 0.145, 0.082, 0.161, 0.089, 0.072, 0.081,
                 0.129, 0.142]  # fmt: skip


@pytest.mark.realdata
def test_malpaca_reproduces_readme_table(mandible_dir):
    truth = load_landmark_folder(mandible_dir / "test103" / "landmarks")
    malpaca = load_landmark_folder(mandible_dir / "test103" / "malpaca")
    result = evaluate_sets(malpaca, truth, method="MALPACA")
    assert result.n_specimens == 63
    assert result.missing_predictions == () and result.missing_truth == ()
    np.testing.assert_array_equal(np.round(result.per_landmark_mm, 3), PAPER_MALPACA)
    assert round(result.mean_mm, 3) == 0.114
