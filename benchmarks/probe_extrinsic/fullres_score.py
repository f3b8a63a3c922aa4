"""Score fullres.py's estimates: median of the best-fitting 30%, projected on either surface."""

import pickle
import sys
from pathlib import Path

import numpy as np

sys.path.insert(0, str(Path(__file__).resolve().parents[1]))
import os

from _workdirs import CACHE

from morphvq.matching.surface import MeshSurface

C = pickle.load(open(CACHE / f"probe_{os.environ.get('PROBE_TAG', 'wks')}.pkl", "rb"))
ids, est = C["ids"], C["est"]
_SURFACES = {}


def surface(sid, resolution):
    if (sid, resolution) not in _SURFACES:
        if resolution == "full":
            data = np.load(CACHE / "fullres" / f"{sid}.npz")
            _SURFACES[sid, resolution] = MeshSurface(data["vertices"], data["faces"])
        else:
            _SURFACES[sid, resolution] = est.sides_[ids.index(sid)].surface
    return _SURFACES[sid, resolution]


_OFFSETS = {}


def fine_offsets(i):
    """Template i's landmark offsets along the normal of its full-resolution surface."""
    if i not in _OFFSETS:
        surf = surface(ids[i], "full")
        points = est.templates_[i].landmarks_mm
        proj, where, _ = surf.project(points)
        _OFFSETS[i] = np.einsum("ld,ld->l", points - proj, surf.face_normals(where.face))
    return _OFFSETS[i]


def score(res, key, keep=0.3, on="coarse", combine="median"):
    figs = []
    for sid, rows in res.items():
        t = ids.index(sid)
        truth = est.templates_[t].landmarks_mm
        used = np.array(sorted(rows))
        fit = np.array([rows[i]["fit"] for i in used])
        best = used[np.argsort(fit)[: max(1, int(round(keep * len(used))))]]
        surf = surface(sid, "full" if on == "fullfull" else on)
        e = np.stack([rows[i][key] for i in best])
        e = surf.project(e.reshape(-1, 3))[0].reshape(e.shape)
        pts = np.median(e, axis=0) if combine == "median" else e.mean(0)
        proj, where, _ = surf.project(pts)
        if on == "fullfull":
            off = np.median(np.stack([fine_offsets(i) for i in best]), 0)
        else:
            off = np.median(np.stack([est.templates_[i].surface_offset_mm for i in best]), 0)
        pts = proj + off[:, None] * surf.face_normals(where.face)
        figs.append(np.sqrt((np.linalg.norm(pts - truth, axis=1) ** 2).mean()))
    return float(np.mean(figs)), figs


if __name__ == "__main__":
    res = pickle.load(open(CACHE / f"probe_fullres_{sys.argv[1]}.pkl", "rb"))
    keys = [k for k in next(iter(res.values()))[0] if k != "fit"]
    for key in keys:
        for on in os.environ.get("PROBE_ON", "coarse,full").split(","):
            line = " ".join(f"k{k}:{score(res, key, k, on)[0]:.4f}" for k in (0.2, 0.3, 0.5))
            print(f"{key:12s} {on:6s} {line}", flush=True)
