"""Precompute benchmark: spectral operators for the 133 real mandibles (train30 + test103).

Usage: python benchmarks/bench_precompute.py [--jobs 2] [--cache DIR]

Per-mesh time includes reading the PLY, every operator and the atomic cache write; it is
measured inside the worker so it is wall time per mesh at the given parallelism.
"""

from __future__ import annotations

import argparse
import shutil
import statistics
import time
from pathlib import Path

import numpy as np
from _common import (
    ROOT,
    commit,
    machine,
    peak_rss_mb,
    require_data,
    update_results_section,
    write_json,
)

from morphvq.config import ShapeSettings, config_to_dict
from morphvq.geometry.batch import precompute_operators


def main() -> None:
    parser = argparse.ArgumentParser(description=__doc__)
    parser.add_argument("--jobs", type=int, default=2)
    parser.add_argument("--cache", type=Path, default=ROOT / "benchmarks" / "cache" / "operators")
    parser.add_argument(
        "--keep", action="store_true", help="reuse an existing cache (no cold timing)"
    )
    args = parser.parse_args()
    data = require_data()
    import trimesh

    paths = sorted((data / "train30").glob("*.ply")) + sorted(
        (data / "test103" / "meshes").glob("*.ply")
    )
    if args.cache.exists() and not args.keep:
        shutil.rmtree(args.cache)
    started = time.perf_counter()
    meshes = []
    read_seconds = []
    for path in paths:
        t0 = time.perf_counter()
        mesh = trimesh.load(path, process=False, force="mesh")
        meshes.append(
            (path.stem, np.asarray(mesh.vertices, float), np.asarray(mesh.faces, np.int64))
        )
        read_seconds.append(time.perf_counter() - t0)
    settings = ShapeSettings()
    outcomes = precompute_operators(meshes, args.cache, settings, n_jobs=args.jobs)
    total = time.perf_counter() - started
    failed = [o for o in outcomes if o.error]
    per_mesh = [o.seconds + r for o, r in zip(outcomes, read_seconds, strict=True)]
    sizes = [p.stat().st_size for p in args.cache.glob("*.npz")]
    result = {
        "n_meshes": len(paths),
        "n_failed": len(failed),
        "jobs": args.jobs,
        "seconds_per_mesh_median": statistics.median(per_mesh),
        "seconds_per_mesh_max": max(per_mesh),
        "seconds_per_mesh_mean": statistics.mean(per_mesh),
        "wall_seconds_total": total,
        "throughput_seconds_per_mesh": total / len(paths),
        "cache_bytes_per_mesh": int(statistics.median(sizes)) if sizes else 0,
        "peak_rss_mb": peak_rss_mb(),
        "settings": config_to_dict(settings),
        "commit": commit(),
        "machine": machine(),
        "command": f"python benchmarks/bench_precompute.py --jobs {args.jobs}",
    }
    write_json("precompute", result)
    update_results_section(
        "precompute",
        f"""## Precompute (issue 2)

`{result["command"]}` at commit `{result["commit"]}` on {result["machine"]}.

{len(paths)} real meshes (12,000 vertices each), default `ShapeSettings` (128 eigenpairs,
256 WKS energies, 70 connection-Laplacian eigenpairs, float32 storage), {args.jobs} worker processes.

| figure | value |
| --- | --- |
| seconds per mesh, median (read + all operators + cache write, in a worker) | {result["seconds_per_mesh_median"]:.2f} |
| seconds per mesh, max | {result["seconds_per_mesh_max"]:.2f} |
| wall time for all {len(paths)} meshes | {total:.0f} s ({result["throughput_seconds_per_mesh"]:.2f} s per mesh) |
| cache bytes per mesh | {result["cache_bytes_per_mesh"] / 1e6:.1f} MB |
| peak RSS (largest process) | {result["peak_rss_mb"]:.0f} MB |
| failures | {len(failed)} |

Target: <= 5 s per mesh everything included (the authors' code: 45-50 s and 56 MB per shape).
""",
    )
    print(result)


if __name__ == "__main__":
    main()
