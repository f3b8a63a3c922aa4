"""Landmark accuracy as the paper reports it (Table 1): per-landmark RMSE against ground truth.

For one specimen and one landmark the paper's RMSE is the root of the mean over x, y and z of the
squared coordinate error, i.e. the euclidean distance divided by sqrt(3). A table cell is the mean
of that over specimens, and "Mean" is the mean of the cells over landmarks.
"""

from __future__ import annotations

import logging
from collections.abc import Mapping, Sequence
from dataclasses import dataclass, field

import numpy as np

from ..errors import LandmarkError
from ..io.landmarks import LandmarkSet

__all__ = [
    "EvaluationResult",
    "MethodComparison",
    "compare_methods",
    "display_label",
    "evaluate_sets",
    "landmark_rmse",
    "table_markdown",
]

logger = logging.getLogger(__name__)


def landmark_rmse(predicted: np.ndarray, truth: np.ndarray) -> np.ndarray:
    """Per-landmark RMSE of one specimen, averaged over the three coordinates (paper's metric).

    Parameters
    ----------
    predicted, truth : (n_landmarks, 3) float64
        Estimated and ground-truth coordinates in the same frame and unit.

    Returns
    -------
    (n_landmarks,) float64
        ``sqrt(mean_xyz (predicted - truth)**2)``, which equals the euclidean error / sqrt(3).

    Raises
    ------
    LandmarkError
        If the arrays are not (n, 3) with the same n, or hold non-finite values.

    Examples
    --------
    >>> landmark_rmse(np.array([[3.0, 0.0, 0.0]]), np.zeros((1, 3))).round(4).tolist()
    [1.7321]
    """
    predicted = np.asarray(predicted, dtype=np.float64)
    truth = np.asarray(truth, dtype=np.float64)
    if predicted.ndim != 2 or predicted.shape[1] != 3 or truth.ndim != 2 or truth.shape[1] != 3:
        raise LandmarkError(
            f"landmarks must be (n, 3) arrays, got {predicted.shape} and {truth.shape}"
        )
    if predicted.shape != truth.shape:
        raise LandmarkError(
            f"{len(predicted)} predicted landmarks for {len(truth)} ground-truth landmarks; "
            "both files must list the same landmarks in the same row order"
        )
    if not (np.all(np.isfinite(predicted)) and np.all(np.isfinite(truth))):
        raise LandmarkError("landmark coordinates must be finite")
    return np.sqrt(np.mean((predicted - truth) ** 2, axis=1))


@dataclass(frozen=True)
class EvaluationResult:
    """Errors of one method on a set of specimens, plus the specimens that could not be scored.

    Attributes
    ----------
    method : str
        Name shown in tables and plots (e.g. ``"MorphVQ"``, ``"MALPACA"``).
    specimen_ids : tuple of str
        Scored specimens, sorted; row order of the arrays.
    landmark_labels : tuple of str
        Ground-truth labels; column order of the arrays.
    rmse_mm : (n_specimens, n_landmarks) float64
        Paper RMSE per specimen and landmark (euclidean / sqrt(3)).
    euclidean_mm : (n_specimens, n_landmarks) float64
        Euclidean distance between estimate and truth.
    missing_predictions : tuple of str
        Specimens with ground truth but no estimate (not scored, listed in reports).
    missing_truth : tuple of str
        Specimens with an estimate but no ground truth (not scored, listed in reports).
    """

    method: str
    specimen_ids: tuple[str, ...]
    landmark_labels: tuple[str, ...]
    rmse_mm: np.ndarray
    euclidean_mm: np.ndarray
    missing_predictions: tuple[str, ...] = field(default=())
    missing_truth: tuple[str, ...] = field(default=())

    def __post_init__(self) -> None:
        shape = (len(self.specimen_ids), len(self.landmark_labels))
        for name in ("rmse_mm", "euclidean_mm"):
            values = np.array(getattr(self, name), dtype=np.float64)
            if values.shape != shape:
                raise LandmarkError(f"{name} has shape {values.shape}, expected {shape}")
            values.setflags(write=False)
            object.__setattr__(self, name, values)
        object.__setattr__(self, "specimen_ids", tuple(self.specimen_ids))
        object.__setattr__(self, "landmark_labels", tuple(self.landmark_labels))

    @property
    def n_specimens(self) -> int:
        """Number of scored specimens."""
        return len(self.specimen_ids)

    @property
    def per_landmark_mm(self) -> np.ndarray:
        """(n_landmarks,) float64: mean RMSE over specimens (one Table 1 row)."""
        return self.rmse_mm.mean(axis=0)

    @property
    def mean_mm(self) -> float:
        """Mean over landmarks of :attr:`per_landmark_mm` (Table 1's "Mean" column)."""
        return float(self.per_landmark_mm.mean())

    @property
    def per_specimen_mm(self) -> np.ndarray:
        """(n_specimens,) float64: mean RMSE over the landmarks of each specimen."""
        return self.rmse_mm.mean(axis=1)

    @property
    def alpaca_per_specimen_mm(self) -> np.ndarray:
        """ALPACA's figure per specimen: sqrt of the mean squared Euclidean distance."""
        return np.sqrt(np.nanmean(self.euclidean_mm**2, axis=1))

    @property
    def alpaca_rmse_mm(self) -> float:
        """ALPACA's (SlicerMorph's) summary: the per-specimen figure averaged over specimens."""
        return float(np.nanmean(self.alpaca_per_specimen_mm))

    def subset(self, specimen_ids: Sequence[str]) -> EvaluationResult:
        """The same result restricted to ``specimen_ids`` (all must have been scored)."""
        index = {sid: row for row, sid in enumerate(self.specimen_ids)}
        unknown = [sid for sid in specimen_ids if sid not in index]
        if unknown:
            raise LandmarkError(f"{self.method}: specimens not scored: {unknown[:5]}")
        rows = [index[sid] for sid in specimen_ids]
        return EvaluationResult(
            method=self.method,
            specimen_ids=tuple(specimen_ids),
            landmark_labels=self.landmark_labels,
            rmse_mm=self.rmse_mm[rows],
            euclidean_mm=self.euclidean_mm[rows],
            missing_predictions=self.missing_predictions,
            missing_truth=self.missing_truth,
        )

    def to_json_dict(self) -> dict:
        """Plain-JSON summary (lists and floats only) for ``metrics.json``."""
        return {
            "method": self.method,
            "metric": "rmse_mm = sqrt(mean_xyz(error^2)) = euclidean / sqrt(3)",
            "n_specimens": self.n_specimens,
            "landmark_labels": list(self.landmark_labels),
            "per_landmark_rmse_mm": [float(x) for x in self.per_landmark_mm],
            "mean_rmse_mm": self.mean_mm,
            "specimen_ids": list(self.specimen_ids),
            "per_specimen_rmse_mm": {
                sid: [float(x) for x in row]
                for sid, row in zip(self.specimen_ids, self.rmse_mm, strict=True)
            },
            "per_specimen_euclidean_mm": {
                sid: [float(x) for x in row]
                for sid, row in zip(self.specimen_ids, self.euclidean_mm, strict=True)
            },
            "missing_predictions": list(self.missing_predictions),
            "missing_truth": list(self.missing_truth),
        }


