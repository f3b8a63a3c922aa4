"""The ``morphvq`` command line: thin argument parsing over :mod:`morphvq.workflow`.

Errors the package raises on purpose (bad files, bad options) print one line and exit 2;
anything else is a bug and keeps its traceback.
"""

from __future__ import annotations

import argparse
import logging
import sys
from pathlib import Path

from .. import __version__
from ..config import DEFAULT_TARGET_VERTICES
from ..errors import MorphvqError

__all__ = ["main", "build_parser"]


CONFIG_VERBS = ("prepare", "train", "landmark", "correspond", "semilandmarks", "run")

EXIT_CODES = (
    "exit codes: 0 everything done; 1 done, but some specimens failed or were skipped (listed "
    "on stderr and in the report); 2 usage, configuration or input error (nothing written); "
    "130 interrupted (re-run the same command to resume)"
)


def build_parser() -> argparse.ArgumentParser:
    parser = argparse.ArgumentParser(
        prog="morphvq",
        description="Automatic anatomical landmarks on 3D meshes by unsupervised deep functional maps.",
        epilog=EXIT_CODES,
    )
    parser.add_argument("--version", action="version", version=f"morphvq {__version__}")
    parser.add_argument("-v", "--verbose", action="count", default=0, help="more log output")
    parser.add_argument("-q", "--quiet", action="store_true", help="warnings and errors only")
    parser.add_argument(
        "--json",
        action="store_true",
        help="print a machine-readable summary (one JSON object) on stdout; messages go to stderr",
    )
    sub = parser.add_subparsers(dest="command", required=True, metavar="COMMAND")
    # -v / -q work before or after the verb: every sub-command inherits them.
    common = argparse.ArgumentParser(add_help=False)
    common.add_argument(
        "-v", "--verbose", action="count", default=argparse.SUPPRESS, help="more log output"
    )
    common.add_argument(
        "-q",
        "--quiet",
        action="store_true",
        default=argparse.SUPPRESS,
        help="warnings and errors only, no progress bars",
    )
    common.add_argument(
        "--json",
        action="store_true",
        default=argparse.SUPPRESS,
        help="print a machine-readable summary (one JSON object) on stdout",
    )
    # Where per-specimen work runs: one convention on every verb that does such work.
    scale = argparse.ArgumentParser(add_help=False)
    scale.add_argument(
        "--jobs",
        type=int,
        default=-1,
        help="worker processes (scikit-learn's convention: -1 all available cores, counting "
        "CPU affinity and cgroup/Slurm limits; -2 all but one; 1 this process only)",
    )
    scale.add_argument(
        "--cluster",
        default=None,
        metavar="ADDRESS",
        help="run on Dask distributed (pip install 'morphvq[dask]'): a scheduler address "
        "(tcp://host:8786), a scheduler JSON file, or 'local' for a LocalCluster of --jobs "
        "workers here; folders must be visible to every worker",
    )
    from ..io.meshes import MESH_FORMATS

    # Options that mean the same on every verb that takes them.
    seeded = argparse.ArgumentParser(add_help=False)
    seeded.add_argument(
        "--seed", type=int, default=None, help="random seed (default 0: runs are reproducible)"
    )
    device = argparse.ArgumentParser(add_help=False)
    device.add_argument(
        "--device",
        choices=("auto", "cpu", "cuda"),
        default=None,
        help="where the network runs (default auto: CUDA when present)",
    )
    ids = argparse.ArgumentParser(add_help=False)
    ids.add_argument(
        "--id-pattern",
        default=None,
        metavar="REGEX",
        help="regular expression whose group 'id' (or first group) is the specimen id in file "
        "names (default: the name without extension and suffixes such as _Model, _LM)",
    )
    add_parser = sub.add_parser

    def add_verb(name: str, scales: bool = False, options=(), **kwargs):
        parents = [common, scale] if scales else [common]
        return add_parser(name, parents=[*parents, *options], epilog=EXIT_CODES, **kwargs)

    sub.add_parser = add_verb  # type: ignore[method-assign]

    def config_option(p, what: str) -> None:
        p.add_argument(
            "--config",
            type=Path,
            default=None,
            help=f"YAML with {what} (`morphvq config {p.prog.split()[-1]}` prints the "
            "defaults); command-line options override it",
        )

    def model_or_wks(p) -> None:
        source = p.add_mutually_exclusive_group(required=True)
        source.add_argument("--model", type=Path, help="trained model (.pt, `morphvq train`)")
        source.add_argument(
            "--descriptors", choices=("wks",), help="untrained baseline descriptors (no model)"
        )

    def templates_option(p) -> None:
        p.add_argument(
            "--templates",
            type=Path,
            required=True,
            help="folder of template landmark files (.fcsv, .mrk.json), named like their meshes",
        )

    work_help = "work directory made by `morphvq prepare`"
    vertices_help = (
        f"decimate larger meshes to about this many vertices (default {DEFAULT_TARGET_VERTICES}; "
        "0 keeps the full resolution)"
    )

    p = sub.add_parser(
        "prepare",
        scales=True,
        options=[ids],
        help="check, repair, decimate meshes and precompute operators",
    )
    p.add_argument("mesh_dir", type=Path, help=f"folder of meshes ({' '.join(MESH_FORMATS)})")
    p.add_argument("--work", type=Path, required=True, help="work directory to create or resume")
    p.add_argument(
        "--vertices", type=_non_negative_int, default=DEFAULT_TARGET_VERTICES, help=vertices_help
    )
    p.add_argument(
        "--repair-manifold",
        action="store_true",
        help="full repair with pymeshfix (optional GPL extra: pip install 'morphvq[repair]')",
    )
    config_option(p, "ShapeSettings fields")

    p = sub.add_parser(
        "train", options=[seeded, device], help="unsupervised training of the feature network"
    )
    p.add_argument("work_dir", type=Path, help=work_help)
    p.add_argument("--model", type=Path, required=True, help="where to write the model (.pt)")
    p.add_argument(
        "--epochs", type=_positive_int, default=None, help="passes over the shapes (default 3)"
    )
    p.add_argument("--resume", action="store_true", help="continue from --model's checkpoint")
    config_option(p, "TrainConfig fields")
    p.add_argument(
        "--specimens", nargs="*", default=None, help="train on these ids only (default: all)"
    )

    p = sub.add_parser(
        "landmark",
        scales=True,
        options=[ids, seeded, device],
        help="place landmarks on every specimen from templates",
    )
    p.add_argument("work_dir", type=Path, help=work_help)
    model_or_wks(p)
    templates_option(p)
    p.add_argument("--out", type=Path, required=True, help="output folder (created or resumed)")
    p.add_argument("--targets", nargs="*", default=None, help="ids to landmark (default: all)")
    config_option(p, "LandmarkConfig fields")
    from ..matching.combine import COMBINERS
    from ..matching.transfer import TRANSFERS

    p.add_argument(
        "--transfer",
        choices=TRANSFERS.choices(),
        default=None,
        help=f"how landmarks follow the map (default local_icp): {TRANSFERS.describe()}",
    )
    p.add_argument(
        "--combine",
        choices=COMBINERS.choices(),
        default=None,
        help=f"how template estimates are combined (default median): {COMBINERS.describe()}",
    )
    p.add_argument(
        "--n-templates",
        type=_non_negative_int,
        default=None,
        help="keep this many least distorted maps per target (0: all templates)",
    )

    p = sub.add_parser(
        "correspond",
        scales=True,
        options=[seeded, device],
        help="export dense point-to-point maps between specimens",
    )
    p.add_argument("work_dir", type=Path, help=work_help)
    model_or_wks(p)
    p.add_argument("--reference", required=True, help="specimen id every map points into")
    p.add_argument("--out", type=Path, required=True, help="output folder (<target>.npz)")
    p.add_argument("--targets", nargs="*", default=None, help="ids to map (default: all)")
    config_option(p, "LandmarkConfig fields (the spectral ones apply)")

    p = sub.add_parser("evaluate", help="compare landmarks with ground truth; write a report")
    p.add_argument(
        "out_dir",
        type=Path,
        help="a `morphvq landmark --out` folder (its mrk/), or any folder of landmark files",
    )
    p.add_argument("--truth", type=Path, required=True, help="folder of ground-truth landmarks")
    p.add_argument("--compare", type=Path, default=None, help="another method's landmark folder")
    p.add_argument(
        "--compare-name", default="MALPACA", help="name of --compare in tables (default MALPACA)"
    )
    p.add_argument("--report", type=Path, required=True, help="folder for the HTML report")
    p.add_argument("--work", type=Path, default=None, help="work dir, for pictures on the meshes")

    p = sub.add_parser(
        "run",
        scales=True,
        options=[ids, seeded, device],
        help="prepare, train, landmark and evaluate in one go",
    )
    p.add_argument("mesh_dir", type=Path, help=f"folder of meshes ({' '.join(MESH_FORMATS)})")
    templates_option(p)
    p.add_argument(
        "--out", type=Path, required=True, help="output folder (landmarks, work/, report/)"
    )
    p.add_argument("--truth", type=Path, default=None, help="ground truth for the report")
    p.add_argument(
        "--compare", type=Path, default=None, help="another method's landmarks, for the report"
    )
    p.add_argument(
        "--vertices", type=_non_negative_int, default=DEFAULT_TARGET_VERTICES, help=vertices_help
    )
    p.add_argument("--epochs", type=_positive_int, default=None, help="training epochs (default 3)")
    p.add_argument(
        "--descriptors",
        choices=("wks", "learned"),
        default="learned",
        help="learned: train the network first (default); wks: untrained baseline, no training",
    )
    config_option(p, "prepare:, train: and landmark: sections")

    from .shape_commands import add_shape_space_parser

    add_shape_space_parser(sub)

    p = sub.add_parser("config", help="print a verb's default settings as YAML (for --config)")
    p.add_argument("verb", choices=CONFIG_VERBS, help="whose settings")

    p = sub.add_parser("demo", help="the whole pipeline on generated synthetic specimens")
    p.add_argument(
        "--out",
        type=Path,
        default=Path("morphvq-demo"),
        help="output folder (default morphvq-demo)",
    )
    p.add_argument(
        "--specimens", type=_positive_int, default=12, help="synthetic specimens (default 12)"
    )
    p.add_argument(
        "--vertices", type=_positive_int, default=2000, help="vertices per specimen (default 2000)"
    )
    p.add_argument("--epochs", type=_positive_int, default=None, help="training epochs (default 3)")
    p.add_argument("--seed", type=int, default=0, help="random seed of the specimens (default 0)")

    p = sub.add_parser("mesh-from-labels", help="surface mesh (mm, LPS) from a CT label volume")
    p.add_argument("volume", type=Path, help="label volume (NIfTI or another format nibabel reads)")
    p.add_argument("--out", type=Path, required=True, help="mesh file to write (.ply, .obj ...)")
    p.add_argument("--label", type=int, default=None, help="label value (default: any non-zero)")
    p.add_argument(
        "--vertices", type=int, default=12000, help="vertices of the mesh (default 12000)"
    )
    p.add_argument(
        "--spacing", type=float, nargs=3, default=None, help="override voxel spacing (mm)"
    )
    p.add_argument(
        "--scale",
        type=float,
        default=None,
        help="multiply header coordinates (origin included) by this, e.g. 0.036 for the mandibles",
    )
    p.add_argument("--origin", type=float, nargs=3, default=None, help="override origin (LPS mm)")
    p.add_argument(
        "--direction",
        type=float,
        nargs=9,
        default=None,
        help="override direction matrix (row-major)",
    )
    p.add_argument("--smoothing", type=int, default=10, help="Taubin smoothing iterations")
    return parser


