"""Left/right swaps with and without the network's complex (orientation-aware) branch.

Usage: python benchmarks/bench_skull_complex.py [--seeds 1 2]   (after bench_skull.py, which
prepares the skulls and trains ``cache/models/skull12000.pt`` with the default losses)

Trains a second skull model with ``complex_orthogonality: 0`` (no complex functional map in
the loss), then landmarks every skull from the other 20 with the intrinsic map only
(``symmetry: off``: no mirror check, no extrinsic step), so that only the descriptors decide
the side, and with the default path (mirror check + extrinsic step). Compare with
bench_skull.py's rows (default model, WKS).
Writes ``results/skull_complex_branch.json``. With ``--seeds``: for each training seed, a model
with and one without the complex branch (one training is one draw: the seeds say how far apart
two draws of the same setting land), each landmarked both ways; writes
``results/skull_complex_seeds.json``.
"""

from __future__ import annotations

import argparse
import dataclasses
import time

import numpy as np
from _common import ROOT, commit, machine, write_json
from _workdirs import CACHE

from morphvq.config import LandmarkConfig, TrainConfig, config_to_dict
from morphvq.evaluation.symmetry import bilateral_partners, swapped_landmarks
from morphvq.io.landmarks import read_landmarks
from morphvq.workflow.evaluate import evaluate_folder, load_predictions
from morphvq.workflow.landmark import landmark_workdir
from morphvq.workflow.train import train_workdir

SKULLS = ROOT.parent / "shared" / "data" / "mouse_skull"


def _landmark_both_ways(work, model, name: str, label: str, truth_dir, truth, partner) -> dict:
    """Intrinsic map only (``symmetry: off``) and default path; ALPACA figure and swaps."""
    rows = {}
    for symmetry, how in (("off", "intrinsic only"), ("auto", "default path")):
        folder = CACHE / "skull" / f"{name}_{symmetry}"
        started = time.perf_counter()
        landmark_workdir(
            work, truth_dir, folder, model_path=model, config=LandmarkConfig(symmetry=symmetry)
        )
        seconds = time.perf_counter() - started
        method = f"{label}, {how}"
        result = evaluate_folder(folder, truth_dir, folder / "report", method_name=method)
        result = result.results[method]
        predicted = load_predictions(folder)
        ids = list(result.specimen_ids)
        swaps = swapped_landmarks(
            np.stack([predicted[s].points for s in ids]),
            np.stack([truth[s].points for s in ids]),
            partner,
        )
        rows[method] = {
            "alpaca_rmse_mm": result.alpaca_rmse_mm,
            "mean_rmse_mm": result.mean_mm,
            "lr_swaps": int(swaps.sum()),
            "n_targets": result.n_specimens,
            "landmark_seconds": seconds,
        }
        print(method, rows[method], flush=True)
    return rows


def _seeded(work, seeds, truth_dir, truth, partner) -> None:
    """One model per (seed, with / without the complex branch), each landmarked both ways."""
    defaults = TrainConfig()
    rows, train_seconds = {}, {}
    for seed in seeds:
        for complex_weight, tag in (
            (defaults.losses.complex_orthogonality, ""),
            (0.0, "_nocomplex"),
        ):
            config = dataclasses.replace(
                defaults,
                random_state=int(seed),
                losses=dataclasses.replace(defaults.losses, complex_orthogonality=complex_weight),
            )
            name = f"skull12000{tag}_s{seed}"
            model = CACHE / "models" / f"{name}.pt"
            started = time.perf_counter()
            if not model.exists():
                train_workdir(work, model, config)
            train_seconds[name] = time.perf_counter() - started
            label = f"learned {'without' if tag else 'with'} complex branch, seed {seed}"
            rows.update(_landmark_both_ways(work, model, name, label, truth_dir, truth, partner))
    write_json(
        "skull_complex_seeds",
        {
            "methods": rows,
            "seeds": list(seeds),
            "n_bilateral_landmarks": int(np.count_nonzero(partner != np.arange(len(partner)))),
            "train_seconds": train_seconds,
            "train_config": config_to_dict(defaults),
            "commit": commit(),
            "machine": machine(),
            "command": "python benchmarks/bench_skull_complex.py --seeds "
            + " ".join(str(s) for s in seeds),
        },
    )


def main() -> None:
    parser = argparse.ArgumentParser(description=__doc__)
    parser.add_argument("--seeds", type=int, nargs="*", default=None)
    args = parser.parse_args()
    work = CACHE / "work_skull12000"
    if not (SKULLS / "meshes").is_dir() or not work.is_dir():
        print("skull data or the prepared skull folder (bench_skull.py) not found; skipping")
        return
    truth_dir = SKULLS / "landmarks"
    truth = {p.name.split(".")[0]: read_landmarks(p) for p in sorted(truth_dir.glob("*.mrk.json"))}
    partner = bilateral_partners([lm.points for lm in truth.values()])
    if args.seeds:
        _seeded(work, args.seeds, truth_dir, truth, partner)
        return
    model = CACHE / "models" / "skull12000_nocomplex.pt"
    defaults = TrainConfig()
    config = dataclasses.replace(
        defaults, losses=dataclasses.replace(defaults.losses, complex_orthogonality=0.0)
    )
    started = time.perf_counter()
    if not model.exists():
        train_workdir(work, model, config)
    train_seconds = time.perf_counter() - started
    rows = _landmark_both_ways(
        work, model, "no_complex", "learned, no complex branch", truth_dir, truth, partner
    )
    payload = {
        "methods": rows,
        "n_bilateral_landmarks": int(np.count_nonzero(partner != np.arange(len(partner)))),
        "train_seconds": train_seconds,
        "train_config": config_to_dict(config),
        "commit": commit(),
        "machine": machine(),
        "command": "python benchmarks/bench_skull_complex.py",
    }
    write_json("skull_complex_branch", payload)
    print(payload)


if __name__ == "__main__":
    main()
