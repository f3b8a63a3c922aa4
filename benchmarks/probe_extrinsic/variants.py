import numpy as np
from scipy.spatial import cKDTree

from morphvq.matching import extrinsic as X
from morphvq.matching.extrinsic import (
    ExtrinsicFit,
    NonRigidWarp,
    _kernel,
    oriented_pose,
    similarity_icp,
)


def bidir_icp(
    source,
    tree,
    target_points,
    similarity,
    size,
    widths,
    steps_per_width=3,
    regularisation=1.0,
    keep=0.9,
    n_back=3000,
    back_weight=0.5,
    seed=0,
):
    """Two-way non-rigid ICP: the package's ``nonrigid_icp`` with seeded target points pulling
    back (this probe's variant became that function; it is called here so they stay one)."""
    return X.nonrigid_icp(
        source,
        tree,
        target_points,
        similarity,
        size,
        widths=widths,
        steps_per_width=steps_per_width,
        regularisation=regularisation,
        keep=keep,
        target_samples=X.coverage_samples(target_points, n_back, seed),
        back_weight=back_weight,
    )


def cpd(
    source,
    tree,
    target_points,
    similarity,
    size,
    beta=0.05,
    lam=2.0,
    w=0.1,
    iters=50,
    n_target=3000,
    seed=0,
    tol=1e-5,
):
    Y0 = similarity.apply(source)
    rng = np.random.default_rng(seed)
    Xp = target_points[
        rng.choice(len(target_points), min(n_target, len(target_points)), replace=False)
    ]
    M, N, D = len(Y0), len(Xp), 3
    b = beta * size
    G = _kernel(Y0, Y0, b)
    W = np.zeros((M, 3))
    Y = Y0.copy()
    sigma2 = np.mean(((Xp[None] - Y[:, None]) ** 2).sum(-1)) / D
    for _ in range(iters):
        d2 = (
            np.einsum("nd,nd->n", Xp, Xp)[None]
            - 2 * Y @ Xp.T
            + np.einsum("md,md->m", Y, Y)[:, None]
        )
        P = np.exp(-np.maximum(d2, 0) / (2 * sigma2))
        c = (2 * np.pi * sigma2) ** (D / 2) * w / (1 - w) * M / N
        den = P.sum(0) + c
        P /= den[None]
        P1 = P.sum(1)
        Pt1 = P.sum(0)
        Np = P1.sum()
        PX = P @ Xp
        A = G * P1[:, None] + lam * sigma2 * np.eye(M)  # diag(P1) G + lam s2 I
        W = np.linalg.solve(A, PX - P1[:, None] * Y0)
        Y = Y0 + G @ W
        old = sigma2
        sigma2 = (
            np.einsum("n,nd,nd->", Pt1, Xp, Xp)
            - 2 * np.einsum("md,md->", PX, Y)
            + np.einsum("m,md,md->", P1, Y, Y)
        ) / (Np * D)
        sigma2 = max(sigma2, 1e-10)
        if abs(old - sigma2) / old < tol:
            break
    return NonRigidWarp(similarity, (Y0,), (b,), (W,))


def make(name, params):
    if name == "base":
        return X.extrinsic_fit

    def fit_fn(
        fmap,
        source,
        source_vertices,
        target,
        target_vertices,
        target_tree,
        size,
        *,
        mirror=None,
        samples=1000,
        widths=(0.2, 0.1, 0.05),
        **_ignored,
    ):
        source_vertices = np.asarray(source_vertices, dtype=np.float64)
        target_vertices = np.asarray(target_vertices, dtype=np.float64)
        pose, mirrored = oriented_pose(
            fmap, source, source_vertices, target, target_vertices, mirror
        )
        points = source_vertices[source.samples.samples]
        pose = similarity_icp(points, target_tree, target_vertices, pose)
        n = int(params.get("samples", samples))
        if name == "bidir":
            warp = bidir_icp(
                points[:n],
                target_tree,
                target_vertices,
                pose,
                size,
                tuple(params.get("widths", widths)),
                **params.get("kw", {}),
            )
        elif name == "cpd":
            warp = cpd(points[:n], target_tree, target_vertices, pose, size, **params.get("kw", {}))
        elif name == "cpd_then":
            warp = cpd(points[:n], target_tree, target_vertices, pose, size, **params.get("kw", {}))
        fit = float(np.mean(target_tree.query(warp.apply(points))[0])) / size
        if params.get("fit") == "sym":
            d2 = cKDTree(warp.apply(points)).query(target_vertices[target.samples.samples])[0]
            fit = 0.5 * fit + 0.5 * float(np.mean(d2)) / size
        return ExtrinsicFit(warp, mirrored, fit, source_vertices, target_tree)

    return fit_fn
