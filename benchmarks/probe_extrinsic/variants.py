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
    if name == "anchored":
        return make_anchored(params)
    if name == "both":
        return make_both(params)
    if name == "dense":
        return make_dense(params)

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


def anchored_icp(
    source,
    tree,
    target_points,
    similarity,
    size,
    widths,
    anchors,
    steps_per_width=6,
    regularisation=1.0,
    keep=0.9,
    n_back=3000,
    back_weight=0.5,
    anchor_weight=1.0,
    anchor_widths=1,
    anchor_keep=0.5,
    seed=0,
):
    """Two-way non-rigid ICP whose coarse widths also follow the map's own correspondences.

    ``anchors`` (n, 3): the target points the intrinsic map sends the source samples to. At
    the first ``anchor_widths`` widths, each sample's pull is blended with its anchor's pull
    (weight ``anchor_weight``), for the ``anchor_keep`` fraction of anchors that the pose
    explains best (the map is wrong in places)."""
    back = X.coverage_samples(target_points, n_back, seed)
    moved = similarity.apply(source)
    anchor_residual = np.linalg.norm(anchors - moved, axis=1)
    trusted = anchor_residual <= np.quantile(anchor_residual, anchor_keep)
    centres, used, coefficients = [], [], []
    for level, fraction in enumerate(widths):
        width = fraction * size
        for _ in range(steps_per_width):
            distance, nearest = tree.query(moved)
            residual = target_points[nearest] - moved
            weight = (distance <= np.quantile(distance, keep)).astype(np.float64)
            residual, weight = X._with_backward_pulls(
                moved, residual, weight, back, keep, back_weight
            )
            if level < anchor_widths:
                aw = anchor_weight * trusted
                residual = (
                    weight[:, None] * residual + aw[:, None] * (anchors - moved)
                ) / np.maximum(weight + aw, 1e-12)[:, None]
                weight = weight + aw
            kernel = _kernel(moved, moved, width)
            system = weight[:, None] * kernel + regularisation * np.eye(len(moved))
            coefficient = np.linalg.solve(system, weight[:, None] * residual)
            centres.append(moved.copy())
            used.append(width)
            coefficients.append(coefficient)
            moved = moved + kernel @ coefficient
    return NonRigidWarp(similarity, tuple(centres), tuple(used), tuple(coefficients))


def make_anchored(params):
    from morphvq.matching.spectral import SpectralMatcher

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
        sample_rows = source.samples.samples
        images = SpectralMatcher.images(fmap, source, target, sample_rows)
        if mirrored:
            images = mirror[images]
        points = source_vertices[sample_rows]
        pose = similarity_icp(points, target_tree, target_vertices, pose)
        n = int(params.get("samples", samples))
        warp = anchored_icp(
            points[:n],
            target_tree,
            target_vertices,
            pose,
            size,
            tuple(params.get("widths", widths)),
            target_vertices[images[:n]],
            **params.get("kw", {}),
        )
        fit = float(np.mean(target_tree.query(warp.apply(points))[0])) / size
        return ExtrinsicFit(warp, mirrored, fit, source_vertices, target_tree)

    return fit_fn


def make_both(params):
    """Both orientations registered (direct and mirrored map), the better final fit kept."""
    from morphvq.matching.spectral import SpectralMatcher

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
        rows = source.samples.samples
        images = SpectralMatcher.images(fmap, source, target, rows)
        points = source_vertices[rows]
        back = X.coverage_samples(target_vertices)
        options = [(images, False)] + ([] if mirror is None else [(mirror[images], True)])
        best = None
        for imgs, mirrored in options:
            pose, _ = X.robust_similarity(points, target_vertices[imgs])
            pose = similarity_icp(points, target_tree, target_vertices, pose)
            warp = X.nonrigid_icp(
                points[:samples],
                target_tree,
                target_vertices,
                pose,
                size,
                widths=tuple(widths),
                steps_per_width=6,
                target_samples=back,
                back_weight=0.5,
            )
            fit = float(np.mean(target_tree.query(warp.apply(points))[0])) / size
            if best is None or fit < best[2]:
                best = (warp, mirrored, fit)
        return ExtrinsicFit(best[0], best[1], best[2], source_vertices, target_tree)

    return fit_fn


def make_dense(params):
    """The default step with ``n`` seeded random template vertices steering the deformation
    (instead of the 1,000 ZoomOut samples), and optionally other widths."""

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
        steering = X.coverage_samples(source_vertices, int(params.get("n", 1500)), 1)
        warp = X.nonrigid_icp(
            steering,
            target_tree,
            target_vertices,
            pose,
            size,
            widths=tuple(params.get("widths", widths)),
            steps_per_width=6,
            target_samples=X.coverage_samples(target_vertices),
            back_weight=0.5,
        )
        fit = float(np.mean(target_tree.query(warp.apply(points))[0])) / size
        return ExtrinsicFit(warp, mirrored, fit, source_vertices, target_tree)

    return fit_fn
