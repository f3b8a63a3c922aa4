"""Combine the estimates of many templates into one landmark set with an uncertainty.

Every target receives one estimate per template. The combined point is a robust centre of those
estimates; their spread around it is the landmark's uncertainty (mm); abnormal spreads and
individual estimates far from the consensus are flagged.
"""

from __future__ import annotations

from dataclasses import dataclass

import numpy as np

from ..registry import Registry

__all__ = [
    "COMBINERS",
    "COMBINE_METHODS",
    "combine_estimates",
    "estimate_outliers",
    "flag_outliers",
    "OutlierFlags",
    "suspicious_template_landmarks",
]

_MAD_TO_STD = 1.4826

#: name -> ``f(estimates, valid, filled, median, weights, trim, iterations) -> (L, 3) points``
COMBINERS = Registry("combine method")


def _check_method(method: str) -> None:
    COMBINERS.check(method)


@COMBINERS.register("median", "coordinate-wise median (the paper's)")
def _median(estimates, valid, filled, median, weights, trim, iterations):
    return median


@COMBINERS.register("geometric_median", "L1 median (Weiszfeld iterations)")
def _geometric_median(estimates, valid, filled, median, weights, trim, iterations):
    points = median.copy()
    for _ in range(iterations):
        distance = np.maximum(np.linalg.norm(filled - points, axis=2), 1e-9)
        inverse = weights / distance
        updated = np.einsum("tl,tld->ld", inverse, filled) / inverse.sum(0)[:, None]
        if np.max(np.abs(updated - points)) < 1e-9:
            return updated
        points = updated
    return points


@COMBINERS.register("trimmed_mean", "mean of the estimates nearest the median")
def _trimmed_mean(estimates, valid, filled, median, weights, trim, iterations):
    distance = np.linalg.norm(filled - median, axis=2)
    distance = np.where(valid, distance, np.inf)
    keep_count = np.maximum(1, np.ceil((1.0 - trim) * valid.sum(0)).astype(int))
    rank = np.argsort(np.argsort(distance, axis=0), axis=0)
    kept = (rank < keep_count[None]) & valid
    kept_weights = weights * kept
    kept_weights = np.where(kept_weights.sum(0) > 0, kept_weights, kept.astype(float))
    return np.einsum("tl,tld->ld", kept_weights, filled) / kept_weights.sum(0)[:, None]


@COMBINERS.register("weighted_median", "coordinate-wise median weighted by map quality")
def _weighted_median_method(estimates, valid, filled, median, weights, trim, iterations):
    return _weighted_median(
        np.where(valid[..., None], estimates, np.inf), np.repeat(weights[..., None], 3, 2)
    )


COMBINE_METHODS = COMBINERS  # the names, for ``in`` checks and listings


def _weighted_median(values: np.ndarray, weights: np.ndarray) -> np.ndarray:
    """Weighted median along axis 0 of (t, ...) values with (t, ...) weights."""
    order = np.argsort(values, axis=0)
    sorted_values = np.take_along_axis(values, order, axis=0)
    sorted_weights = np.take_along_axis(weights, order, axis=0)
    cumulative = np.cumsum(sorted_weights, axis=0)
    half = 0.5 * cumulative[-1:]
    index = np.argmax(cumulative >= half - 1e-12, axis=0)[None]
    return np.take_along_axis(sorted_values, index, axis=0)[0]


def combine_estimates(
    estimates: np.ndarray,
    method: str = "median",
    weights: np.ndarray | None = None,
    trim: float = 0.2,
    iterations: int = 50,
) -> tuple[np.ndarray, np.ndarray]:
    """Robust centre and spread of per-template landmark estimates.

    Parameters
    ----------
    estimates : (n_templates, n_landmarks, 3) float
        NaN rows (a template that gave no estimate) are ignored.
    method : {"median", "geometric_median", "trimmed_mean", "weighted_median"}
        Coordinate-wise median (the paper's reference); geometric (L1) median by Weiszfeld
        iterations; mean of the ``1 - trim`` fraction of estimates nearest the median;
        coordinate-wise median weighted by ``weights``.
    weights : (n_templates,) or (n_templates, n_landmarks) float, optional
        Template weights (``"weighted_median"``, also honoured by the geometric median and the
        trimmed mean); uniform when omitted.
    trim : float
        Fraction dropped by ``"trimmed_mean"``.
    iterations : int
        Weiszfeld iterations.

    Returns
    -------
    points : (n_landmarks, 3) float64
    spread : (n_landmarks,) float64
        Median distance (mm) of the estimates to the combined point.

    Raises
    ------
    ValueError
        For an unknown method or mismatched shapes.
    """
    _check_method(method)
    estimates = np.asarray(estimates, dtype=np.float64)
    if estimates.ndim != 3 or estimates.shape[2] != 3:
        raise ValueError(f"estimates must be (n_templates, n_landmarks, 3), got {estimates.shape}")
    n_templates, n_landmarks, _ = estimates.shape
    valid = np.all(np.isfinite(estimates), axis=2)  # (t, l)
    if weights is None:
        weights = np.ones((n_templates, n_landmarks))
    weights = np.asarray(weights, dtype=np.float64)
    if weights.ndim == 1:
        weights = np.repeat(weights[:, None], n_landmarks, axis=1)
    if weights.shape != (n_templates, n_landmarks):
        raise ValueError(
            f"weights shape {weights.shape} does not match estimates {estimates.shape}"
        )
    weights = np.where(valid, np.clip(weights, 0.0, None), 0.0)
    filled = np.where(valid[..., None], estimates, 0.0)
    median = np.nanmedian(np.where(valid[..., None], estimates, np.nan), axis=0)
    points = COMBINERS[method](estimates, valid, filled, median, weights, trim, iterations)
    distance = np.where(valid, np.linalg.norm(filled - points, axis=2), np.nan)
    return points, np.nanmedian(distance, axis=0)


