import pickle
import sys
from pathlib import Path

import numpy as np

sys.path.insert(0, str(Path(__file__).resolve().parents[1]))
from _workdirs import CACHE

from morphvq.matching.combine import combine_estimates

C = pickle.load(open(CACHE / "probe_wks.pkl", "rb"))
ids, est = C["ids"], C["est"]


def score(res, keep=0.3, how="median", wpow=0):
    figs = []
    for sid, r in res.items():
        t = ids.index(sid)
        truth = est.templates_[t].landmarks_mm
        e, f = r["est"], r["fit"]
        used = np.where(np.isfinite(f))[0]
        k = max(1, int(round(keep * len(used))))
        best = used[np.argsort(f[used])[:k]]
        if how == "median":
            pts = np.median(e[best], axis=0)
        else:
            w = np.zeros(len(e))
            w[best] = f[best] ** (-wpow)
            ee = e.copy()
            mask = np.ones(len(e), bool)
            mask[best] = False
            ee[mask] = np.nan
            pts, _ = combine_estimates(ee, how, w)
        surf = est.sides_[t].surface
        proj, where, _ = surf.project(pts)
        off = np.median(np.stack([est.templates_[i].surface_offset_mm for i in best]), 0)
        pts = proj + off[:, None] * surf.face_normals(where.face)
        d = np.linalg.norm(pts - truth, axis=1)
        figs.append(np.sqrt((d**2).mean()))
    return np.mean(figs)


for name in sys.argv[1:]:
    res = pickle.load(open(CACHE / f"probe_res_{name}.pkl", "rb"))
    print(
        name, " ".join(f"k{k}:{score(res, k):.4f}" for k in (0.15, 0.2, 0.25, 0.3, 0.35, 0.4, 0.5))
    )
    for how in ("geometric_median", "trimmed_mean", "weighted_median"):
        print("  ", how, " ".join(f"k{k}:{score(res, k, how, 2):.4f}" for k in (0.3, 0.5, 1.0)))
