"""morphvq.evaluation: landmark accuracy against ground truth (the paper's Table 1) and reports."""

from .loading import load_landmark_folder
from .metrics import (
    EvaluationResult,
    MethodComparison,
    compare_methods,
    display_label,
    evaluate_sets,
    landmark_rmse,
    table_markdown,
)
from .report import write_report

__all__ = [
    "EvaluationResult",
    "MethodComparison",
    "compare_methods",
    "display_label",
    "evaluate_sets",
    "landmark_rmse",
    "load_landmark_folder",
    "table_markdown",
    "write_report",
]
