"""``morphvq demo``: the whole pipeline on synthetic specimens with exactly known landmarks."""

from __future__ import annotations

import logging
import time
from dataclasses import dataclass
from pathlib import Path

from ..config import LandmarkConfig, TrainConfig, config_from_dict, config_to_dict
from ..geometry.synthetic import write_synthetic_dataset
from .evaluate import evaluate_folder
from .landmark import landmark_workdir
from .prepare import prepare_folder
from .train import train_workdir

__all__ = ["DemoSummary", "run_demo", "DEMO_TRAIN_CONFIG"]

logger = logging.getLogger(__name__)

# Small enough to train in about a minute on two CPU cores at 2,000 vertices.
DEMO_TRAIN_CONFIG = TrainConfig(epochs=3, n_soft_samples=1000)


@dataclass(frozen=True)
class DemoSummary:
    out_dir: Path
    report_html: Path
    model_path: Path
    mean_rmse_mm: float
    baseline_mean_rmse_mm: float
    seconds: float
    shape_space_html: Path | None = None


def run_demo(
    out_dir: str | Path = "morphvq-demo",
    *,
    n_specimens: int = 12,
    n_vertices: int = 2000,
    epochs: int | None = None,
    random_state: int = 0,
    landmark_config: LandmarkConfig | None = None,
    progress=None,
) -> DemoSummary:
    """Generate specimens, prepare, train, landmark leave-one-out, evaluate; return the report.

    The shape space of the learned predictions goes to ``report/shape_space/index.html``.
    The predictions are landmark output folders (:mod:`morphvq.workflow.layout`):
    ``landmarks/`` (learned) and ``landmarks_wks/`` (baseline), each with ``mrk/<id>.mrk.json``,
    ``fcsv/<id>.fcsv`` and ``tables/``.

    Both the trained model and the untrained WKS baseline landmark every specimen from all the
    others, and the report compares the two against the generator's exact landmarks.
    """
    started = time.perf_counter()
    out_dir = Path(out_dir)
    say = progress or (lambda message: logger.info("%s", message))
    say(f"generating {n_specimens} synthetic specimens ({n_vertices} vertices)")
    data = write_synthetic_dataset(
        out_dir / "data", n_specimens, n_vertices=n_vertices, random_state=random_state
    )
    work = out_dir / "work"
    say("preparing meshes and spectral operators")
    prepare_folder(data.mesh_dir, work)
    train_config = DEMO_TRAIN_CONFIG
    overrides = {"random_state": random_state}
    if epochs:
        overrides["epochs"] = epochs
    train_config = config_from_dict(TrainConfig, {**config_to_dict(train_config), **overrides})
    model = out_dir / "model.pt"
    say(f"training for {train_config.epochs} epochs")
    train_workdir(work, model, train_config, resume=model.exists())
    config = landmark_config or LandmarkConfig()
    say("landmarking every specimen from the others (learned descriptors and WKS baseline)")
    landmark_workdir(
        work, data.landmark_dir, out_dir / "landmarks", model_path=model, config=config
    )
    landmark_workdir(work, data.landmark_dir, out_dir / "landmarks_wks", config=config)
    say("evaluating against the known landmarks")
    summary = evaluate_folder(
        out_dir / "landmarks",
        data.landmark_dir,
        out_dir / "report",
        compare_dir=out_dir / "landmarks_wks",
        compare_name="untrained WKS",
        mesh_dir=work / "meshes",
    )
    # evaluate_folder also wrote the shape space (GPA + PCA) of the predictions.
    shape_space = out_dir / "report" / "shape_space" / "index.html"
    results = summary.results
    return DemoSummary(
        out_dir,
        summary.report_html,
        model,
        results["morphvq"].mean_mm,
        results["untrained WKS"].mean_mm,
        time.perf_counter() - started,
        shape_space if shape_space.exists() else None,
    )