def _non_negative_int(text: str) -> int:
    value = int(text)
    if value < 0:
        raise argparse.ArgumentTypeError(f"must be 0 or more, got {value}")
    return value


def _positive_int(text: str) -> int:
    value = int(text)
    if value < 1:
        raise argparse.ArgumentTypeError(f"must be 1 or more, got {value}")
    return value


def _configure_logging(verbose: int, quiet: bool) -> None:
    level = logging.WARNING if quiet else logging.DEBUG if verbose > 1 else logging.INFO
    logging.basicConfig(level=level, format="%(levelname)s %(name)s: %(message)s")
    if verbose < 2:
        for noisy in ("trimesh", "matplotlib", "PIL"):
            logging.getLogger(noisy).setLevel(logging.WARNING)


def main(argv: list[str] | None = None) -> int:
    parser = build_parser()
    args = parser.parse_args(argv)
    _configure_logging(args.verbose, args.quiet)
    from . import commands

    handler = getattr(commands, "cmd_" + args.command.replace("-", "_"))
    commands.start_summary(args.json)
    error = None
    try:
        if getattr(args, "jobs", None) is not None:
            from ..executor import resolve_jobs

            resolve_jobs(args.jobs)  # a bad --jobs is a usage error before any work
        code = int(handler(args) or 0)
    except MorphvqError as exc:
        error, code = str(exc), 2
        print(f"morphvq {args.command}: error: {exc}", file=sys.stderr)
    except BrokenPipeError:
        # The reader of stdout went away (`morphvq config run | head`): nothing left to say.
        import os

        os.dup2(os.open(os.devnull, os.O_WRONLY), sys.stdout.fileno())
        return 0
    except KeyboardInterrupt:
        error, code = "interrupted", 130
        print(
            f"morphvq {args.command}: interrupted; re-run the same command to resume",
            file=sys.stderr,
        )
    if args.json:
        commands.print_summary(args.command, code, error)
    return code


if __name__ == "__main__":
    sys.exit(main())
