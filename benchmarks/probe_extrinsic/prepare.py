"""Prepare the 21 raw skulls at another resolution: python prepare.py 20000 -> cache/work_skull20000."""

import sys
import time
from pathlib import Path

sys.path.insert(0, str(Path(__file__).resolve().parents[1]))
from _workdirs import CACHE

from morphvq.workflow.prepare import prepare_folder

if __name__ == "__main__":
    V = int(sys.argv[1])
    t = time.time()
    s = prepare_folder(
        Path(__file__).resolve().parents[3] / "shared" / "data" / "mouse_skull" / "meshes",
        CACHE / f"work_skull{V}",
        target_vertices=V,
        n_jobs=2,
    )
    print("prepare", time.time() - t, "failed", s.failed, flush=True)
