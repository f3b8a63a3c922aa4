"""Sub-commands on landmark configurations: ``shape-space`` and ``semilandmarks``.

Parsers and handlers live together here; `add_shape_space_parser` registers both verbs.
"""

from __future__ import annotations

import argparse
from pathlib import Path

__all__ = ["add_shape_space_parser", "cmd_semilandmarks", "cmd_shape_space"]


def add_shape_space_parser(sub) -> argparse.ArgumentParser:
    """Register ``shape-space OUT --report DIR`` and ``semilandmarks`` on the subparsers."""
    p = sub.add_parser(
        "shape-space",
        help="GPA + PCA of a landmark folder: PC scores, sizes, outliers, pictures (R-readable CSV)",
    )
    p.add_argument(
        "out_dir",
        type=Path,
        help="a `morphvq landmark --out` folder (its mrk/), or any folder of landmark files",
    )
    p.add_argument("--report", type=Path, required=True, help="folder for tables and pictures")
    p.add_argument("--components", type=int, default=None, help="keep this many PCs (default: all)")
    p.add_argument(
        "--outlier-z",
        type=float,
        default=None,
        help="flag Procrustes distances with a robust z above this (default 3.5)",
    )
    _add_semilandmarks_parser(sub)
    return p


def _add_semilandmarks_parser(sub) -> argparse.ArgumentParser:
    p = sub.add_parser(
        "semilandmarks",
        scales=True,
        help="evenly spaced points on a reference, carried to every specimen's surface",
    )
    p.add_argument("work_dir", type=Path, help="work directory made by `morphvq prepare`")
    source = p.add_mutually_exclusive_group(required=True)
    source.add_argument("--model", type=Path, help="trained model (.pt)")
    source.add_argument("--descriptors", choices=("wks",), help="untrained baseline descriptors")
    p.add_argument(
        "--reference",
        nargs="+",
        required=True,
        help="specimen id(s): points are sampled on the first; several combine like templates "
        "(robust per-point median, with a per-point spread)",
    )
    p.add_argument(
        "--out", type=Path, required=True, help="output folder (mrk/, tables/, index.html)"
    )
    p.add_argument(
        "--points",
        type=int,
        default=None,
        help="semilandmarks per specimen (default 500; with --curve: resample each curve to this)",
    )
    p.add_argument(
        "--curve",
        type=Path,
        nargs="+",
        default=None,
        metavar="FILE",
        help="Slicer curve(s) (.mrk.json Curve/ClosedCurve, or point lists in order) on the "
        "first reference: curve semilandmarks, curve after curve in the order given, written "
        "with a geomorph curveslide.csv in which each curve slides on its own",
    )
    p.add_argument(
        "--pictures", type=int, default=4, help="specimens drawn in index.html (default 4)"
    )
    p.add_argument(
        "--fixed",
        type=Path,
        default=None,
        help="landmark folder (`morphvq landmark --out`) whose landmarks come first in each file",
    )
    p.add_argument("--targets", nargs="*", default=None, help="ids to carry to (default: all)")
    p.add_argument(
        "--config",
        type=Path,
        default=None,
        help="YAML with LandmarkConfig fields (`morphvq config semilandmarks` prints them)",
    )
    p.add_argument(
        "--seed", type=int, default=None, help="random seed (default 0: runs are reproducible)"
    )
    p.add_argument(
        "--device",
        choices=("auto", "cpu", "cuda"),
        default=None,
        help="where the network runs (default auto: CUDA when present)",
    )
    return p


def cmd_semilandmarks(args: argparse.Namespace) -> int:
    from ..config import LandmarkConfig
    from ..workflow.semilandmarks import semilandmark_workdir
    from .commands import _config, _executor

    config = _config(LandmarkConfig, args.config, random_state=args.seed)
    with _executor(args) as executor:
        summary = semilandmark_workdir(
            args.work_dir,
            args.reference,
            args.out,
            n_points=args.points,
            curve=args.curve,
            n_pictures=args.pictures,
            model_path=args.model,
            targets=args.targets,
            fixed_dir=args.fixed,
            config=config,
            device=args.device or "auto",
            executor=executor,
        )
    from .commands import _result, _say

    reused = f", {len(summary.reused)} reused from a previous run" if summary.reused else ""
    _say(
        f"{len(summary.reference_vertices)} semilandmarks on {len(summary.specimens)} specimens "
        f"({summary.seconds_per_specimen:.2f} s per specimen{reused})"
    )
    _say(f"landmarks: {summary.out_dir / 'mrk'}, tables: {summary.out_dir / 'tables'}")
    _say(f"report: {summary.report_html}")
    _result(
        out_dir=summary.out_dir,
        report=summary.report_html,
        references=list(summary.references),
        n_points=len(summary.reference_vertices),
        specimens=list(summary.specimens),
        seconds_per_specimen=summary.seconds_per_specimen,
        reused=list(summary.reused),
    )
    return 0


def cmd_shape_space(args: argparse.Namespace) -> int:
    from ..workflow.shape_space import OUTLIER_Z, shape_space_folder

    summary = shape_space_folder(
        args.out_dir,
        args.report,
        n_components=args.components,
        outlier_z=OUTLIER_Z if args.outlier_z is None else args.outlier_z,
    )
    from .commands import _result, _say

    ratio = summary.pca.variance_ratio
    _say(
        f"shape space of {len(summary.distances)} specimens: PC1 {100 * ratio[0]:.1f}%"
        + (f", PC2 {100 * ratio[1]:.1f}%" if len(ratio) > 1 else "")
    )
    flagged = [n for n, bad in zip(summary.fit.names, summary.flagged, strict=True) if bad]
    for name in flagged:
        _say(f"flagged (far from the mean shape, check its landmarks): {name}")
    _say(f"report: {summary.report_html}")
    _result(
        report=summary.report_html,
        variance_explained=[float(v) for v in ratio],
        flagged=flagged,
    )
    return 0
