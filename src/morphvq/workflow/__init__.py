"""End-to-end workflows over a work directory: prepare, train, landmark, evaluate, run, demo.

Each command of the CLI is one function here, so a script can do what the CLI does::

    from morphvq.workflow import prepare_folder, train_workdir, landmark_workdir
    prepare_folder("meshes/", "work/")
    train_workdir("work/", "model.pt")
    landmark_workdir("work/", "landmarks/", "out/", model_path="model.pt")
"""

from .correspond import correspond_workdir
from .demo import run_demo
from .evaluate import evaluate_folder, load_predictions
from .landmark import landmark_workdir, load_templates
from .prepare import prepare_folder
from .run import run_pipeline
from .train import train_workdir
from .workdir import SpecimenRecord, WorkDir

__all__ = [
    "SpecimenRecord",
    "WorkDir",
    "correspond_workdir",
    "evaluate_folder",
    "landmark_workdir",
    "load_predictions",
    "load_templates",
    "prepare_folder",
    "run_demo",
    "run_pipeline",
    "train_workdir",
]
