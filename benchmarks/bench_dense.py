"""Quality of the dense correspondence behind ``morphvq semilandmarks`` (issue 11).

On the mandibles (test103) and the skulls, with WKS descriptors (no training):

- cycle consistency: points of A carried A->B->C->A, distance to where they started, relative
  to the specimen size sqrt(area of A), over a sample of triples;
- coverage: fraction of the target's area within the reference sampling's covering radius
  (scaled by the size ratio) of the carried reference points (a folding map leaves holes);
- the expert landmarks of the reference carried by the same dense maps (`carry_points`, no
  local transfer), scored against the experts with the paper's metric;
- a DeCAL-like baseline: thin-plate-spline warp of the reference by the fixed landmarks, then
  the closest point on the target, scored leave-one-landmark-out (with all landmarks the warp
  interpolates them exactly).

Points are carried by the correspondence users get (`morphvq.matching.dense`, what
`correspond` writes): on symmetric bones (skulls) the reference is posed, mirrored back when
the intrinsic map swaps sides, and deformed onto the target; elsewhere the intrinsic map.
``--carry intrinsic`` measures the spectral maps alone (as before the symmetric-aware maps).

Run: ``nice -n 19 .venv/bin/python benchmarks/bench_dense.py > benchmarks/logs/dense.log 2>&1``
(writes results/dense.json and the RESULTS.md section). With ``--only`` or ``--carry
intrinsic``, only results/dense_<only>_<carry>.json is written, RESULTS.md is left alone.
"""

from __future__ import annotations

import argparse
import sys
import time
from pathlib import Path

import numpy as np
from _common import ROOT, commit, machine, require_data, update_results_section, write_json
from _workdirs import CACHE, prepared
from scipy.interpolate import RBFInterpolator
from scipy.spatial import cKDTree

from morphvq.config import LandmarkConfig
from morphvq.evaluation.loading import load_landmark_folder
from morphvq.evaluation.metrics import evaluate_sets
from morphvq.geometry.mesh_check import specimen_size
from morphvq.io.landmarks import LandmarkSet
from morphvq.matching.dense import DenseSettings, dense_correspondence
from morphvq.matching.surface import MeshSurface
from morphvq.workflow.correspond import matcher_from_config
from morphvq.workflow.descriptors import DescriptorSource
from morphvq.workflow.semilandmarks import carry_points, farthest_point_sampling
from morphvq.workflow.workdir import WorkDir

SKULL_DIR = ROOT.parent / "shared" / "data" / "mouse_skull"


def _area(mesh) -> tuple[float, np.ndarray]:
    v, f = np.asarray(mesh.vertices, float), np.asarray(mesh.faces)
    face_area = 0.5 * np.linalg.norm(
        np.cross(v[f[:, 1]] - v[f[:, 0]], v[f[:, 2]] - v[f[:, 0]]), axis=1
    )
    vertex_area = np.zeros(len(v))
    for k in range(3):
        np.add.at(vertex_area, f[:, k], face_area / 3.0)
    return float(face_area.sum()), vertex_area


class Dense:
    """Sides, meshes and maps of one work directory, computed once each."""

    def __init__(self, work_dir: Path, config: LandmarkConfig, intrinsic: bool = False):
        self.work = WorkDir(work_dir).load()
        self.source = DescriptorSource(self.work, None)
        self.matcher = matcher_from_config(config)
        # "intrinsic": no mirror check and no extrinsic step, the spectral maps alone.
        self.settings = (
            DenseSettings(symmetry="off", extrinsic="off")
            if intrinsic
            else DenseSettings.from_config(config)
        )
        self.seed = int(config.random_state)
        self.sides, self.meshes, self.maps, self.mirrors, self.sizes = {}, {}, {}, {}, {}

    def side(self, s):
        if s not in self.sides:
            ops = self.work.operators(s)
            self.sides[s] = self.matcher.shape(ops, self.source.get(s, ops), self.seed)
            self.meshes[s] = self.work.mesh(s)
        return self.sides[s]

    def mirror(self, s):
        if s not in self.mirrors:
            self.mirrors[s] = self.settings.mirror(self.meshes[s].vertices, self.seed)
        return self.mirrors[s]

    def size(self, s):
        if s not in self.sizes:
            self.sizes[s] = specimen_size(self.meshes[s].vertices, self.meshes[s].faces)
        return self.sizes[s]

    def correspondence(self, a, b):
        """What ``correspond`` computes for reference ``a`` and target ``b``."""
        if (a, b) not in self.maps:
            sa, sb = self.side(a), self.side(b)
            fmap = self.matcher.fmaps([sa], sb)[0]
            ma, mb = self.meshes[a], self.meshes[b]
            self.maps[a, b] = dense_correspondence(
                fmap,
                sa,
                ma.vertices,
                sb,
                mb.vertices,
                self.size(a),
                mirror=self.mirror(b),
                settings=self.settings,
            )
        return self.maps[a, b]

    def carry(self, a, b, points):
        dense = self.correspondence(a, b)
        ma, mb = self.meshes[a], self.meshes[b]
        return carry_points(ma.vertices, points, dense.images, mb.vertices, mb.faces)


