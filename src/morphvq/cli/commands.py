"""One handler per sub-command; each parses nothing, calls the workflow, prints where outputs are."""

from __future__ import annotations

import argparse
import logging
import sys
from contextlib import contextmanager

from ..config import (
    LandmarkConfig,
    RunConfig,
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

    quiet = logging.getLogger("morphvq").getEffectiveLevel() > logging.INFO
    with tqdm(
        total=total, desc=description, unit="step", file=sys.stderr, leave=False, disable=quiet
    ) as bar:
        yield bar


_SUMMARY: dict = {"json": False, "fields": {}}


def start_summary(as_json: bool) -> None:
    """Begin a command: with ``--json``, human messages go to stderr and stdout gets JSON."""
    _SUMMARY["json"] = as_json
    _SUMMARY["fields"] = {}


def _result(**fields) -> None:
    """Record fields of the machine-readable summary (``--json``)."""
    _SUMMARY["fields"].update(fields)


def print_summary(command: str, exit_code: int, error: str | None) -> None:
    import json

    payload = {"command": command, "exit_code": exit_code, "error": error, **_SUMMARY["fields"]}
    print(json.dumps(payload, indent=1, default=str))


def _say(message: str) -> None:
    print(message, file=sys.stderr if _SUMMARY["json"] else sys.stdout)


def _executor(args: argparse.Namespace):
    """The executor of ``--jobs`` / ``--cluster`` (closed by the caller's ``with``)."""
    from ..executor import make_executor

    executor = make_executor(args.jobs, args.cluster)
    if args.cluster:
        logger.info("running on %s", executor.describe())
    return executor


def cmd_prepare(args: argparse.Namespace) -> int:
    from ..io.specimens import find_meshes
    from ..workflow.prepare import prepare_folder

    settings = _config(ShapeSettings, args.config)
    listing = logging.getLogger("morphvq.io.specimens")
    listing.disabled = True  # prepare_folder names every skipped file; say it once, not twice
    try:
        n_meshes = len(find_meshes(args.mesh_dir, pattern=args.id_pattern))
    finally:
        listing.disabled = False
    with _bar(n_meshes, "prepare") as bar, _executor(args) as executor:
        summary = prepare_folder(
            args.mesh_dir,
            args.work,
            target_vertices=args.vertices or None,
            settings=settings,
            id_pattern=args.id_pattern,
            repair_manifold=args.repair_manifold,
            executor=executor,
            progress=lambda status, specimen: bar.update(1),
        )
    ok = len(summary.prepared) + len(summary.reused) - len(summary.failed)
    _say(f"prepared {ok} specimens in {summary.work_dir} ({len(summary.reused)} reused)")
    for specimen, error in sorted(summary.failed.items()):
        _say(f"  FAILED {specimen}: {error}")
    for specimen in summary.removed:
        _say(f"  removed {specimen}: its mesh is no longer in {args.mesh_dir}")
    _say(f"report: {summary.work_dir / 'prepare_report.csv'}")
    _result(
        work_dir=summary.work_dir,
        prepared=list(summary.prepared),
        reused=list(summary.reused),
        failed=summary.failed,
        removed=list(summary.removed),
        report=summary.work_dir / "prepare_report.csv",
    )
    return 1 if summary.failed else 0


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


def _config(cls, path, base=None, **overrides):
    """A config from a YAML file (else ``base``, else defaults), command-line values on top."""
    config = load_yaml_config(cls, path) if path else base if base is not None else cls()
    overrides = {key: value for key, value in overrides.items() if value is not None}
    if not overrides:
        return config
    return config_from_dict(cls, {**config_to_dict(config), **overrides}, "command line")


def _train_config(args: argparse.Namespace) -> TrainConfig:
    return _config(
        TrainConfig,
        getattr(args, "config", None),
        epochs=getattr(args, "epochs", None),
        random_state=getattr(args, "seed", None),
        device=getattr(args, "device", None),
    )


def _landmark_config(args: argparse.Namespace) -> LandmarkConfig:
    return _config(
        LandmarkConfig,
        getattr(args, "config", None),
        transfer=getattr(args, "transfer", None),
        combine=getattr(args, "combine", None),
        n_templates=getattr(args, "n_templates", None),
        random_state=getattr(args, "seed", None),
    )


def cmd_train(args: argparse.Namespace) -> int:
    from ..workflow.train import train_workdir, training_log_path

    config = _train_config(args)
    bar_state: dict = {}

    def progress(update) -> None:
        bar = bar_state.get("bar")
        if bar is None:
            from tqdm.auto import tqdm

            bar = bar_state["bar"] = tqdm(
                total=update.total_steps, desc="train", unit="step", file=sys.stderr
            )
            bar.update(update.step - 1)
        bar.update(1)
        bar.set_postfix(epoch=f"{update.epoch + 1}/{update.epochs}", loss=f"{update.loss:.4f}")

    try:
        result = train_workdir(
            args.work_dir,
            args.model,
            config,
            specimens=args.specimens,
            resume=args.resume,
            progress=progress,
        )
    finally:
        if "bar" in bar_state:
            bar_state["bar"].close()
    _say(
        f"trained {result.epochs} epochs ({result.steps} steps) in {result.seconds / 60:.1f} min "
        f"on {result.device}; final loss {result.final_loss:.4f}"
    )
    _say(f"model: {result.model_path}")
    _say(f"training log: {training_log_path(args.model)}")
    _result(
        model=result.model_path,
        epochs=result.epochs,
        steps=result.steps,
        final_loss=result.final_loss,
        seconds=result.seconds,
        device=result.device,
        best_validation_loss=result.best_validation_loss,
        best_epoch=result.best_epoch,
    )
    return 0


def cmd_evaluate(args: argparse.Namespace) -> int:
    from ..workflow.evaluate import evaluate_folder

    mesh_dir = None
    if args.work is not None:
        mesh_dir = args.work / "meshes"
    summary = evaluate_folder(
        args.out_dir,
        args.truth,
        args.report,
        compare_dir=args.compare,
        compare_name=args.compare_name,
        mesh_dir=mesh_dir,
    )
    for name, result in summary.results.items():
        _say(f"{name}: mean RMSE {result.mean_mm:.4f} mm over {result.n_specimens} specimens")
    _say(f"report: {summary.report_html}")
    _result(
        report=summary.report_html,
        mean_rmse_mm={name: result.mean_mm for name, result in summary.results.items()},
    )
    return 0


def cmd_landmark(args: argparse.Namespace) -> int:
    from ..workflow.landmark import landmark_workdir

    with _executor(args) as executor:
        summary = landmark_workdir(
            args.work_dir,
            args.templates,
            args.out,
            model_path=args.model,
            config=_landmark_config(args),
            targets=args.targets,
            id_pattern=args.id_pattern,
            device=args.device or "auto",
            executor=executor,
        )
    _print_landmark_summary(summary)
    return 1 if summary.skipped else 0


def _print_landmark_summary(summary) -> None:
    seconds = summary.seconds
    reused = f", {len(summary.reused)} reused from a previous run" if summary.reused else ""
    _say(
        f"landmarked {len(summary.targets)} specimens from {len(summary.templates)} templates "
        f"({int(seconds['n_pairs'])} pairs{reused}) in {seconds['total_seconds']:.1f} s"
    )
    for specimen, reason in sorted(summary.skipped.items()):
        print(f"  SKIPPED {specimen}: {reason}", file=sys.stderr)
    if summary.unpaired_templates:
        _say(
            f"  templates without a prepared mesh (ignored): {', '.join(summary.unpaired_templates)}"
        )
    if summary.flagged_specimens:
        _say(f"  FLAGGED specimens (abnormal spread): {', '.join(summary.flagged_specimens)}")
    for sid, labels in summary.flagged_landmarks.items():
        _say(f"  flagged {sid}: landmarks {', '.join(labels)}")
    for sid, labels in summary.suspicious_templates.items():
        _say(
            f"  SUSPICIOUS template {sid}: landmarks {', '.join(labels)} disagree with the consensus"
        )
    _say(
        f"outputs: {summary.out_dir} (mrk/<id>.mrk.json, fcsv/<id>.fcsv, tables/landmarks.csv, "
        ".tps and _morphologika.txt, flags.json, run.json)"
    )
    _result(
        out_dir=summary.out_dir,
        targets=list(summary.targets),
        templates=list(summary.templates),
        reused=list(summary.reused),
        skipped=summary.skipped,
        flagged_specimens=list(summary.flagged_specimens),
        flagged_landmarks=summary.flagged_landmarks,
        suspicious_templates=summary.suspicious_templates,
        seconds=summary.seconds,
    )


def cmd_correspond(args: argparse.Namespace) -> int:
    from ..workflow.correspond import correspond_workdir

    with _executor(args) as executor:
        out = correspond_workdir(
            args.work_dir,
            args.reference,
            args.out,
            model_path=args.model,
            targets=args.targets,
            config=_landmark_config(args),
            device=args.device or "auto",
            executor=executor,
        )
    _say(f"dense maps into {args.reference}: {out} (<target>.npz, index.json)")
    _result(out_dir=out, reference=args.reference)
    return 0


def cmd_run(args: argparse.Namespace) -> int:
    from ..workflow.run import run_pipeline

    config = _config(RunConfig, args.config)
    seeds = {} if args.seed is None else {"random_state": args.seed}
    with _executor(args) as executor:
        summary = run_pipeline(
            args.mesh_dir,
            args.templates,
            args.out,
            truth_dir=args.truth,
            compare_dir=args.compare,
            target_vertices=args.vertices or None,
            epochs=args.epochs,
            learned=args.descriptors == "learned",
            settings=config.prepare,
            train_config=_config(TrainConfig, None, **seeds, base=config.train),
            landmark_config=_config(LandmarkConfig, None, **seeds, base=config.landmark),
            id_pattern=args.id_pattern,
            device=args.device,
            executor=executor,
            progress=_say,
        )
    _print_landmark_summary(summary.landmarks)
    if summary.report_html:
        _say(f"report: {summary.report_html}")
    _result(model=summary.model_path, report=summary.report_html)
    return 1 if summary.landmarks.skipped else 0


def cmd_config(args: argparse.Namespace) -> int:
    import yaml

    cls = {
        "prepare": ShapeSettings,
        "train": TrainConfig,
        "landmark": LandmarkConfig,
        "correspond": LandmarkConfig,
        "semilandmarks": LandmarkConfig,
        "run": RunConfig,
    }[args.verb]
    _say(f"# default {cls.__name__} for `morphvq {args.verb} --config FILE`")
    _say(yaml.safe_dump(config_to_dict(cls()), sort_keys=False).rstrip())
    return 0


def cmd_demo(args: argparse.Namespace) -> int:
    from ..workflow.demo import run_demo

    summary = run_demo(
        args.out,
        n_specimens=args.specimens,
        n_vertices=args.vertices,
        epochs=args.epochs,
        random_state=args.seed,
        progress=_say,
    )
    _say(
        f"demo finished in {summary.seconds / 60:.1f} min: mean RMSE {summary.mean_rmse_mm:.4f} mm "
        f"(untrained WKS baseline {summary.baseline_mean_rmse_mm:.4f} mm)"
    )
    _say(f"landmarks: {summary.out_dir / 'landmarks' / 'mrk'}")
    _say(f"model: {summary.model_path}")
    _say(f"report: {summary.report_html}")
    _result(
        out_dir=summary.out_dir,
        mean_rmse_mm=summary.mean_rmse_mm,
        baseline_mean_rmse_mm=summary.baseline_mean_rmse_mm,
        report=summary.report_html,
        seconds=summary.seconds,
    )
    return 0


from .shape_commands import cmd_semilandmarks, cmd_shape_space  # noqa: E402,F401
