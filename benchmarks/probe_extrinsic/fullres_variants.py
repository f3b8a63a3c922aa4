"""Variants of the full-resolution local ICP from fullres.py's saved 12,000-vertex state.

python fullres_variants.py b    # reads probe_fullres_b.pkl, writes probe_fullres_bv.pkl
"""

import dataclasses
import os
import pickle
import sys
from multiprocessing import Pool

import fullres as F
from scipy.spatial import cKDTree

from morphvq.matching import transfer as TR

FACTORS = (0.25, 0.35, 0.5)
ANCHORS = (0.0, 0.03, 0.1)
ITERATIONS = (8, 20)
# PROBE_VARIANTS="0.5,0,50,256;0.35,0,50,512": factor, anchor, iterations, patch points
CHOSEN = [
    tuple(float(x) for x in v.split(","))
    for v in os.environ.get("PROBE_VARIANTS", "").split(";")
    if v
]
GRID = CHOSEN or [(f, a, i, 256) for f in FACTORS for a in ANCHORS for i in ITERATIONS]


def one(item):
    sid, rows = item
    full_tree = cKDTree(F.full(sid)[0])
    out = {}
    for i, row in rows.items():
        template = F.est.templates_[i]
        rot0, tr0, rot, tr, source, images, weights = row["state"]
        new = dict(fit=row["fit"], snap=row["snap"])
        tverts = F.full(F.ids[i])[0]
        for factor, anchor, its, size in GRID:
            its = int(its)
            F.MAX_PATCH = int(size)
            patch, pw, _ = F.full_patches(template, tverts, factor)
            fine = dataclasses.replace(template, patch_mm=patch, patch_weights=pw)
            if True:
                r2, t2 = TR._refine_icp(
                    fine.patch_mm,
                    fine.patch_weights,
                    source,
                    images,
                    weights,
                    rot,
                    tr,
                    full_tree,
                    its,
                    anchor,
                )
                new[f"f{factor}a{anchor}i{its}p{int(size)}"] = TR.apply_rigid(
                    r2, t2, template.landmarks_mm
                )
        out[i] = new
    return sid, out


if __name__ == "__main__":
    res = pickle.load(open(F.CACHE / f"probe_fullres_{sys.argv[1]}.pkl", "rb"))
    with Pool(int(os.environ.get("PROBE_JOBS", 2))) as pool:
        out = dict(pool.map(one, list(res.items()), chunksize=1))
    tag = sys.argv[2] if len(sys.argv) > 2 else "v"
    pickle.dump(out, open(F.CACHE / f"probe_fullres_{sys.argv[1]}{tag}.pkl", "wb"))
    print("done")
