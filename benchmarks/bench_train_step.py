"""Seconds per shape (DiffusionNet forward+backward) and per pair (maps + loss) of a step.

Usage::

    python benchmarks/bench_train_step.py --synthetic 4 --n-vertices 2000
    python benchmarks/bench_train_step.py \
        --meshes "/work/shared/data/mouse_mandible/train30/*.ply" \
        --limit 4 --configs 128x4 256x6

For each network config ``WIDTHxBLOCKS`` it times, on ``--threads`` threads:
- ``shape_s``: forward + backward of the network on one shape (median over repeats);
- ``pair_s``: all functional-map branches + loss + their backward, per ordered pair, measured
  on a full batch of ``--batch`` shapes with the network output fixed (so it isolates pairs);
- ``step_s``: a whole training step (m shapes, m(m-1) pairs, optimizer) and peak RSS.
It also compares the sampled soft maps with the dense ones on the smallest shape.
"""

from __future__ import annotations

import argparse
import glob
import resource
import statistics
import time

import numpy as np
import torch

from morphvq.config import LossWeights, NetworkConfig, ShapeSettings, TrainConfig
from morphvq.geometry.precompute import compute_operators
from morphvq.nn import (
    DiffusionNet,
    input_features,
    pairwise_maps,
    spectral_coefficients,
    to_tensors,
    unsupervised_loss,
)
from morphvq.nn.fmap_layers import sample_basis, soft_fmaps


def _load(args, settings):
    if args.meshes:
        import trimesh

        operators = []
        for path in sorted(glob.glob(args.meshes))[: args.limit]:
            mesh = trimesh.load(path, process=False)
            operators.append(compute_operators(mesh.vertices, mesh.faces, settings, path))
        return operators
    from morphvq.geometry.synthetic import make_specimens

    specimens = make_specimens(args.synthetic, n_vertices=args.n_vertices, random_state=0)
    return [compute_operators(s.vertices, s.faces, settings) for s in specimens]


def _median_time(function, repeats):
    times = []
    for _ in range(repeats):
        start = time.perf_counter()
        function()
        times.append(time.perf_counter() - start)
    return statistics.median(times)


def _peak_rss_mb() -> float:
    return resource.getrusage(resource.RUSAGE_SELF).ru_maxrss / 1024