def _evaluate(name, work_dir, truth_dir, n_targets, n_triples, n_points, rng, intrinsic) -> dict:
    dense = Dense(work_dir, LandmarkConfig(), intrinsic=intrinsic)
    truth = load_landmark_folder(truth_dir)
    ids = [s for s in dense.work.specimen_ids() if s in truth]
    reference, targets = ids[0], ids[1 : 1 + n_targets]
    print(f"[{name}] reference {reference}, {len(targets)} targets", flush=True)
    started = time.perf_counter()
    dense.side(reference)
    ref_mesh = dense.meshes[reference]
    chosen = farthest_point_sampling(ref_mesh.vertices, n_points)
    ref_points = np.asarray(ref_mesh.vertices, float)[chosen]
    ref_area, _ = _area(ref_mesh)
    covering = float(np.percentile(cKDTree(ref_points).query(ref_mesh.vertices)[0], 95))
    setup = time.perf_counter() - started

    per_target_s, coverage, dense_sets, tps_sets, truth_sets = [], [], {}, {}, {}
    ref_lm = truth[reference].to_frame("LPS")
    for t in targets:
        t0 = time.perf_counter()
        carried = dense.carry(reference, t, ref_points)  # one specimen's semilandmarks
        per_target_s.append(time.perf_counter() - t0)
        mesh = dense.meshes[t]
        area, vertex_area = _area(mesh)
        radius = covering * np.sqrt(area / ref_area)
        near = cKDTree(carried).query(mesh.vertices)[0] <= radius
        coverage.append(float(vertex_area[near].sum() / area))
        # Expert landmarks through the same dense map (no local transfer).
        via = dense.carry(reference, t, ref_lm.points)
        own = truth[t].to_frame("LPS")
        dense_sets[t] = LandmarkSet(via, ref_lm.labels, name=t)
        truth_sets[t] = own
        # DeCAL-like: TPS warp by the other fixed landmarks, then closest point on the target.
        surface = MeshSurface(mesh.vertices, mesh.faces)
        warped = np.empty_like(ref_lm.points)
        for j in range(len(ref_lm)):
            keep = np.arange(len(ref_lm)) != j
            warp = RBFInterpolator(
                ref_lm.points[keep], own.points[keep], kernel="thin_plate_spline"
            )
            warped[j] = warp(ref_lm.points[j : j + 1])[0]
        tps_sets[t] = LandmarkSet(surface.project(warped)[0], ref_lm.labels, name=t)
        flags = dense.correspondence(reference, t)
        print(
            f"[{name}] {t}: {per_target_s[-1]:.2f} s, coverage {coverage[-1]:.3f}, "
            f"symmetric {flags.symmetric}, mirrored {flags.mirrored}, refined {flags.refined}",
            flush=True,
        )
    via_dense = evaluate_sets(dense_sets, truth_sets, method="dense maps")
    tps = evaluate_sets(tps_sets, truth_sets, method="TPS + closest point (LOO)")

    cycle = []
    pool = [reference, *targets]
    for _ in range(n_triples):
        a, b, c = rng.choice(len(pool), 3, replace=False)
        a, b, c = pool[a], pool[b], pool[c]
        dense.side(a)
        mesh_a = dense.meshes[a]
        pts = np.asarray(mesh_a.vertices, float)[farthest_point_sampling(mesh_a.vertices, 200)]
        back = dense.carry(c, a, dense.carry(b, c, dense.carry(a, b, pts)))
        size = np.sqrt(_area(mesh_a)[0])
        cycle.append(float(np.median(np.linalg.norm(back - pts, axis=1)) / size))
        print(f"[{name}] cycle {a}->{b}->{c}->{a}: {cycle[-1]:.4f}", flush=True)
    maps = [dense.correspondence(reference, t) for t in targets]
    return {
        "reference": reference,
        "targets": targets,
        "carry": "intrinsic" if intrinsic else "symmetric-aware",
        "dense_settings": dense.settings.params(),
        "symmetric": [m.symmetric for m in maps],
        "mirrored": [m.mirrored for m in maps],
        "refined": [m.refined for m in maps],
        "n_points": n_points,
        "cycle_error_rel": float(np.median(cycle)),
        "cycle_error_rel_per_triple": cycle,
        "coverage": float(np.median(coverage)),
        "coverage_min": float(np.min(coverage)),
        "coverage_radius_mm_reference": covering,
        "landmarks_via_dense_rmse_mm": via_dense.mean_mm,
        "landmarks_via_dense_per_landmark_mm": [float(v) for v in via_dense.per_landmark_mm],
        "tps_baseline_rmse_mm": tps.mean_mm,
        "tps_baseline_per_landmark_mm": [float(v) for v in tps.per_landmark_mm],
        "semilandmark_seconds_per_specimen": float(np.mean(per_target_s))
        + setup / max(len(targets), 1),
    }


