"""Training benchmark: unsupervised training on the 30 real training mandibles (train30).

Usage: python benchmarks/bench_train.py [--epochs 3] [--width 128] [--blocks 4]
       [--soft-samples 1000] [--name default] [--threads 2]

Writes benchmarks/cache/models/<name>.pt, benchmarks/results/train_<name>.json and, for
``--name default``, benchmarks/results/train.json and the RESULTS.md section.
"""

from __future__ import annotations

import argparse
import json
import time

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

from morphvq.config import NetworkConfig, TrainConfig, config_to_dict
from morphvq.workflow.train import train_workdir, training_log_path


def main() -> None:
    parser = argparse.ArgumentParser(description=__doc__)
    parser.add_argument("--epochs", type=int, default=3)
    parser.add_argument("--width", type=int, default=128)
    parser.add_argument("--blocks", type=int, default=4)
    parser.add_argument("--out-channels", type=int, default=128)
    parser.add_argument("--soft-samples", type=int, default=1000)
    parser.add_argument("--fmap-basis", type=int, default=50)
    parser.add_argument("--in-features", choices=("wks", "xyz"), default="wks")
    parser.add_argument("--threads", type=int, default=2)
    parser.add_argument("--name", default="default")
    args = parser.parse_args()
    data = require_data()
    work = prepared("train30", data / "train30")
    network = NetworkConfig(
        in_features=args.in_features,
        width=args.width,
        n_blocks=args.blocks,
        out_channels=args.out_channels,
    )
    config = TrainConfig(
        epochs=args.epochs,
        n_soft_samples=args.soft_samples,
        n_fmap_basis=args.fmap_basis,
        network=network,
        threads=args.threads,
    )
    model = CACHE / "models" / f"{args.name}.pt"
    model.parent.mkdir(parents=True, exist_ok=True)
    for stale in (model, training_log_path(model)):
        if stale.exists():
            stale.unlink()
    started = time.perf_counter()
    result = train_workdir(work, model, config)
    minutes = (time.perf_counter() - started) / 60
    log = [json.loads(line) for line in training_log_path(model).read_text().splitlines()]
    per_epoch: dict[int, list[float]] = {}
    for row in log:
        per_epoch.setdefault(row["epoch"], []).append(row["total"])
    epoch_loss = [sum(v) / len(v) for _, v in sorted(per_epoch.items())]
    n_shapes = 30
    pairs = result.steps * config.batch_shapes * (config.batch_shapes - 1)
    payload = {
        "name": args.name,
        "train_minutes": minutes,
        "epochs": result.epochs,
        "steps": result.steps,
        "pairs_seen": pairs,
        "seconds_per_pair": result.seconds / pairs,
        "seconds_per_step": result.seconds / result.steps,
        "seconds_per_epoch": result.seconds / result.epochs,
        "epoch_mean_loss": epoch_loss,
        "final_loss": result.final_loss,
        "peak_rss_mb": peak_rss_mb(),
        "n_shapes": n_shapes,
        "device": result.device,
        "model": str(model.relative_to(ROOT)),
        "config": config_to_dict(config),
        "commit": commit(),
        "machine": machine(),
        "command": "python benchmarks/bench_train.py "
        f"--epochs {args.epochs} --width {args.width} --blocks {args.blocks} "
        f"--soft-samples {args.soft_samples} --fmap-basis {args.fmap_basis} "
        f"--in-features {args.in_features} --name {args.name}",
    }
    write_json(f"train_{args.name}", payload)
    if args.name == "default":
        write_json("train", payload)
        update_results_section(
            "train",
            f"""## Unsupervised training on train30 (issue 3)

`{payload["command"]}` at commit `{payload["commit"]}` on {payload["machine"]}.

| figure | value |
| --- | --- |
| network | DiffusionNet {args.width} x {args.blocks} blocks, {args.in_features} input, {args.out_channels} features |
| shapes / vertices | 30 / 12,000 |
| epochs, steps (4 shapes, 12 ordered pairs per step) | {result.epochs}, {result.steps} |
| training time | {minutes:.1f} min ({payload["seconds_per_epoch"]:.0f} s per epoch) |
| time per training pair | {payload["seconds_per_pair"]:.2f} s (authors' code here: about 100 s and 14 GB) |
| peak RSS | {payload["peak_rss_mb"]:.0f} MB |
| mean loss per epoch | {", ".join(f"{v:.2f}" for v in epoch_loss)} |

Target: <= 20 minutes on this 2-core machine.
""",
        )
    print(json.dumps(payload, indent=1))


if __name__ == "__main__":
    main()