def bench_config(operators, settings, network, train, repeats):
    shapes = [
        to_tensors(
            o,
            input_features(o, network, settings),
            "cpu",
            max(network.n_diffusion_basis, train.n_fmap_basis),
            train.n_complex_fmap_basis,
        )
        for o in operators[: train.batch_shapes]
    ]
    torch.manual_seed(0)
    model = DiffusionNet(network, shapes[0].features.shape[1])
    optimizer = torch.optim.Adam(model.parameters(), lr=1e-4)

    def shape_pass():
        model.zero_grad()
        model(shapes[0]).square().mean().backward()

    shape_pass()  # warm-up (allocator, thread pool)
    shape_s = _median_time(shape_pass, repeats)
    rng = np.random.default_rng(0)
    fixed = [torch.randn(s.n_vertices, network.out_channels, requires_grad=True) for s in shapes]

    def pairs_pass():
        maps = pairwise_maps(
            fixed,
            shapes,
            n_basis=train.n_fmap_basis,
            n_complex_basis=train.n_complex_fmap_basis,
            lam=train.fmap_lambda,
            gamma=train.resolvent_gamma,
            alpha=50.0,
            n_samples=train.n_soft_samples,
            rng=rng,
        )
        unsupervised_loss(maps, train.losses)["total"].backward()

    m = len(shapes)
    pair_s = _median_time(pairs_pass, repeats) / (m * (m - 1))

    def step():
        optimizer.zero_grad()
        features = [model(s) for s in shapes]
        maps = pairwise_maps(
            features,
            shapes,
            n_basis=train.n_fmap_basis,
            n_complex_basis=train.n_complex_fmap_basis,
            lam=train.fmap_lambda,
            gamma=train.resolvent_gamma,
            alpha=50.0,
            n_samples=train.n_soft_samples,
            rng=rng,
        )
        unsupervised_loss(maps, train.losses)["total"].backward()
        optimizer.step()

    step_s = _median_time(step, max(1, repeats // 2))
    n_params = sum(p.numel() for p in model.parameters())
    return shape_s, pair_s, step_s, n_params


def soft_map_check(operators, settings, train):
    """Dense (all vertices) versus sampled soft maps on one shape pair: time and difference."""
    network = NetworkConfig()
    a, b = (
        to_tensors(o, input_features(o, network, settings), "cpu", train.n_fmap_basis, 1)
        for o in operators[:2]
    )
    k = train.n_fmap_basis
    projection = torch.randn(a.features.shape[1], 64, generator=torch.Generator().manual_seed(0))
    fa, fb = a.features @ projection, b.features @ projection
    ca, cb = spectral_coefficients(fa, a, k), spectral_coefficients(fb, b, k)
    rng = np.random.default_rng(0)
    results = {}
    n_sampled = min(train.n_soft_samples, min(a.n_vertices, b.n_vertices) // 2)
    for label, n_samples in (("dense", 10**9), ("sampled", n_sampled)):
        sa, sb = sample_basis(a, k, n_samples, rng), sample_basis(b, k, n_samples, rng)
        start = time.perf_counter()
        hat, _ = soft_fmaps(sa.basis @ ca, sb.basis @ cb, sa, sb, alpha=50.0)
        results[label] = (time.perf_counter() - start, hat, len(sa.indices))
    dense, sampled = results["dense"][1], results["sampled"][1]
    relative = float((dense - sampled).norm() / dense.norm())
    print(
        f"soft maps: dense {results['dense'][2]} pts {results['dense'][0]:.3f} s, "
        f"sampled {results['sampled'][2]} pts {results['sampled'][0]:.3f} s, "
        f"relative difference of C_hat {relative:.3f}"
    )


def main() -> None:
    parser = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    parser.add_argument("--meshes", help="glob of .ply/.obj meshes (real data)")
    parser.add_argument("--limit", type=int, default=4)
    parser.add_argument("--synthetic", type=int, default=4)
    parser.add_argument("--n-vertices", type=int, default=2000)
    parser.add_argument("--configs", nargs="+", default=["64x2", "128x4"])
    parser.add_argument("--batch", type=int, default=4)
    parser.add_argument("--n-soft-samples", type=int, default=2000)
    parser.add_argument("--threads", type=int, default=2)
    parser.add_argument("--repeats", type=int, default=3)
    parser.add_argument("--device", default="cpu")
    args = parser.parse_args()
    torch.set_num_threads(args.threads)
    settings = ShapeSettings()
    start = time.perf_counter()
    operators = _load(args, settings)
    print(
        f"{len(operators)} shapes, {[o.n_vertices for o in operators]} vertices, "
        f"operators in {time.perf_counter() - start:.1f} s, threads={args.threads}"
    )
    train = TrainConfig(
        batch_shapes=min(args.batch, len(operators)),
        n_soft_samples=args.n_soft_samples,
        losses=LossWeights(),
    )
    print(
        f"{'config':>8} {'params':>9} {'shape_s':>8} {'pair_s':>8} {'step_s':>8} "
        f"{'pairs/step':>10} {'peak_rss_MB':>11}"
    )
    for spec in args.configs:
        width, blocks = (int(x) for x in spec.lower().split("x"))
        network = NetworkConfig(width=width, n_blocks=blocks)
        shape_s, pair_s, step_s, n_params = bench_config(
            operators, settings, network, train, args.repeats
        )
        m = train.batch_shapes
        print(
            f"{spec:>8} {n_params:>9} {shape_s:8.3f} {pair_s:8.4f} {step_s:8.3f} "
            f"{m * (m - 1):>10} {_peak_rss_mb():11.0f}"
        )
    soft_map_check(operators, settings, train)


if __name__ == "__main__":
    main()
