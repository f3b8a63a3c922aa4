"""Variants of the full-resolution local ICP from fullres.py's saved 12,000-vertex state.

python fullres_variants.py b    # reads probe_fullres_b.pkl, writes probe_fullres_bv.pkl
"""

import dataclasses
import pickle
import sys
from itertools import product
from multiprocessing import Pool

import fullres as F
from scipy.spatial import cKDTree

from morphvq.matching import transfer as TR

FACTORS = (0.25, 0.35, 0.5)
ANCHORS = (0.0, 0.03, 0.1)
ITERATIONS = (8, 20)


def one(item):
    sid, rows = item
    full_tree = cKDTree(F.full(sid)[0])
    out = {}
    for i, row in rows.items():
        template = F.est.templates_[i]
        rot0, tr0, rot, tr, source, images, weights = row["state"]
        new = dict(fit=row["fit"], snap=row["snap"])
        tverts = F.full(F.ids[i])[0]
        for factor in FACTORS:
            patch, pw, _ = F.full_patches(template, tverts, factor)
            fine = dataclasses.replace(template, patch_mm=patch, patch_weights=pw)
            for anchor, its in product(ANCHORS, ITERATIONS):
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
                new[f"f{factor}a{anchor}i{its}"] = TR.apply_rigid(r2, t2, template.landmarks_mm)
        out[i] = new
    return sid, out


if __name__ == "__main__":
    res = pickle.load(open(F.CACHE / f"probe_fullres_{sys.argv[1]}.pkl", "rb"))
    with Pool(2) as pool:
        out = dict(pool.map(one, list(res.items()), chunksize=1))
    pickle.dump(out, open(F.CACHE / f"probe_fullres_{sys.argv[1]}v.pkl", "wb"))
    print("done")
