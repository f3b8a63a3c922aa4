"""Point-to-plane variant of the full-resolution local ICP (from fullres.py's saved state).

PROBE_JOBS=1 python fullres_plane.py b    # -> probe_fullres_bp.pkl, scored by fullres_score.py bp
"""

import os
import pickle
import sys
from multiprocessing import Pool

import fullres as F
import numpy as np
import trimesh
from scipy.spatial import cKDTree

from morphvq.matching import transfer as TR

# damping of the 6x6 step (relative to the patch's own scale), iterations, trim
GRID = [(1e-3, 20, 0.8), (1e-2, 20, 0.8), (1e-1, 20, 0.8), (1e-2, 20, 1.0)]
# PROBE_VARIANTS="0.3,20,0.8;1,40,0.8": damping, iterations, trim[, radius factor, points]
if os.environ.get("PROBE_VARIANTS"):
    GRID = [tuple(float(x) for x in v.split(",")) for v in os.environ["PROBE_VARIANTS"].split(";")]


def normals(sid):
    vertices, faces = F.full(sid)
    return np.asarray(trimesh.Trimesh(vertices, faces, process=False).vertex_normals)


def plane_icp(patch, weights, rotation, translation, tree, target_normals, damping, its, trim):
    """Per landmark: linearised point-to-plane rigid updates, damped, trimmed."""
    n_l, n_p, _ = patch.shape
    scale = np.sqrt(
        np.sum(weights[..., None] * (patch - patch.mean(1, keepdims=True)) ** 2, axis=(1, 2))
        / np.maximum(weights.sum(1), 1)
    )
    for _ in range(its):
        moved = TR.apply_rigid(rotation[:, None], translation[:, None], patch)
        distance, nearest = tree.query(moved.reshape(-1, 3))
        distance = distance.reshape(n_l, n_p)
        y = tree.data[nearest].reshape(n_l, n_p, 3)
        nrm = target_normals[nearest].reshape(n_l, n_p, 3)
        real = weights > 0
        cutoff = np.nanquantile(np.where(real, distance, np.nan), trim, axis=1)[:, None]
        w = np.where(real & (distance <= cutoff + 1e-12), 1.0, 0.0)
        centre = (w[..., None] * moved).sum(1) / np.maximum(w.sum(1), 1)[:, None]
        q = moved - centre[:, None]
        a = np.concatenate([np.cross(q, nrm), nrm], axis=2)  # (L, p, 6)
        b = -np.einsum("lpd,lpd->lp", moved - y, nrm)
        ata = np.einsum("lp,lpi,lpj->lij", w, a, a)
        atb = np.einsum("lp,lpi,lp->li", w, a, b)
        damp = (
            damping
            * w.sum(1)[:, None]
            * np.concatenate([np.repeat(scale[:, None] ** 2, 3, 1), np.ones((n_l, 3))], axis=1)
        )
        step = np.linalg.solve(ata + (damp[..., None] + 1e-12) * np.eye(6), atb[..., None])[..., 0]
        omega, tau = step[:, :3], step[:, 3:]
        angle = np.linalg.norm(omega, axis=1)
        axis = omega / np.maximum(angle, 1e-12)[:, None]
        k = np.zeros((n_l, 3, 3))
        k[:, 0, 1], k[:, 0, 2], k[:, 1, 2] = -axis[:, 2], axis[:, 1], -axis[:, 0]
        k = k - np.swapaxes(k, 1, 2)
        s, c = np.sin(angle)[:, None, None], np.cos(angle)[:, None, None]
        delta = np.eye(3) + s * k + (1 - c) * k @ k
        # x -> delta (x - centre) + centre + tau, composed with the current motion
        rotation = delta @ rotation
        translation = np.einsum("lij,lj->li", delta, translation - centre) + centre + tau
    return rotation, translation


def one(item):
    sid, rows = item
    full_tree = cKDTree(F.full(sid)[0])
    nrm = normals(sid)
    out = {}
    for i, row in rows.items():
        template = F.est.templates_[i]
        _, _, rot, tr, *_ = row["state"]
        new = dict(fit=row["fit"], snap=row["snap"])
        for damping, its, trim, *rest in GRID:
            factor, size = rest[:2] if rest else (0.5, 256)
            r1, t1 = rot, tr
            F.MAX_PATCH = int(size)
            if len(rest) > 2:  # a first stage on a larger patch (10 iterations)
                big, bw, _ = F.full_patches(template, F.full(F.ids[i])[0], rest[2])
                r1, t1 = plane_icp(big, bw, rot, tr, full_tree, nrm, damping, 10, trim)
            patch, pw, _ = F.full_patches(template, F.full(F.ids[i])[0], factor)
            r2, t2 = plane_icp(patch, pw, r1, t1, full_tree, nrm, damping, int(its), trim)
            name = f"plane{damping}i{int(its)}t{trim}" + "".join(f"_{x}" for x in rest)
            new[name] = TR.apply_rigid(r2, t2, template.landmarks_mm)
        out[i] = new
    return sid, out


if __name__ == "__main__":
    res = pickle.load(open(F.CACHE / f"probe_fullres_{sys.argv[1]}.pkl", "rb"))
    with Pool(int(os.environ.get("PROBE_JOBS", 2))) as pool:
        out = dict(pool.map(one, list(res.items()), chunksize=1))
    tag = sys.argv[2] if len(sys.argv) > 2 else "p"
    pickle.dump(out, open(F.CACHE / f"probe_fullres_{sys.argv[1]}{tag}.pkl", "wb"))
    print("done")
