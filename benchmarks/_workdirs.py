"""Prepared work directories for the real data, sharing one content-addressed operator cache."""

from __future__ import annotations

import os
from pathlib import Path

from _common import ROOT

from morphvq.workflow.prepare import prepare_folder

CACHE = ROOT / "benchmarks" / "cache"


def prepared(name: str, mesh_dir: Path, jobs: int = 2) -> Path:
    """Prepare ``mesh_dir`` into ``benchmarks/cache/work_<name>`` (operators shared, resumable)."""
    work = CACHE / f"work_{name}"
    work.mkdir(parents=True, exist_ok=True)
    shared = CACHE / "operators"
    shared.mkdir(parents=True, exist_ok=True)
    link = work / "operators"
    if not link.exists():
        os.symlink(shared, link)
    prepare_folder(mesh_dir, work, n_jobs=jobs)
    return work
