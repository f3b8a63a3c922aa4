"""Per-pair evidence for the local transfer: several transfers and per-landmark local fits.

For each target (7) and template (20), after the package's extrinsic step: the current
estimate (snapped images + local ICP), local ICP from the unsnapped deformed positions, the
deformed landmark itself, and per-landmark residuals (ICP patch, deformed patch), so that
per-landmark template selection can be scored offline (local_score.py).
"""

import pickle
import sys
import time
from multiprocessing import Pool
from pathlib import Path

import numpy as np

sys.path.insert(0, str(Path(__file__).resolve().parents[1]))
import os

from _workdirs import CACHE

from morphvq.matching import transfer as TR
from morphvq.matching.extrinsic import extrinsic_fit

TAG = os.environ.get("PROBE_TAG", "wks")
C = pickle.load(open(CACHE / f"probe_{TAG}.pkl", "rb"))
ids, est = C["ids"], C["est"]
TARGETS = ["MOLF", "SPRET", "C57BLKS", "LEWES", "A_J", "NZB", "BUB"]
ICP_IT = int(sys.argv[2]) if len(sys.argv) > 2 else 8


def icp(template, mapped, tree):
    opts = TR.TransferOptions(1, tree, ICP_IT, 0.3)
    rot, tr, source, images, weights = TR._local_fit(template, mapped, opts)
    rot, tr = TR._refine_icp(
        template.patch_mm,
        template.patch_weights,
        source,
        images,
        weights,
        rot,
        tr,
        tree,
        ICP_IT,
        0.3,
    )
    moved = TR.apply_rigid(rot[:, None], tr[:, None], template.patch_mm)
    d = tree.query(moved.reshape(-1, 3))[0].reshape(moved.shape[:2])
    w = template.patch_weights
    resid = (d * w).sum(1) / np.maximum(w.sum(1), 1)
    # residual of the map's anchors after the fit
    anchor = np.linalg.norm(TR.apply_rigid(rot[:, None], tr[:, None], source) - images, axis=-1)
    anchor = (anchor * weights).sum(1) / np.maximum(weights.sum(1), 1)
    return TR.apply_rigid(rot, tr, template.landmarks_mm), resid, anchor


def one(sid):
    t = ids.index(sid)
    target = est._as_target(t)
    import dataclasses

    target = dataclasses.replace(target, mirror=C["out"][sid]["mirror"])
    tree = target.surface.tree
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
        q = template.query_vertices
        snap = target.vertices_mm[fit.images(q)]
        flo = fit.deform(side.vertices_mm[q])
        e_snap, r_snap, a_snap = icp(template, snap, tree)
        e_flo, r_flo, a_flo = icp(template, flo, tree)
        deformed = fit.deform(template.landmarks_mm)
        dpatch = fit.deform(template.patch_mm.reshape(-1, 3))
        dd = tree.query(dpatch)[0].reshape(template.patch_mm.shape[:2])
        w = template.patch_weights
        r_def = (dd * w).sum(1) / np.maximum(w.sum(1), 1)
        rows[i] = dict(
            fit=fit.fit,
            snap=e_snap,
            flo=e_flo,
            deformed=deformed,
            r_snap=r_snap,
            a_snap=a_snap,
            r_flo=r_flo,
            a_flo=a_flo,
            r_def=r_def,
        )
    return sid, rows


if __name__ == "__main__":
    t0 = time.time()
    with Pool(2) as pool:
        res = dict(pool.map(one, TARGETS, chunksize=1))
    pickle.dump(res, open(CACHE / f"probe_local_{sys.argv[1]}.pkl", "wb"))
    print("done", time.time() - t0)
