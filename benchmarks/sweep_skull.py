"""Skull sweep: landmark settings tried on 7 skulls (each from the other 20), WKS descriptors.

Usage: python benchmarks/sweep_skull.py NAME='{"extrinsic": "on", "estimator": {...}}' ...

Needs the prepared work directory of ``bench_skull.py`` (benchmarks/cache/work_skull12000).
Each argument is a run: LandmarkConfig overrides as JSON (extrinsic_samples, extrinsic_widths
and rank_by_fit included), plus an optional "work" folder name under benchmarks/cache. Prints ALPACA's figure and the paper metric per run; the 7 targets include the
four hardest of the collection (wild-derived MOLF and SPRET, C57BLKS, LEWES).
"""

from __future__ import annotations

import json
import sys
import time

import numpy as np
from _common import ROOT
from _workdirs import CACHE

from morphvq.config import LandmarkConfig, config_from_dict, config_to_dict
from morphvq.io.landmarks import read_landmarks
from morphvq.workflow.evaluate import load_predictions
from morphvq.workflow.landmark import landmark_workdir

SKULLS = ROOT.parent / "shared" / "data" / "mouse_skull"
TARGETS = ["MOLF", "SPRET", "C57BLKS", "LEWES", "A_J", "NZB", "BUB"]


def run(name: str, spec: dict) -> None:
    work = CACHE / spec.pop("work", "work_skull12000")
    config = config_from_dict(LandmarkConfig, {**config_to_dict(LandmarkConfig()), **spec})
    out = CACHE / "skull_sweep" / name
    started = time.perf_counter()
    landmark_workdir(work, SKULLS / "landmarks", out, config=config, targets=TARGETS)
    predicted = load_predictions(out)
    errors = np.stack(
        [
            np.linalg.norm(
                predicted[s].points - read_landmarks(SKULLS / "landmarks" / f"{s}.mrk.json").points,
                axis=1,
            )
            for s in TARGETS
        ]
    )
    per_specimen = np.sqrt((errors**2).mean(axis=1))
    print(
        f"{name}: ALPACA figure {per_specimen.mean():.3f} mm, paper {np.mean(errors) / np.sqrt(3):.3f}"
        f" mm, per target {dict(zip(TARGETS, np.round(per_specimen, 2).tolist(), strict=True))}"
        f", {time.perf_counter() - started:.0f} s",
        flush=True,
    )


if __name__ == "__main__":
    for argument in sys.argv[1:]:
        label, _, text = argument.partition("=")
        run(label, json.loads(text))
