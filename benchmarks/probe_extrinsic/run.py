"""Run a variant of the extrinsic step on targets; store all-template estimates + fit."""

import importlib
import json
import pickle
import sys
import time
from multiprocessing import Pool
from pathlib import Path

import numpy as np

import morphvq.matching.estimator as E

sys.path.insert(0, str(Path(__file__).resolve().parents[1]))
sys.path.insert(0, str(Path(__file__).resolve().parent))
from _workdirs import CACHE

sys.argv.insert(1, "wks")
C = pickle.load(open(CACHE / "probe_wks.pkl", "rb"))
ids, est = C["ids"], C["est"]
variant = sys.argv[2]
targets = ["MOLF", "SPRET", "C57BLKS", "LEWES", "A_J", "NZB", "BUB"]
params = json.loads(sys.argv[3]) if len(sys.argv) > 3 else {}
V = importlib.import_module("variants")
if not hasattr(est, "extrinsic_coverage"):
    est.extrinsic_coverage = 0.5
if not hasattr(est, "extrinsic_steps"):
    est.extrinsic_steps = 3
est.set_params(extrinsic_keep=1.0, **params.get("est", {}))
E.extrinsic_fit = V.make(variant, params)
if "radius" in params:
    lr, pr = params["radius"]
    est.set_params(local_radius=lr, patch_radius=pr)
    est.templates_ = [
        E.TemplateLandmarks.build(
            s.surface.vertices,
            s.surface.faces,
            t.landmarks_mm,
            lr * est.size_,
            est.max_neighbors,
            est.random_state,
            patch_radius_mm=pr * est.size_,
        )
        for s, t in zip(est.sides_, est.templates_, strict=True)
    ]

SURF = {}


class SurfaceTree:
    def __init__(self, surface):
        self.surface = surface

    def query(self, points):
        closest, _, dist = self.surface.project(points)
        self.data = closest
        return dist, np.arange(len(points))


if params.get("surface_icp"):
    _orig = E.transfer_landmarks

    def _patched(template, mapped, transfer, target_tree=None, **kw):
        return _orig(
            template, mapped, transfer, target_tree=SurfaceTree(SURF[id(target_tree)]), **kw
        )

    E.transfer_landmarks = _patched


def one(sid):
    t = ids.index(sid)
    side = est._as_target(t)
    side = E.dataclasses.replace(side, mirror=C["out"][sid]["mirror"])
    SURF[id(side.surface.tree)] = side.surface
    p = est._predict_side(side, t)
    return sid, p.estimates, p.map_error, p.mirrored


t0 = time.time()
with Pool(2) as pool:
    res = pool.map(one, targets, chunksize=1)
out = {sid: dict(est=e, fit=f, mir=m) for sid, e, f, m in res}
name = sys.argv[4] if len(sys.argv) > 4 else variant
pickle.dump(out, open(CACHE / f"probe_res_{name}.pkl", "wb"))
print(name, "done", time.time() - t0)
