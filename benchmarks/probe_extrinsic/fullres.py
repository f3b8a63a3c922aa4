"""Local ICP refined on the full-resolution meshes (after the package's 12,000-vertex step).

For each target (7) and template (20): the package's estimate (extrinsic fit, snapped images,
local ICP at 12,000 vertices) and the same landmark's patch refined by local ICP against the
full-resolution target (patches from the full-resolution template, ``fullres_meshes.py``),
starting from the 12,000-vertex fit or from the map's local rigid fit. Scored offline by
``fullres_score.py``.
"""

import dataclasses
import os
import pickle
import sys
import time
from multiprocessing import Pool
from pathlib import Path

import numpy as np
from scipy.spatial import cKDTree

sys.path.insert(0, str(Path(__file__).resolve().parents[1]))
from _workdirs import CACHE

from morphvq.matching import transfer as TR
from morphvq.matching.extrinsic import extrinsic_fit

TAG = os.environ.get("PROBE_TAG", "wks")
C = pickle.load(open(CACHE / f"probe_{TAG}.pkl", "rb"))
ids, est = C["ids"], C["est"]
if not hasattr(est, "extrinsic_coverage"):  # pickled before the setting existed
    est.extrinsic_coverage = 0.5
TARGETS = os.environ.get("PROBE_TARGETS", "MOLF,SPRET,C57BLKS,LEWES,A_J,NZB,BUB").split(",")
RADII = (0.5, 1.0)  # full-resolution patch radius, multiples of the package's patch radius
MAX_PATCH = 256


def full(sid):
    data = np.load(CACHE / "fullres" / f"{sid}.npz")
    return data["vertices"], data["faces"]


def full_patches(template, vertices, factor, seed=0):
    """Full-resolution template vertices within ``factor`` x the package's patch radius."""
    real = template.patch_weights > 0
    radius = np.max(
        np.where(
            real, np.linalg.norm(template.patch_mm - template.landmarks_mm[:, None], axis=2), 0
        )
    )
    tree = cKDTree(vertices)
    rng = np.random.default_rng(seed)
    n = len(template.landmarks_mm)
    patch = np.repeat(template.landmarks_mm[:, None], MAX_PATCH, axis=1).copy()
    weights = np.zeros((n, MAX_PATCH))
    for row, ball in enumerate(tree.query_ball_point(template.landmarks_mm, r=factor * radius)):
        ball = np.asarray(ball, dtype=np.int64)
        if len(ball) > MAX_PATCH:
            ball = np.sort(rng.choice(ball, MAX_PATCH, replace=False))
        patch[row, : len(ball)] = vertices[ball]
        weights[row, : len(ball)] = 1.0
    return patch, weights, radius


def one(sid):
    t = ids.index(sid)
    target = dataclasses.replace(est._as_target(t), mirror=C["out"][sid]["mirror"])
    tree = target.surface.tree
    full_tree = cKDTree(full(sid)[0])
    rows = {}
    for i, fmap in C["out"][sid]["fmaps"].items():
        side, template = est.sides_[i], est.templates_[i]
        fit = extrinsic_fit(
            fmap,
            side.spectral,
            side.vertices_mm,
            target.spectral,
            target.vertices_mm,
            tree,
            est.size_,
            mirror=target.mirror,
            coverage=0.5,
            steps=6,
        )
        snap = target.vertices_mm[fit.images(template.query_vertices)]
        opts = TR.TransferOptions(1, tree, 8, 0.3)
        rot0, tr0, source, images, weights = TR._local_fit(template, snap, opts)
        rot, tr = TR._refine_icp(
            template.patch_mm,
            template.patch_weights,
            source,
            images,
            weights,
            rot0,
            tr0,
            tree,
            8,
            0.3,
        )
        row = dict(fit=fit.fit, snap=TR.apply_rigid(rot, tr, template.landmarks_mm))
        row["state"] = (rot0, tr0, rot, tr, source, images, weights)
        tverts = full(ids[i])[0]
        for factor in RADII:
            patch, pw, _ = full_patches(template, tverts, factor)
            fine = dataclasses.replace(template, patch_mm=patch, patch_weights=pw)
            for anchor in (0.3, 0.1):
                r2, t2 = TR._refine_icp(
                    fine.patch_mm,
                    fine.patch_weights,
                    source,
                    images,
                    weights,
                    rot,
                    tr,
                    full_tree,
                    8,
                    anchor,
                )
                row[f"full{factor}a{anchor}"] = TR.apply_rigid(r2, t2, template.landmarks_mm)
            r3, t3 = TR._refine_icp(
                fine.patch_mm,
                fine.patch_weights,
                source,
                images,
                weights,
                rot0,
                tr0,
                full_tree,
                8,
                0.3,
            )
            row[f"direct{factor}"] = TR.apply_rigid(r3, t3, template.landmarks_mm)
        rows[i] = row
    return sid, rows


if __name__ == "__main__":
    t0 = time.time()
    with Pool(2) as pool:
        res = dict(pool.map(one, TARGETS, chunksize=1))
    pickle.dump(res, open(CACHE / f"probe_fullres_{sys.argv[1]}.pkl", "wb"))
    print("done", time.time() - t0)
