"""Landmark benchmark: the 63 dev specimens of test103, each from the other 62 (leave-one-out).

Usage: python benchmarks/bench_mandible.py [--model benchmarks/cache/models/default.pt]
       [--name default] [--skip-wks] [--set KEY=VALUE ...]

Runs the untrained WKS baseline and (with --model) the learned descriptors through the same
transfer, evaluates both against the expert ground truth beside MALPACA, re-runs the learned
one to time a landmark-set change with everything cached, and records the table.
"""

from __future__ import annotations

import argparse
import json
import shutil
import time
from pathlib import Path

from _common import (
    ROOT,
    commit,
    machine,
    peak_rss_mb,
    require_data,
    update_results_section,
    write_json,
)
from _workdirs import CACHE, prepared

from morphvq.config import LandmarkConfig, config_from_dict, config_to_dict
from morphvq.evaluation.metrics import table_markdown
from morphvq.workflow.evaluate import evaluate_folder
from morphvq.workflow.landmark import landmark_workdir


def _parse_sets(pairs: list[str]) -> dict:
    values = {}
    for pair in pairs:
        key, _, raw = pair.partition("=")
        try:
            values[key] = json.loads(raw)
        except json.JSONDecodeError:
            values[key] = raw
    return values


def main() -> None:
    parser = argparse.ArgumentParser(description=__doc__)
    parser.add_argument("--model", type=Path, default=None)
    parser.add_argument("--name", default="default")
    parser.add_argument("--skip-wks", action="store_true")
    parser.add_argument("--set", nargs="*", default=[], help="LandmarkConfig overrides KEY=VALUE")
    args = parser.parse_args()
    data = require_data()
    started = time.perf_counter()
    work = prepared("test103", data / "test103" / "meshes")
    prepare_seconds = time.perf_counter() - started
    truth = data / "test103" / "landmarks"
    malpaca = data / "test103" / "malpaca"
    targets = sorted(p.name.split("_Landmarks")[0] for p in truth.glob("*.fcsv"))
    config = config_from_dict(
        LandmarkConfig, {**config_to_dict(LandmarkConfig()), **_parse_sets(args.set)}
    )
    runs = {}
    out_root = CACHE / "mandible" / args.name
    if out_root.exists():
        shutil.rmtree(out_root)
    methods = [] if args.skip_wks else [("WKS (untrained)", None)]
    if args.model:
        methods.append(("morphvq", args.model))
    results = {}
    for label, model in methods:
        out = out_root / ("wks" if model is None else "model")
        summary = landmark_workdir(
            work, truth, out, model_path=model, config=config, targets=targets
        )
        runs[label] = summary.seconds
        if model is not None:
            # A changed landmark set: everything per shape is cached, only the transfer re-runs.
            rerun = landmark_workdir(
                work, truth, out_root / "rerun", model_path=model, config=config, targets=targets
            )
            runs[label + " (re-run, cached)"] = rerun.seconds
        report = evaluate_folder(
            out,
            truth,
            out_root / f"report_{'wks' if model is None else 'model'}",
            compare_dir=malpaca,
            compare_name="MALPACA",
            method_name=label,
            mesh_dir=work / "meshes",
        )
        results[label] = report.results[label]
        results["MALPACA"] = report.results["MALPACA"]
    ours_label = "morphvq" if args.model else "WKS (untrained)"
    ours = results[ours_label]
    ordered = {k: results[k] for k in [m for m, _ in methods] + ["MALPACA"]}
    table = table_markdown(ordered)
    payload = {
        "name": args.name,
        "mean_rmse_mm": ours.mean_mm,
        "per_landmark_rmse_mm": [float(v) for v in ours.per_landmark_mm],
        "malpaca_mean_rmse_mm": results["MALPACA"].mean_mm,
        "malpaca_per_landmark_rmse_mm": [float(v) for v in results["MALPACA"].per_landmark_mm],
        "methods": {
            k: {
                "mean_rmse_mm": v.mean_mm,
                "per_landmark_rmse_mm": [float(x) for x in v.per_landmark_mm],
            }
            for k, v in ordered.items()
        },
        "landmark_seconds": runs[ours_label]["predict_seconds"] + runs[ours_label]["fit_seconds"],
        "stage_seconds": runs,
        "prepare_seconds_cached": prepare_seconds,
        "n_targets": len(targets),
        "n_pairs": int(runs[ours_label]["n_pairs"]),
        "peak_rss_mb": peak_rss_mb(),
        "model": str(args.model) if args.model else None,
        "landmark_config": config_to_dict(config),
        "commit": commit(),
        "machine": machine(),
        "command": "python benchmarks/bench_mandible.py"
        + (f" --model {args.model}" if args.model else "")
        + f" --name {args.name}"
        + (" --set " + " ".join(args.set) if args.set else ""),
    }
    train_json = ROOT / "benchmarks" / "results" / "train.json"
    if train_json.exists() and args.model:
        payload["train_minutes"] = json.loads(train_json.read_text())["train_minutes"]
    write_json(f"mandible_{args.name}", payload)
    if args.name == "default":
        write_json("mandible", payload)
        stage_rows = "\n".join(
            f"| {k} | {v.get('descriptor_seconds', 0):.1f} | {v['fit_seconds']:.1f} | "
            f"{v['predict_seconds']:.1f} | {v['total_seconds']:.1f} |"
            for k, v in runs.items()
        )
        update_results_section(
            "mandible",
            f"""## Landmarks on the 63 dev specimens, leave-one-out (issue 4)

`{payload["command"]}` at commit `{payload["commit"]}` on {payload["machine"]}.
Each of the 63 specimens with expert landmarks is landmarked from the other 62
({payload["n_pairs"]} template-target pairs); RMSE as in the data README (mm).

{table}

Stage times (s; operators already cached by `prepare`):

| run | descriptors | fit templates | predict all pairs | total |
| --- | --- | --- | --- | --- |
{stage_rows}

Peak RSS {payload["peak_rss_mb"]:.0f} MB. Landmark config: `{json.dumps(config_to_dict(config))}`.
""",
        )
    print(table)
    print(
        json.dumps(
            {k: payload[k] for k in ("mean_rmse_mm", "malpaca_mean_rmse_mm", "landmark_seconds")}
        )
    )


if __name__ == "__main__":
    main()
