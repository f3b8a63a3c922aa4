"""``morphvq run``: prepare, train, landmark and evaluate in one command (resumable)."""

from __future__ import annotations

from dataclasses import dataclass
from pathlib import Path

from ..config import (
    LandmarkConfig,
    ShapeSettings,
    TrainConfig,
    config_from_dict,
    config_to_dict,
)
from ..errors import ConfigError
from ..executor import Executor
from ..io.specimens import find_landmark_files
from .evaluate import evaluate_folder
from .landmark import LandmarkSummary, landmark_workdir
from .prepare import prepare_folder
from .train import train_workdir

__all__ = ["RunSummary", "run_pipeline"]


@dataclass(frozen=True)
class RunSummary:
    out_dir: Path
    landmarks: LandmarkSummary
    model_path: Path | None
    report_html: Path | None


def run_pipeline(
    mesh_dir: str | Path,
    templates_dir: str | Path,
    out_dir: str | Path,
    *,
    truth_dir: str | Path | None = None,
    compare_dir: str | Path | None = None,
    target_vertices: int | None = None,
    epochs: int | None = None,
    learned: bool = True,
    settings: ShapeSettings = ShapeSettings(),
    train_config: TrainConfig = TrainConfig(),
    landmark_config: LandmarkConfig = LandmarkConfig(),
    id_pattern: str | None = None,
    device: str | None = None,
    executor: Executor | None = None,
    progress=None,
) -> RunSummary:
    """The whole pipeline; ``OUT/`` gets the landmarks, ``OUT/work``, ``OUT/model.pt``, ``OUT/report``.

    Without ``truth_dir`` the report scores the templates' leave-one-out predictions against
    the templates themselves: the error to expect on the unlabelled specimens.
    Re-running the same command resumes: prepared meshes, cached operators and a finished
    or partly trained model are reused. ``device`` (None: ``train_config.device``) is where
    the network trains and computes descriptors.
    """
    say = progress or (lambda message: None)
    out_dir = Path(out_dir)
    work = out_dir / "work"
    # Inputs checked before minutes of preparing and training, not after.
    for folder, what in (
        (templates_dir, "--templates"),
        (truth_dir, "--truth"),
        (compare_dir, "--compare"),
    ):
        if folder is not None and not Path(folder).is_dir():
            raise ConfigError(f"{folder}: the {what} folder does not exist")
    if learned:
        from ..io.specimens import find_meshes

        needed = max(2, train_config.batch_shapes + train_config.validation_shapes)
        found = len(find_meshes(mesh_dir, pattern=id_pattern))
        if found < needed:
            raise ConfigError(
                f"{mesh_dir}: {found} meshes, but training needs at least {needed} "
                f"(TrainConfig.batch_shapes={train_config.batch_shapes}); add specimens or "
                "use --descriptors wks"
            )
    if not find_landmark_files(templates_dir, pattern=id_pattern):
        raise ConfigError(f"{templates_dir}: no landmark files (.fcsv, .mrk.json) for --templates")
    say(f"prepare {mesh_dir} -> {work}")
    prepare_folder(
        mesh_dir,
        work,
        target_vertices=target_vertices,
        settings=settings,
        id_pattern=id_pattern,
        executor=executor,
    )
    overrides = {"epochs": epochs, "device": device}
    overrides = {key: value for key, value in overrides.items() if value is not None}
    if overrides:
        train_config = config_from_dict(TrainConfig, {**config_to_dict(train_config), **overrides})
    model = None
    if learned:
        model = out_dir / "model.pt"
        say(f"train -> {model}")
        train_workdir(work, model, train_config, resume=model.exists())
    say(f"landmark -> {out_dir}")
    landmarks = landmark_workdir(
        work,
        templates_dir,
        out_dir,
        model_path=model,
        config=landmark_config,
        id_pattern=id_pattern,
        device=train_config.device,
        executor=executor,
    )
    say("evaluate")
    summary = evaluate_folder(
        out_dir,
        truth_dir or templates_dir,
        out_dir / "report",
        compare_dir=compare_dir,
        mesh_dir=work / "meshes",
    )
    return RunSummary(out_dir, landmarks, model, summary.report_html)
