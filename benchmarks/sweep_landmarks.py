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
from _common import RESULTS_DIR, commit, require_data
from _workdirs import prepared

from morphvq.config import LandmarkConfig, config_from_dict, config_to_dict
from morphvq.evaluation.metrics import landmark_rmse
from morphvq.matching.estimator import LandmarkTransfer
from morphvq.workflow.descriptors import DescriptorSource
from morphvq.workflow.landmark import load_templates
from morphvq.workflow.workdir import WorkDir


def main() -> None:
    parser = argparse.ArgumentParser(description=__doc__)
    parser.add_argument("--every", type=int, default=3)
    parser.add_argument("--model", default=None)
    parser.add_argument("configs", nargs="+")
    args = parser.parse_args()
    data = require_data()
    work = WorkDir(prepared("test103", data / "test103" / "meshes")).load()
    templates, _ = load_templates(work, data / "test103" / "landmarks")
    ids = list(templates)
    operators = [work.operators(i) for i in ids]
    meshes = [work.mesh(i) for i in ids]
    source = DescriptorSource(work, args.model)
    descriptors = [source.get(i, op) for i, op in zip(ids, operators, strict=True)]
    chosen = list(range(0, len(ids), args.every))
    for spec in args.configs:
        name, _, body = spec.partition("=")
        overrides = {}
        for item in filter(None, body.split(",")):
            key, _, raw = item.partition(":")
            overrides[key] = (
                json.loads(raw)
                if raw
                not in (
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
                )
                else raw
            )
        config = config_from_dict(LandmarkConfig, {**config_to_dict(LandmarkConfig()), **overrides})
        started = time.perf_counter()
        estimator = LandmarkTransfer.from_config(config).fit(
            operators,
            [m.vertices for m in meshes],
            [m.faces for m in meshes],
            [templates[i] for i in ids],
            descriptors,
        )
        jobs = [
            (operators[t], meshes[t].vertices, meshes[t].faces, descriptors[t], t) for t in chosen
        ]
        predictions = estimator.predict_many(jobs, n_jobs=2)
        seconds = time.perf_counter() - started
        rmse = np.array(
            [
                landmark_rmse(p.points_mm, templates[ids[t]].points)
                for p, t in zip(predictions, chosen, strict=True)
            ]
        )
        row = {
            "name": name,
            "overrides": overrides,
            "descriptors": source.name,
            "n_targets": len(chosen),
            "mean_rmse_mm": float(rmse.mean()),
            "per_landmark_rmse_mm": rmse.mean(0).round(4).tolist(),
            "seconds": seconds,
            "seconds_per_pair": seconds / (len(chosen) * (len(ids) - 1)),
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