def evaluate_sets(
    predictions: Mapping[str, LandmarkSet],
    truth: Mapping[str, LandmarkSet],
    *,
    method: str = "prediction",
) -> EvaluationResult:
    """Score one method's landmark estimates against ground truth, specimen by specimen.

    Predictions are converted to the ground truth's coordinate system (LPS/RAS) first. Landmark
    identity is the row order; differing labels with equal counts only log a warning.

    Parameters
    ----------
    predictions, truth : mapping of str to LandmarkSet
        Keyed by specimen id (see :func:`morphvq.io.specimens.specimen_id`).
    method : str
        Name carried into tables and plots.

    Returns
    -------
    EvaluationResult
        Specimens present on only one side are listed in ``missing_predictions`` /
        ``missing_truth`` and logged, never dropped silently.

    Raises
    ------
    LandmarkError
        If no specimen has both files, if ground-truth sets differ in landmark count, or if a
        prediction has a different number of landmarks than its ground truth.
    """
    missing_predictions = tuple(sorted(set(truth) - set(predictions)))
    missing_truth = tuple(sorted(set(predictions) - set(truth)))
    common = sorted(set(truth) & set(predictions))
    if not common:
        raise LandmarkError(
            f"{method}: no specimen has both an estimate and ground truth "
            f"({len(predictions)} estimates, {len(truth)} ground-truth sets); "
            "check that both folders use the same specimen ids"
        )
    if missing_predictions:
        logger.warning(
            "%s: %d specimen(s) with ground truth have no estimate: %s",
            method,
            len(missing_predictions),
            ", ".join(missing_predictions),
        )
    if missing_truth:
        logger.warning(
            "%s: %d estimate(s) have no ground truth and are not scored: %s",
            method,
            len(missing_truth),
            ", ".join(missing_truth),
        )
    reference = truth[common[0]]
    labels = reference.labels
    rmse_rows, euclid_rows, relabelled = [], [], []
    for sid in common:
        gt, est = truth[sid], predictions[sid]
        if len(gt) != len(reference):
            raise LandmarkError(
                f"ground truth of {sid} ({gt.source or sid}) has {len(gt)} landmarks, "
                f"but {common[0]} has {len(reference)}; all specimens need the same landmarks"
            )
        if len(est) != len(gt):
            raise LandmarkError(
                f"{method}: estimate of {sid} ({est.source or sid}) has {len(est)} landmarks but "
                f"its ground truth ({gt.source or sid}) has {len(gt)}; both must list the same "
                "landmarks in the same row order"
            )
        if est.labels != gt.labels:
            relabelled.append(sid)
        est_points = est.to_frame(gt.coordinate_system).points
        rmse_rows.append(landmark_rmse(est_points, gt.points))
        euclid_rows.append(np.linalg.norm(est_points - gt.points, axis=1))
    if relabelled:
        logger.warning(
            "%s: landmark labels differ from the ground truth for %d specimen(s) (e.g. %s); "
            "rows are matched by order",
            method,
            len(relabelled),
            relabelled[0],
        )
    return EvaluationResult(
        method=method,
        specimen_ids=tuple(common),
        landmark_labels=labels,
        rmse_mm=np.vstack(rmse_rows),
        euclidean_mm=np.vstack(euclid_rows),
        missing_predictions=missing_predictions,
        missing_truth=missing_truth,
    )