def estimate_outliers(
    estimates: np.ndarray, points: np.ndarray, z: float = 3.5, min_distance_mm: float = 0.5
) -> tuple[np.ndarray, np.ndarray]:
    """Flag individual template estimates far from the consensus point.

    An estimate is flagged when its distance to ``points`` exceeds both
    ``median + z * 1.4826 * MAD`` of the distances of that landmark's estimates and
    ``min_distance_mm`` (so that tight clusters do not flag sub-resolution differences).

    Parameters
    ----------
    estimates : (n_templates, n_landmarks, 3) float
    points : (n_landmarks, 3) float
    z : float
    min_distance_mm : float

    Returns
    -------
    flags : (n_templates, n_landmarks) bool
    distance : (n_templates, n_landmarks) float64
    """
    distance = np.linalg.norm(np.asarray(estimates) - np.asarray(points)[None], axis=2)
    median = np.nanmedian(distance, axis=0)
    mad = np.nanmedian(np.abs(distance - median), axis=0)
    threshold = np.maximum(median + z * _MAD_TO_STD * mad, min_distance_mm)
    with np.errstate(invalid="ignore"):
        flags = distance > threshold
    return flags, distance


@dataclass(frozen=True)
class OutlierFlags:
    """Abnormal spreads in a table of specimens x landmarks.

    Attributes
    ----------
    landmark : (n_specimens, n_landmarks) bool
        Spread abnormally high for that landmark compared with the other specimens.
    specimen : (n_specimens,) bool
        The specimen's spreads are abnormally high overall.
    z_scores : (n_specimens, n_landmarks) float64
        Robust z-scores of log spread, per landmark across specimens.
    """

    landmark: np.ndarray
    specimen: np.ndarray
    z_scores: np.ndarray


def _robust_z(values: np.ndarray, axis: int = 0) -> np.ndarray:
    median = np.nanmedian(values, axis=axis, keepdims=True)
    mad = _MAD_TO_STD * np.nanmedian(np.abs(values - median), axis=axis, keepdims=True)
    floor = 1e-6 + 1e-3 * np.abs(median)
    return (values - median) / np.maximum(mad, floor)


def flag_outliers(spread_table: np.ndarray, z: float = 3.5) -> OutlierFlags:
    """Flag specimens and landmarks whose spread is abnormally high (one-sided robust z).

    Spreads are compared on a log scale (they are positive and right-skewed): per landmark
    across specimens for the landmark flags, and the specimen's median z over its landmarks
    across specimens for the specimen flags.

    Parameters
    ----------
    spread_table : (n_specimens, n_landmarks) float, mm
    z : float

    Returns
    -------
    OutlierFlags
    """
    table = np.log(np.maximum(np.asarray(spread_table, dtype=np.float64), 1e-6))
    if table.ndim != 2:
        raise ValueError(f"spread_table must be (n_specimens, n_landmarks), got {table.shape}")
    scores = _robust_z(table, axis=0)
    specimen_scores = _robust_z(np.nanmedian(scores, axis=1), axis=0)
    return OutlierFlags(landmark=scores > z, specimen=specimen_scores > z, z_scores=scores)


def suspicious_template_landmarks(template_flags: np.ndarray, fraction: float = 0.5) -> np.ndarray:
    """Template landmarks whose estimates are outliers for many targets (a likely wrong label).

    Parameters
    ----------
    template_flags : (n_targets, n_templates, n_landmarks) bool
        Per-target output of :func:`estimate_outliers` (entries for excluded templates False).
    fraction : float
        Share of targets on which the template landmark must be flagged.

    Returns
    -------
    (n_templates, n_landmarks) bool
    """
    flags = np.asarray(template_flags, dtype=bool)
    n_targets = flags.shape[0]
    counts = flags.sum(axis=0)
    return counts >= max(1.0, fraction * (n_targets - 1))
