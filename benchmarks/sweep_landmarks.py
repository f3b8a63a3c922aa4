"""Quick sweep of landmark-transfer settings on a subset of the 63 dev specimens.

Usage: python benchmarks/sweep_landmarks.py [--every 3] [--model PATH] NAME=KEY:VALUE,KEY:VALUE ...

Each configuration fits the 63 templates and landmarks every ``--every``-th specimen from the
other 62 (leave-one-out). Prints mean RMSE (paper metric) and per-landmark RMSE; appends a JSON
line per configuration to benchmarks/results/sweep_landmarks.jsonl.
"""

from __future__ import annotations

import argparse
import json
import time

import numpy as np
from _common import RESULTS_DIR, ROOT, commit, require_data
from _workdirs import prepared

from morphvq.config import LandmarkConfig, config_from_dict, config_to_dict
from morphvq.evaluation.metrics import landmark_rmse
from morphvq.io.specimens import find_landmark_files
from morphvq.workflow.evaluate import load_predictions
from morphvq.workflow.landmark import landmark_workdir
from morphvq.workflow.workdir import WorkDir

_WORDS = {
    "auto",
    "offset",
    "project",
    "free",
    "local_rigid",
    "local_icp",
    "vertex",
    "barycentric",
    "median",
    "geometric_median",
    "trimmed_mean",
    "weighted_median",
    "on",
    "off",
}


def main() -> None:
    parser = argparse.ArgumentParser(description=__doc__)
    parser.add_argument("--every", type=int, default=3)
    parser.add_argument("--model", default=None)
    parser.add_argument("configs", nargs="+")
    args = parser.parse_args()
    data = require_data()
    truth_dir = data / "test103" / "landmarks"
    work = WorkDir(prepared("test103", data / "test103" / "meshes")).load()
    truth_files = find_landmark_files(truth_dir)
    ids = sorted(set(truth_files) & set(work.specimen_ids()))
    chosen = ids[:: args.every]
    from morphvq.io.landmarks import read_landmarks

    truth = {sid: read_landmarks(truth_files[sid]) for sid in chosen}
    for spec in args.configs:
        name, _, body = spec.partition("=")
        overrides = {}
        for item in filter(None, body.split(",")):
            key, _, raw = item.partition(":")
            overrides[key] = raw if raw in _WORDS else json.loads(raw)
        config = config_from_dict(LandmarkConfig, {**config_to_dict(LandmarkConfig()), **overrides})
        out = ROOT / "benchmarks" / "cache" / "sweep_landmarks" / name
        started = time.perf_counter()
        summary = landmark_workdir(
            work.root, truth_dir, out, model_path=args.model, config=config, targets=chosen
        )
        seconds = time.perf_counter() - started
        predicted = load_predictions(out)
        rmse = np.array([landmark_rmse(predicted[t].points, truth[t].points) for t in chosen])
        row = {
            "name": name,
            "overrides": overrides,
            "descriptors": "wks" if args.model is None else str(args.model),
            "n_targets": len(chosen),
            "mean_rmse_mm": float(rmse.mean()),
            "per_landmark_rmse_mm": rmse.mean(0).round(4).tolist(),
            "seconds": seconds,
            "seconds_per_pair": seconds / max(1.0, summary.seconds["n_pairs"]),
            "commit": commit(),
        }
        with open(RESULTS_DIR / "sweep_landmarks.jsonl", "a") as handle:
            handle.write(json.dumps(row) + "\n")
        print(
            f"{name:28s} {row['mean_rmse_mm']:.4f}  {seconds:6.1f} s  {row['per_landmark_rmse_mm']}",
            flush=True,
        )


if __name__ == "__main__":
    main()