@dataclass(frozen=True)
class MethodComparison:
    """Several methods restricted to the specimens they all scored, for a fair side-by-side.

    Attributes
    ----------
    specimen_ids : tuple of str
        Specimens scored by every method, sorted.
    results : dict of str to EvaluationResult
        Each method's result restricted to ``specimen_ids``, in the order given.
    excluded : dict of str to tuple of str
        Per method, the scored specimens left out because another method lacks them.
    """

    specimen_ids: tuple[str, ...]
    results: dict[str, EvaluationResult]
    excluded: dict[str, tuple[str, ...]]

    @property
    def landmark_labels(self) -> tuple[str, ...]:
        """Labels shared by all methods."""
        return next(iter(self.results.values())).landmark_labels

    def to_json_dict(self) -> dict:
        """Plain-JSON form: the common specimens and each method's Table 1 row on them."""
        return {
            "specimen_ids": list(self.specimen_ids),
            "excluded": {name: list(ids) for name, ids in self.excluded.items()},
            "table": {
                name: {
                    "per_landmark_rmse_mm": [float(x) for x in result.per_landmark_mm],
                    "mean_rmse_mm": result.mean_mm,
                    "n_specimens": result.n_specimens,
                }
                for name, result in self.results.items()
            },
        }


def compare_methods(results: Mapping[str, EvaluationResult]) -> MethodComparison:
    """Restrict several methods' results to their common specimens so their rows compare.

    Parameters
    ----------
    results : mapping of str to EvaluationResult
        Keyed by the name to show for each method.

    Returns
    -------
    MethodComparison

    Raises
    ------
    LandmarkError
        If ``results`` is empty, the methods have different landmark counts, or they share
        no specimen.
    """
    if not results:
        raise LandmarkError("compare_methods needs at least one result")
    counts = {name: len(r.landmark_labels) for name, r in results.items()}
    if len(set(counts.values())) > 1:
        raise LandmarkError(f"methods score different numbers of landmarks: {counts}")
    common = set.intersection(*(set(r.specimen_ids) for r in results.values()))
    if not common:
        raise LandmarkError(f"methods {list(results)} have no scored specimen in common")
    ids = tuple(sorted(common))
    excluded = {name: tuple(sorted(set(r.specimen_ids) - common)) for name, r in results.items()}
    for name, dropped in excluded.items():
        if dropped:
            logger.warning(
                "%s: %d specimen(s) left out of the comparison (not scored by every method): %s",
                name,
                len(dropped),
                ", ".join(dropped),
            )
    restricted = {name: r.subset(ids) for name, r in results.items()}
    return MethodComparison(specimen_ids=ids, results=restricted, excluded=excluded)


def display_label(label: str) -> str:
    """Column heading for a landmark label: numeric labels become ``LM<n>`` as in the paper."""
    return f"LM{label}" if label.strip().isdigit() else label


def table_markdown(
    results: Mapping[str, EvaluationResult] | MethodComparison, *, decimals: int = 3
) -> str:
    """Table 1 as Markdown: one row per method, one column per landmark, then the mean.

    Parameters
    ----------
    results : mapping of str to EvaluationResult, or MethodComparison
        A mapping is first restricted to the common specimens with :func:`compare_methods`.
    decimals : int
        Digits after the decimal point (the paper uses 3).

    Returns
    -------
    str
        A GitHub-flavoured Markdown table (values in mm) ending with a newline.
    """
    comparison = results if isinstance(results, MethodComparison) else compare_methods(results)
    labels = [display_label(label) for label in comparison.landmark_labels]
    header = ["Method", "n", *labels, "Mean"]
    lines = [
        "| " + " | ".join(header) + " |",
        "| " + " | ".join(["---"] + ["---:"] * (len(header) - 1)) + " |",
    ]
    for name, result in comparison.results.items():
        cells = [f"{x:.{decimals}f}" for x in result.per_landmark_mm]
        cells.append(f"**{result.mean_mm:.{decimals}f}**")
        lines.append("| " + " | ".join([name, str(result.n_specimens), *cells]) + " |")
    return "\n".join(lines) + "\n"
