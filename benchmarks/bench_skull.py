"""Skull benchmark: 21 raw mouse skulls, each landmarked from the other 20 (issue "Any bone").

Usage: python benchmarks/bench_skull.py [--vertices 12000] [--name default] [--reuse-model]

The default path a user runs, through the public workflow API with its defaults: `prepare`
(repair + decimation of the raw skulls), `train` on the 21 skulls (unsupervised), then
`landmark` with every skull as a template, so each one is landmarked from the other 20. Runs
the learned and the untrained WKS descriptors, each with and without the mirror-swap
correction, and scores all 51 landmarks with the paper metric and ALPACA's figure, counting
left/right swaps. Also measures what the repair changed (area, landmark distance to the
surface). Writes benchmarks/results/skull[_NAME].json and the RESULTS.md section.
"""

from __future__ import annotations

import argparse
import json
import os
import shutil
import time
from pathlib import Path

import numpy as np
from _common import ROOT, commit, machine, peak_rss_mb, update_results_section, write_json
from _workdirs import CACHE

from morphvq.config import DEFAULT_TARGET_VERTICES, LandmarkConfig, TrainConfig, config_to_dict
from morphvq.evaluation.metrics import table_markdown
from morphvq.evaluation.symmetry import bilateral_partners, swapped_landmarks
from morphvq.geometry.mesh_check import face_areas
from morphvq.io.landmarks import read_landmarks
from morphvq.io.meshes import read_mesh
from morphvq.matching.surface import MeshSurface
from morphvq.workflow.evaluate import evaluate_folder, load_predictions
from morphvq.workflow.landmark import landmark_workdir
from morphvq.workflow.prepare import prepare_folder
from morphvq.workflow.train import train_workdir
from morphvq.workflow.workdir import WorkDir

SKULLS = Path(os.environ.get("MORPHVQ_SKULL_DIR", ROOT.parent / "shared" / "data" / "mouse_skull"))


def _surface_distance(vertices: np.ndarray, faces: np.ndarray, points: np.ndarray) -> np.ndarray:
    finite = np.all(np.isfinite(vertices), axis=1)
    faces = faces[np.all(finite[faces], axis=1)]
    area = face_areas(vertices, faces)
    faces = faces[area > 0]
    projected, _, _ = MeshSurface(np.nan_to_num(vertices), faces).project(points)
    return np.linalg.norm(points - projected, axis=1)


def _repair_effect(work: WorkDir) -> dict:
    rows = {}
    for sid in work.specimen_ids():
        record = work.records[sid]
        truth = read_landmarks(SKULLS / "landmarks" / f"{sid}.mrk.json").to_frame("LPS").points
        raw = read_mesh(SKULLS / "meshes" / f"{sid}.ply", validate=False)
        mesh = work.mesh(sid)
        rows[sid] = {
            "area_change_percent": 100.0
            * (record.report_after["area"] / record.report_before["area"] - 1.0),
            "raw_vertices": len(raw.vertices),
            "prepared_vertices": len(mesh.vertices),
            "landmark_to_raw_surface_mm": float(
                np.mean(_surface_distance(raw.vertices, raw.faces, truth))
            ),
            "landmark_to_prepared_surface_mm": float(
                np.mean(_surface_distance(mesh.vertices, mesh.faces, truth))
            ),
            "landmark_to_prepared_surface_max_mm": float(
                np.max(_surface_distance(mesh.vertices, mesh.faces, truth))
            ),
        }
    return rows


