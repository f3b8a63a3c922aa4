"""Per-pair cost and leave-one-out accuracy of landmark transfer on the real mandibles.

Usage::

    OPENBLAS_NUM_THREADS=1 python benchmarks/bench_landmark_pairs.py --specimens 2
    python benchmarks/bench_landmark_pairs.py --specimens 63 --loo --n-jobs 2

Spectral data (128 eigenpairs, WKS) are cached under ``--cache`` (default /tmp); the metric is
the paper's: per specimen and landmark, euclidean error / sqrt(3), averaged.
"""

from __future__ import annotations

import argparse
import pickle
import time
from pathlib import Path
from types import SimpleNamespace

import numpy as np

from morphvq.geometry.descriptors import wks
from morphvq.geometry.laplacian import laplacian_and_mass
from morphvq.geometry.precompute import normalize_unit_area
from morphvq.geometry.spectral import generalized_eigenpairs
from morphvq.io.landmarks import LandmarkSet
from morphvq.matching.combine import COMBINE_METHODS, combine_estimates
from morphvq.matching.estimator import LandmarkTransfer
from morphvq.matching.quality import quality_weights

DATA = Path(__file__).resolve().parents[2] / "shared" / "data" / "mouse_mandible" / "test103"


def read_fcsv(path: Path) -> np.ndarray:
    rows = [line.split(",") for line in path.read_text().splitlines() if not line.startswith("#")]
    return np.array([[float(r[1]), float(r[2]), float(r[3])] for r in rows])


def load(name: str, cache: Path) -> dict:
    path = cache / f"morphvq_bench_{name}.pkl"
    if path.exists():
        return pickle.loads(path.read_bytes())
    import trimesh

    mesh = trimesh.load(DATA / "meshes" / f"{name}_Model.ply", process=False)
    vertices, faces = np.asarray(mesh.vertices), np.asarray(mesh.faces)
    normalized, _, _ = normalize_unit_area(vertices, faces)
    stiffness, mass = laplacian_and_mass(normalized, faces, "cotan")
    evals, evecs = generalized_eigenpairs(stiffness, mass, 128, 1e-8)
    record = dict(
        vertices=vertices,
        faces=faces,
        evals=evals.astype(np.float32),
        evecs=evecs.astype(np.float32),
        mass=np.asarray(mass, dtype=np.float32),
        wks=wks(evals, evecs).astype(np.float32),
        landmarks=read_fcsv(DATA / "landmarks" / f"{name}_Landmarks_GT.fcsv"),
    )
    path.write_bytes(pickle.dumps(record))
    return record


def main() -> None:
    parser = argparse.ArgumentParser()
    parser.add_argument("--specimens", type=int, default=2)
    parser.add_argument("--loo", action="store_true")
    parser.add_argument("--n-jobs", type=int, default=1)
    parser.add_argument("--cache", type=Path, default=Path("/tmp"))
    parser.add_argument("--transfer", default="local_rigid")
    parser.add_argument("--samples", type=int, default=1000)
    parser.add_argument("--step", type=int, default=5)
    parser.add_argument("--neighbors", type=int, default=32)
    parser.add_argument("--n-basis", type=int, default=35)
    args = parser.parse_args()
    names = sorted(p.name.split("_Landmarks")[0] for p in (DATA / "landmarks").glob("*.fcsv"))
    records = [load(n, args.cache) for n in names[: args.specimens]]
    operators = [
        SimpleNamespace(
            evals=r["evals"], evecs=r["evecs"], mass=r["mass"], n_vertices=len(r["mass"])
        )
        for r in records
    ]
    truth = np.stack([r["landmarks"] for r in records])
    estimator = LandmarkTransfer(
        n_basis=args.n_basis,
        transfer=args.transfer,
        zoomout_samples=args.samples,
        zoomout_step=args.step,
        max_neighbors=args.neighbors,
    )
    started = time.perf_counter()
    estimator.fit(
        operators,
        [r["vertices"] for r in records],
        [r["faces"] for r in records],
        [
            LandmarkSet(r["landmarks"], [str(i + 1) for i in range(13)], name=n)
            for r, n in zip(records, names, strict=False)
        ],
        [r["wks"] for r in records],
    )
    print(f"fit: {time.perf_counter() - started:.2f} s for {len(records)} templates")
    if not args.loo:
        target = estimator.sides_[1]
        estimator._predict_side(target, exclude=[1])  # warm-up
        repeats = 10
        started = time.perf_counter()
        for _ in range(repeats):
            prediction = estimator._predict_side(target, exclude=[1])
        per_pair = (time.perf_counter() - started) / repeats
        error = np.linalg.norm(prediction.points_mm - truth[1], axis=1) / np.sqrt(3)
        print(
            f"one pair (template 0 -> target 1): {1000 * per_pair:.1f} ms, RMSE {error.mean():.3f}"
        )
        return
    started = time.perf_counter()
    result = estimator.leave_one_out(n_jobs=args.n_jobs)
    elapsed = time.perf_counter() - started
    pairs = len(records) * (len(records) - 1)
    print(
        f"leave-one-out: {elapsed:.1f} s for {pairs} pairs ({1000 * elapsed / pairs:.1f} ms/pair)"
    )
    for method in COMBINE_METHODS:
        points = np.stack(
            [
                combine_estimates(
                    result.estimates[t], method, quality_weights(result.map_error[t])
                )[0]
                for t in range(len(records))
            ]
        )
        rmse = np.linalg.norm(points - truth, axis=2) / np.sqrt(3)
        print(f"{method:>17}: RMSE {rmse.mean():.4f} mm; per landmark {np.round(rmse.mean(0), 3)}")
    rmse = np.linalg.norm(result.points_mm - truth, axis=2) / np.sqrt(3)
    print(f"estimator output (projected, combine={estimator.combine}): RMSE {rmse.mean():.4f} mm")
    print(
        f"flags: {int(result.landmark_flags.sum())} landmark, {int(result.specimen_flags.sum())} "
        f"specimen, {int(result.suspicious.sum())} suspicious template landmarks"
    )
    np.save(args.cache / "morphvq_loo_estimates.npy", result.estimates)
    np.save(args.cache / "morphvq_loo_truth.npy", truth)


if __name__ == "__main__":
    main()
