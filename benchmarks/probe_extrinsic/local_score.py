"""Score local.py's evidence: transfers, and per-landmark template selection (offline)."""

import pickle
import sys
from pathlib import Path

import numpy as np

sys.path.insert(0, str(Path(__file__).resolve().parents[1]))
import os

from _workdirs import CACHE

C = pickle.load(open(CACHE / f"probe_{os.environ.get('PROBE_TAG', 'wks')}.pkl", "rb"))
ids, est = C["ids"], C["est"]


def place(t, pts, best):
    surf = est.sides_[t].surface
    proj, where, _ = surf.project(pts)
    off = np.median(np.stack([est.templates_[i].surface_offset_mm for i in best]), 0)
    return proj + off[:, None] * surf.face_normals(where.face)


def score(res, key="snap", keep=0.3, per_landmark=None, lkeep=0.5, proj_each=True):
    figs = []
    for sid, rows in res.items():
        t = ids.index(sid)
        truth = est.templates_[t].landmarks_mm
        used = np.array(sorted(rows))
        fit = np.array([rows[i]["fit"] for i in used])
        k = max(1, int(round(keep * len(used))))
        best = used[np.argsort(fit)[:k]]
        e = np.stack([rows[i][key] for i in best])  # (k, L, 3)
        if proj_each:
            surf = est.sides_[t].surface
            e = surf.project(e.reshape(-1, 3))[0].reshape(e.shape)
        if per_landmark is None:
            pts = np.median(e, axis=0)
        else:
            r = np.stack([rows[i][per_landmark] for i in best])  # (k, L)
            kk = max(1, int(round(lkeep * len(best))))
            order = np.argsort(r, axis=0)[:kk]
            sel = np.take_along_axis(e, order[..., None], axis=0)
            pts = np.median(sel, axis=0)
        pts = place(t, pts, best)
        d = np.linalg.norm(pts - truth, axis=1)
        figs.append(np.sqrt((d**2).mean()))
    return np.mean(figs)


def oracle(res, key="snap"):
    figs = []
    for sid, rows in res.items():
        t = ids.index(sid)
        truth = est.templates_[t].landmarks_mm
        e = np.stack([rows[i][key] for i in sorted(rows)])
        d = np.linalg.norm(e - truth, axis=-1).min(0)
        figs.append(np.sqrt((d**2).mean()))
    return np.mean(figs)


def correlation(res, key, rkey):
    cs = []
    for sid, rows in res.items():
        t = ids.index(sid)
        truth = est.templates_[t].landmarks_mm
        used = sorted(rows)
        err = np.stack([np.linalg.norm(rows[i][key] - truth, axis=1) for i in used])
        r = np.stack([rows[i][rkey] for i in used])
        for l in range(err.shape[1]):
            cs.append(np.corrcoef(err[:, l], r[:, l])[0, 1])
    return np.nanmean(cs)


if __name__ == "__main__":
    res = pickle.load(open(CACHE / f"probe_local_{sys.argv[1]}.pkl", "rb"))
    for key in ("snap", "flo", "deformed"):
        print(
            key,
            " ".join(f"k{k}:{score(res, key, k):.4f}" for k in (0.2, 0.3, 0.5)),
            f"oracle {oracle(res, key):.4f}",
        )
    for rkey in ("r_snap", "a_snap", "r_def"):
        print(rkey, "corr", round(correlation(res, "snap", rkey), 3))
        for keep in (0.3, 0.5, 1.0):
            print(
                "  keep",
                keep,
                " ".join(
                    f"l{lk}:{score(res, 'snap', keep, rkey, lk):.4f}" for lk in (0.3, 0.5, 0.7)
                ),
            )
