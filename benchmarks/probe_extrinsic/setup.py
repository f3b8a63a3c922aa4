"""Cache: fitted estimator sides + fmaps for chosen targets (WKS)."""

import os
import pickle
import sys
import time

sys.path.insert(0, str(__import__("pathlib").Path(__file__).resolve().parents[1]))
from pathlib import Path

from _workdirs import CACHE

from morphvq.config import LandmarkConfig
from morphvq.io.landmarks import read_landmarks
from morphvq.matching.estimator import LandmarkTransfer
from morphvq.matching.specimen import Specimen
from morphvq.workflow.descriptors import DescriptorSource
from morphvq.workflow.workdir import WorkDir

SK = Path(__file__).resolve().parents[3] / "shared" / "data" / "mouse_skull"
VERTS = os.environ.get("PROBE_VERTICES", "12000")
ONLY = os.environ.get("PROBE_TARGETS", "").split(",") if os.environ.get("PROBE_TARGETS") else None
work = WorkDir(CACHE / f"work_skull{VERTS}").load()
model = None
tag = "wks" if VERTS == "12000" else f"wks{VERTS}"
source = DescriptorSource(work, model)
ids = sorted(work.specimen_ids())
specs = []
for sid in ids:
    ops = work.operators(sid)
    mesh = work.mesh(sid)
    lm = read_landmarks(SK / "landmarks" / f"{sid}.mrk.json")
    specs.append(Specimen(sid, ops, mesh.vertices, mesh.faces, source.get(sid, ops), lm))
est = LandmarkTransfer.from_config(LandmarkConfig()).fit(specs)
print("size", est.size_)
out = {}
t0 = time.time()
for t in range(len(ids)):
    if ONLY and ids[t] not in ONLY:
        continue
    target = est._as_target(t)
    used = [i for i in range(len(ids)) if i != t]
    fmaps = est.matcher_.fmaps([est.sides_[i].spectral for i in used], target.spectral)
    out[ids[t]] = dict(mirror=target.mirror, fmaps=dict(zip(used, fmaps, strict=True)))
    print(ids[t], time.time() - t0, flush=True)
pickle.dump(dict(ids=ids, est=est, out=out), open(CACHE / f"probe_{tag}.pkl", "wb"))
