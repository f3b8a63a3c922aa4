"""One handler per sub-command; each parses nothing, calls the workflow, prints where outputs are."""

from __future__ import annotations

import argparse
import logging
import sys
from contextlib import contextmanager

from ..config import (
    LandmarkConfig,
    ShapeSettings,
    TrainConfig,
    config_from_dict,
    config_to_dict,
    load_yaml_config,
)

logger = logging.getLogger("morphvq")


@contextmanager
def _bar(total: int, description: str):
    """A tqdm progress bar on stderr (silent when stderr is not a terminal and CI is set)."""
    from tqdm.auto import tqdm

    with tqdm(total=total, desc=description, unit="step", file=sys.stderr, leave=False) as bar:
        yield bar


def _say(message: str) -> None:
    print(message)


def cmd_prepare(args: argparse.Namespace) -> int:
    from ..io.specimens import find_meshes
    from ..workflow.prepare import prepare_folder

    settings = load_yaml_config(ShapeSettings, args.config) if args.config else ShapeSettings()
    n_meshes = len(find_meshes(args.mesh_dir, pattern=args.id_pattern))
    with _bar(2 * n_meshes, "prepare") as bar:
        summary = prepare_folder(
            args.mesh_dir,
            args.work,
            target_vertices=args.vertices,
            settings=settings,
            id_pattern=args.id_pattern,
            repair_manifold=args.repair_manifold,
            n_jobs=args.jobs,
            progress=lambda stage, specimen: bar.update(2 if stage == "reuse" else 1),
        )
    ok = len(summary.prepared) + len(summary.reused) - len(summary.failed)
    _say(f"prepared {ok} specimens in {summary.work_dir} ({len(summary.reused)} reused)")
    for specimen, error in sorted(summary.failed.items()):
        _say(f"  FAILED {specimen}: {error}")
    _say(f"report: {summary.work_dir / 'prepare_report.csv'}")
    return 1 if summary.failed and ok == 0 else 0


def cmd_mesh_from_labels(args: argparse.Namespace) -> int:
    import numpy as np

    from ..geometry.from_labels import mesh_from_labels
    from ..io.meshes import write_mesh
    from ..io.volumes import read_label_volume

    direction = None if args.direction is None else np.reshape(args.direction, (3, 3))
    volume = read_label_volume(
        args.volume, spacing=args.spacing, origin=args.origin, direction=direction, scale=args.scale
    )
    vertices, faces = mesh_from_labels(
        volume.labels,
        volume.affine_lps,
        label=args.label,
        target_vertices=args.vertices,
        smoothing_iterations=args.smoothing,
        source=str(args.volume),
    )
    write_mesh(args.out, vertices, faces)
    _say(f"wrote {args.out}: {len(vertices)} vertices, {len(faces)} faces (mm, LPS)")
    return 0


def _train_config(args: argparse.Namespace) -> TrainConfig:
    config = (
        load_yaml_config(TrainConfig, args.config)
        if getattr(args, "config", None)
        else TrainConfig()
    )
    overrides = {}
    if getattr(args, "epochs", None):
        overrides["epochs"] = args.epochs
    if getattr(args, "seed", None) is not None:
        overrides["random_state"] = args.seed
    if getattr(args, "device", None):
        overrides["device"] = args.device
    if overrides:
        config = config_from_dict(TrainConfig, {**config_to_dict(config), **overrides})
    return config


def _landmark_config(args: argparse.Namespace) -> LandmarkConfig:
    config = (
        load_yaml_config(LandmarkConfig, args.config)
        if getattr(args, "config", None)
        else LandmarkConfig()
    )
    overrides = {}
    for name in ("transfer", "combine", "n_templates"):
        value = getattr(args, name, None)
        if value is not None:
            overrides[name] = value
    if overrides:
        config = config_from_dict(LandmarkConfig, {**config_to_dict(config), **overrides})
    return config
