"""The skulls repaired at full resolution (no decimation) -> cache/fullres/<id>.npz."""

import sys
import time
from multiprocessing import Pool
from pathlib import Path

import numpy as np

sys.path.insert(0, str(Path(__file__).resolve().parents[1]))
from _workdirs import CACHE

from morphvq.geometry.repair import repair_mesh
from morphvq.io.meshes import read_mesh

SK = Path(__file__).resolve().parents[3] / "shared" / "data" / "mouse_skull"
OUT = CACHE / "fullres"


def one(path):
    out = OUT / f"{path.stem}.npz"
    if out.exists():
        return path.stem, 0.0
    t0 = time.time()
    mesh = read_mesh(path, validate=False)
    fixed = repair_mesh(mesh.vertices, mesh.faces, source=path.name)
    np.savez(out, vertices=fixed.vertices, faces=fixed.faces)
    return path.stem, time.time() - t0


if __name__ == "__main__":
    OUT.mkdir(exist_ok=True)
    paths = sorted((SK / "meshes").glob("*.ply"))
    with Pool(2) as pool:
        for sid, sec in pool.imap_unordered(one, paths):
            print(sid, round(sec, 1), flush=True)