def main() -> None:
    parser = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    parser.add_argument("--mandible-targets", type=int, default=10)
    parser.add_argument("--skulls", type=int, default=5, help="specimens, reference included")
    parser.add_argument("--triples", type=int, default=8)
    parser.add_argument("--points", type=int, default=500)
    parser.add_argument(
        "--only", choices=("mandibles", "skulls"), help="one data set (RESULTS.md untouched)"
    )
    parser.add_argument(
        "--carry",
        choices=("symmetric", "intrinsic"),
        default="symmetric",
        help="symmetric-aware maps (what correspond gives) or the spectral maps alone",
    )
    parser.add_argument(
        "--skull-work",
        type=Path,
        default=CACHE / "work_skull12000",
        help="prepared skull work directory (bench_skull.py prepares it)",
    )
    args = parser.parse_args()
    data = require_data()
    intrinsic = args.carry == "intrinsic"
    rng = np.random.default_rng(0)
    started = time.perf_counter()
    results = {}
    if args.only in (None, "mandibles"):
        mandible_work = CACHE / "work_test103"
        if not (mandible_work / "manifest.json").exists():
            mandible_work = prepared("test103", data / "test103" / "meshes")
        results["mandibles"] = _evaluate(
            "mandibles",
            mandible_work,
            data / "test103" / "landmarks",
            args.mandible_targets,
            args.triples,
            args.points,
            rng,
            intrinsic,
        )  # fmt: skip
    else:
        # The triples the mandibles would have drawn, so the skulls get the same as in a full run.
        for _ in range(args.triples):
            rng.choice(1 + args.mandible_targets, 3, replace=False)
    skull_work = args.skull_work
    if (
        args.only in (None, "skulls")
        and (skull_work / "manifest.json").exists()
        and SKULL_DIR.is_dir()
    ):
        results["skulls"] = _evaluate(
            "skulls", skull_work, SKULL_DIR / "landmarks",
            args.skulls - 1, args.triples, args.points, rng, intrinsic,
        )  # fmt: skip
    if not results:
        print("no data set to run")
        raise SystemExit(0)
    m = results.get("mandibles") or next(iter(results.values()))
    payload = {
        "cycle_error_rel": m["cycle_error_rel"],
        "landmarks_via_dense_rmse_mm": m["landmarks_via_dense_rmse_mm"],
        "tps_baseline_rmse_mm": m["tps_baseline_rmse_mm"],
        "semilandmark_seconds_per_specimen": m["semilandmark_seconds_per_specimen"],
        "commit": commit(),
        "machine": machine(),
        "descriptors": "wks",
        "carry": args.carry,
        "options": {k: str(v) if isinstance(v, Path) else v for k, v in vars(args).items()},
        "seconds": time.perf_counter() - started,
        "datasets": results,
    }
    partial = args.only is not None or intrinsic
    write_json(f"dense_{args.only or 'all'}_{args.carry}" if partial else "dense", payload)
    rows = [
        "| data | targets | cycle A->B->C->A / sqrt(area) (median) | coverage (median, min) "
        "| landmarks via dense maps, RMSE mm | TPS + closest point (leave one out), RMSE mm "
        "| s per specimen |",
        "| --- | --- | --- | --- | --- | --- | --- |",
    ]
    for key, r in results.items():
        rows.append(
            f"| {key} | {len(r['targets'])} | {r['cycle_error_rel']:.4f} "
            f"| {r['coverage']:.3f}, {r['coverage_min']:.3f} "
            f"| {r['landmarks_via_dense_rmse_mm']:.3f} | {r['tps_baseline_rmse_mm']:.3f} "
            f"| {r['semilandmark_seconds_per_specimen']:.2f} |"
        )
    markdown = "\n".join(
        [
            "## Dense correspondence (semilandmarks)",
            "",
            f"Command: `nice -n 19 .venv/bin/python benchmarks/bench_dense.py"
            f"{''.join(' ' + a for a in sys.argv[1:])}` "
            f"({args.mandible_targets} mandible targets, {args.skulls} skulls, "
            f"{args.triples} triples, {args.points} points; WKS descriptors, no training). "
            f"Commit {payload['commit']}; machine: {payload['machine']}; "
            f"{payload['seconds']:.0f} s in all, niced while other benchmarks ran.",
            "",
            *rows,
            "",
            "Cycle: median over 200 points and then over triples of the distance after "
            "A->B->C->A, divided by sqrt(surface area of A). Coverage: share of the target's "
            "area within the reference sampling's 95th-percentile covering radius (scaled by "
            "size) of the carried points. Landmarks: the reference's expert landmarks carried "
            "by the same dense maps (no local transfer), paper metric (per landmark, RMSE over "
            "x, y, z, averaged). TPS baseline (DeCAL-like): warp by the other fixed landmarks, "
            "closest point on the target; it uses the target's expert landmarks, the dense maps "
            "do not. Seconds per specimen: descriptors, map and carrying 500 points.",
        ]
    )
    if not partial:
        update_results_section("dense", markdown)
    print(markdown)


if __name__ == "__main__":
    main()
