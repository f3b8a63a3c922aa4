"""Sub-commands on landmark configurations: ``shape-space`` (parser and handler together)."""

from __future__ import annotations

import argparse
from pathlib import Path

__all__ = ["add_shape_space_parser", "cmd_shape_space"]


def add_shape_space_parser(sub) -> argparse.ArgumentParser:
    """Register ``morphvq shape-space OUT --report DIR`` on the verbs' subparsers."""
    p = sub.add_parser(
        "shape-space",
        help="GPA + PCA of a landmark folder: PC scores, sizes, outliers, pictures (R-readable CSV)",
    )
    p.add_argument("out_dir", type=Path, help="folder of landmark files (`morphvq landmark --out`)")
    p.add_argument("--report", type=Path, required=True, help="folder for tables and pictures")
    p.add_argument("--components", type=int, default=None, help="keep this many PCs (default: all)")
    p.add_argument(
        "--outlier-z",
        type=float,
        default=None,
        help="flag Procrustes distances with a robust z above this (default 3.5)",
    )
    return p


def cmd_shape_space(args: argparse.Namespace) -> int:
    from ..workflow.shape_space import OUTLIER_Z, shape_space_folder

    summary = shape_space_folder(
        args.out_dir,
        args.report,
        n_components=args.components,
        outlier_z=OUTLIER_Z if args.outlier_z is None else args.outlier_z,
    )
    ratio = summary.pca.variance_ratio
    print(
        f"shape space of {len(summary.distances)} specimens: PC1 {100 * ratio[0]:.1f}%"
        + (f", PC2 {100 * ratio[1]:.1f}%" if len(ratio) > 1 else "")
    )
    for name, bad in zip(summary.fit.names, summary.flagged, strict=True):
        if bad:
            print(f"flagged (far from the mean shape, check its landmarks): {name}")
    print(f"report: {summary.report_html}")
    return 0