def main() -> None:
    parser = argparse.ArgumentParser(description=__doc__)
    parser.add_argument("--vertices", type=int, default=DEFAULT_TARGET_VERTICES)
    parser.add_argument("--name", default="default")
    parser.add_argument("--reuse-model", action="store_true", help="keep a trained model")
    parser.add_argument("--skip-train", action="store_true", help="WKS descriptors only")
    parser.add_argument("--all", action="store_true", help="also WKS without any mirror check")
    args = parser.parse_args()
    if not (SKULLS / "meshes").is_dir():
        print(f"skull data not found at {SKULLS}; skipping")
        raise SystemExit(0)
    seconds: dict[str, float] = {}
    work_dir = CACHE / f"work_skull{args.vertices}"
    t0 = time.perf_counter()
    summary = prepare_folder(SKULLS / "meshes", work_dir, target_vertices=args.vertices, n_jobs=2)
    seconds["prepare"] = time.perf_counter() - t0
    work = WorkDir(work_dir).load()
    repair = _repair_effect(work)

    model = CACHE / "models" / f"skull{args.vertices}.pt"
    methods = [("WKS", None)]
    if not args.skip_train:
        if not (args.reuse_model and model.exists()):
            model.unlink(missing_ok=True)
            t0 = time.perf_counter()
            train_workdir(work_dir, model, TrainConfig())
            seconds["train"] = time.perf_counter() - t0
        methods.insert(0, ("morphvq", model))

    truth_dir = SKULLS / "landmarks"
    truth = {p.name.split(".")[0]: read_landmarks(p) for p in sorted(truth_dir.glob("*.mrk.json"))}
    partner = bilateral_partners([lm.points for lm in truth.values()])
    out_root = CACHE / "skull" / args.name
    shutil.rmtree(out_root, ignore_errors=True)
    results, swaps, mirrored, runs = {}, {}, {}, {}
    variants = [(label, model_path, "auto") for label, model_path in methods]
    variants.insert(1, (methods[0][0], methods[0][1], "off"))
    if args.all:
        variants.append(("WKS", None, "off"))
    for label, model_path, symmetry in variants:
        name = label if symmetry == "auto" else f"{label}, intrinsic only (no mirror check)"
        out = out_root / f"{label.lower()}_{symmetry}"
        t0 = time.perf_counter()
        landmark_workdir(
            work_dir,
            truth_dir,
            out,
            model_path=model_path,
            config=LandmarkConfig(symmetry=symmetry),
        )
        runs[name] = time.perf_counter() - t0
        report = evaluate_folder(out, truth_dir, out / "report", method_name=name)
        result = report.results[name]
        results[name] = result
        predicted = load_predictions(out)
        ids = list(result.specimen_ids)
        p = np.stack([predicted[s].points for s in ids])
        t = np.stack([truth[s].points for s in ids])
        swaps[name] = int(swapped_landmarks(p, t, partner).sum())
        mirrored[name] = json.loads((out / "run.json").read_text())["mirrored_maps"]
    seconds["landmark"] = runs[methods[0][0]]
    default = methods[0][0]
    ours = results[default]
    payload = {
        "name": args.name,
        "vertices": args.vertices,
        "mean_rmse_mm": ours.mean_mm,
        "alpaca_rmse_mm": ours.alpaca_rmse_mm,
        "per_landmark_rmse_mm": [float(v) for v in ours.per_landmark_mm],
        "wks_alpaca_rmse_mm": results["WKS"].alpaca_rmse_mm,
        "wks_mean_rmse_mm": results["WKS"].mean_mm,
        "lr_swaps": swaps[default],
        "lr_swaps_by_method": swaps,
        "mirrored_maps_by_method": mirrored,
        "n_bilateral_landmarks": int(np.count_nonzero(partner != np.arange(len(partner)))),
        "methods": {
            k: {"mean_rmse_mm": v.mean_mm, "alpaca_rmse_mm": v.alpaca_rmse_mm}
            for k, v in results.items()
        },
        "alpaca_per_specimen_mm": dict(
            zip(ours.specimen_ids, map(float, ours.alpaca_per_specimen_mm), strict=True)
        ),
        "prepare_failures": summary.failed,
        "repair_effect": repair,
        "seconds": {**seconds, "landmark_runs": runs},
        "n_targets": ours.n_specimens,
        "peak_rss_mb": peak_rss_mb(),
        "landmark_config": config_to_dict(LandmarkConfig()),
        "train_config": config_to_dict(TrainConfig()),
        "commit": commit(),
        "machine": machine(),
        "command": f"python benchmarks/bench_skull.py --vertices {args.vertices} --name {args.name}"
        + (" --skip-train" if args.skip_train else ""),
    }
    write_json("skull" if args.name == "default" else f"skull_{args.name}", payload)
    table = table_markdown(results)
    area = [r["area_change_percent"] for r in repair.values()]
    raw_d = [r["landmark_to_raw_surface_mm"] for r in repair.values()]
    prep_d = [r["landmark_to_prepared_surface_mm"] for r in repair.values()]
    method_rows = "\n".join(
        f"| {k} | {v.mean_mm:.3f} | {v.alpaca_rmse_mm:.3f} | {swaps[k]} | {mirrored[k]} | "
        f"{runs[k]:.0f} |"
        for k, v in results.items()
    )
    stage = ", ".join(f"{k} {v:.0f} s" for k, v in seconds.items())
    update_results_section(
        f"skull_{args.name}",
        f"""## Skull benchmark: 21 raw skulls, leave-one-out ({args.name}, issue "Any bone")

`{payload["command"]}` at commit `{payload["commit"]}` on {payload["machine"]}.
Each of the 21 raw skulls landmarked from the other 20 (all 51 landmarks), default path:
`prepare` at {args.vertices} vertices, `train` on the 21 skulls (defaults), `landmark`.
Prepare failures: {len(summary.failed)}. Stage times: {stage}.

| method | paper RMSE (mm) | ALPACA figure (mm) | L/R swaps (of {ours.n_specimens} x {payload["n_bilateral_landmarks"]} bilateral) | maps mirrored back | landmark s |
| --- | ---: | ---: | ---: | ---: | ---: |
{method_rows}

Reference (SlicerMorph MALPACA tutorial, 4 targets, ALPACA's figure): 5 templates 0.19-0.28 mm.

Repair: area change {min(area):+.2f}% to {max(area):+.2f}% (median {np.median(area):+.2f}%);
mean landmark distance to the surface {np.mean(raw_d):.3f} mm on the raw meshes,
{np.mean(prep_d):.3f} mm on the prepared ones.

Per landmark (paper metric):

{table}
""",
    )
    print(method_rows)
    print(json.dumps({k: payload[k] for k in ("mean_rmse_mm", "alpaca_rmse_mm", "lr_swaps")}))


if __name__ == "__main__":
    main()
