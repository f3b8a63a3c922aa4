"""Accuracy against the number of training shapes (issue "Scale out"): 30, 60 and 133 mandibles.

Usage: python benchmarks/bench_train_size.py [--sizes 30 60 133] [--every 1]

Each size trains a model with the default ``TrainConfig`` (what ``morphvq train`` does), then
landmarks the 63 dev specimens leave-one-out with it (default ``LandmarkConfig``; ``--every K``
scores every K-th target only, to save time). The training sets are nested:

- 30: train30 (the paper's dataset 30A);
- 60: train30 + the 30 first (sorted) of test103's 40 specimens without landmarks;
- 133: train30 + all of test103 (transductive: unsupervised training sees the evaluation
  meshes, never their landmarks, as a user landmarking a collection would train on it).

Operators are shared with the other benchmarks (``benchmarks/cache/operators``). Each finished
size is appended to ``benchmarks/results/train_size_cases.jsonl``; ``train_size.json`` and the
RESULTS.md section are rebuilt from it.
"""

from __future__ import annotations

import argparse
import json
import os
import time
from pathlib import Path

import numpy as np
from _common import (
    RESULTS_DIR,
    commit,
    machine,
    require_data,
    update_results_section,
    write_json,
)
from _workdirs import CACHE

from morphvq.config import LandmarkConfig, TrainConfig, config_to_dict
from morphvq.evaluation.metrics import landmark_rmse
from morphvq.io.landmarks import read_landmarks
from morphvq.io.specimens import find_landmark_files, specimen_id
from morphvq.workflow.evaluate import load_predictions
from morphvq.workflow.landmark import landmark_workdir
from morphvq.workflow.prepare import prepare_folder
from morphvq.workflow.train import train_workdir

CASES = RESULTS_DIR / "train_size_cases.jsonl"


def _mesh_folder(name: str, meshes: list[Path]) -> Path:
    """A folder of links to ``meshes`` (the operator cache is keyed by content, not path)."""
    folder = CACHE / f"meshes_{name}"
    folder.mkdir(parents=True, exist_ok=True)
    for mesh in meshes:
        link = folder / mesh.name
        if not link.exists():
            os.symlink(mesh.resolve(), link)
    return folder


def _training_set(data: Path, size: int) -> list[Path]:
    train30 = sorted((data / "train30").glob("*.ply"))
    test = sorted((data / "test103" / "meshes").glob("*.ply"))
    labelled = set(find_landmark_files(data / "test103" / "landmarks"))
    unlabelled = [p for p in test if specimen_id(p) not in labelled]
    if size == 30:
        return train30
    if size == 60:
        return train30 + unlabelled[:30]
    if size == 133:
        return train30 + test
    raise SystemExit(f"size {size}: choose 30, 60 or 133")


def _prepared(name: str, meshes: list[Path]) -> Path:
    work = CACHE / f"work_{name}"
    work.mkdir(parents=True, exist_ok=True)
    shared = CACHE / "operators"
    shared.mkdir(parents=True, exist_ok=True)
    if not (work / "operators").exists():
        os.symlink(shared, work / "operators")
    prepare_folder(_mesh_folder(name, meshes), work, n_jobs=-1)
    return work


def run_case(data: Path, size: int, every: int) -> dict:
    train_work = _prepared(f"trainsize{size}", _training_set(data, size))
    eval_work = _prepared("test103", sorted((data / "test103" / "meshes").glob("*.ply")))
    model = CACHE / "models" / f"trainsize{size}.pt"
    model.parent.mkdir(parents=True, exist_ok=True)
    for stale in model.parent.glob(f"{model.stem}*"):
        stale.unlink()
    config = TrainConfig()
    started = time.perf_counter()
    result = train_workdir(train_work, model, config)
    train_seconds = time.perf_counter() - started
    truth = data / "test103" / "landmarks"
    truth_files = find_landmark_files(truth)
    targets = sorted(truth_files)[::every]
    out = CACHE / "train_size" / f"n{size}"
    summary = landmark_workdir(
        eval_work, truth, out, model_path=model, config=LandmarkConfig(), targets=targets
    )
    predicted = load_predictions(out)
    rmse = np.array(
        [landmark_rmse(predicted[t].points, read_landmarks(truth_files[t]).points) for t in targets]
    )
    return {
        "n_training_shapes": size,
        "steps": result.steps,
        "epochs": result.epochs,
        "train_seconds": train_seconds,
        "final_loss": result.final_loss,
        "n_targets": len(targets),
        "mean_rmse_mm": float(rmse.mean()),
        "per_landmark_rmse_mm": rmse.mean(0).round(4).tolist(),
        "landmark_seconds": summary.seconds["predict_seconds"] + summary.seconds["fit_seconds"],
        "train_config": config_to_dict(config),
        "commit": commit(),
        "machine": machine(),
        "command": f"python benchmarks/bench_train_size.py --sizes {size} --every {every}",
    }


def report() -> None:
    rows = [json.loads(line) for line in CASES.read_text().splitlines() if line.strip()]
    latest = {row["n_training_shapes"]: row for row in rows}
    ordered = [latest[k] for k in sorted(latest)]
    write_json(
        "train_size",
        {
            "n_training_shapes": [r["n_training_shapes"] for r in ordered],
            "mean_rmse_mm": [r["mean_rmse_mm"] for r in ordered],
            "train_minutes": [r["train_seconds"] / 60 for r in ordered],
            "steps": [r["steps"] for r in ordered],
            "cases": ordered,
        },
    )
    lines = [
        '## Accuracy against the number of training shapes (issue "Scale out")',
        "",
        "Each row: `morphvq train WORK --model M` with its defaults (`TrainConfig`: 3 epochs, at",
        "most 100 steps per epoch of 4 shapes), then the 63 dev mandibles landmarked",
        "leave-one-out with default settings (`morphvq landmark`'s).",
        "Training sets are nested: 30 = train30; 60 = train30 + 30 of the 40 unlabelled test103",
        "meshes; 133 = train30 + all of test103 (unsupervised, so it sees the evaluation meshes but",
        "never their landmarks). Machine and commit per row; times on a shared 2-core machine are",
        "indicative only.",
        "",
        "| training shapes | steps | train min | targets | mean RMSE (mm) | command | commit |",
        "| ---: | ---: | ---: | ---: | ---: | --- | --- |",
    ]
    for r in ordered:
        lines.append(
            f"| {r['n_training_shapes']} | {r['steps']} | {r['train_seconds'] / 60:.1f} | "
            f"{r['n_targets']} | {r['mean_rmse_mm']:.4f} | `{r['command']}` | `{r['commit']}` |"
        )
    missing = [n for n in (30, 60, 133) if n not in latest]
    lines += ["", f"Machine: {ordered[-1]['machine']}."]
    if missing:
        lines.append(f"Not run yet: {', '.join(map(str, missing))} training shapes.")
    lines.append("")
    update_results_section("train_size", "\n".join(lines))


def main() -> None:
    parser = argparse.ArgumentParser(description=__doc__)
    parser.add_argument("--sizes", type=int, nargs="+", default=[30, 60, 133])
    parser.add_argument("--every", type=int, default=1, help="score every K-th dev target")
    parser.add_argument("--report-only", action="store_true")
    args = parser.parse_args()
    if not args.report_only:
        data = require_data()
        for size in args.sizes:
            case = run_case(data, size, args.every)
            with CASES.open("a") as handle:
                handle.write(json.dumps(case) + "\n")
            print(json.dumps({k: v for k, v in case.items() if k != "train_config"}), flush=True)
    report()


if __name__ == "__main__":
    main()
