"""Shared helpers for benchmark scripts: provenance (commit, machine) and result files."""

from __future__ import annotations

import json
import os
import platform
import resource
import subprocess
import sys
from pathlib import Path

ROOT = Path(__file__).resolve().parents[1]
RESULTS_DIR = ROOT / "benchmarks" / "results"
RESULTS_MD = ROOT / "benchmarks" / "RESULTS.md"
DATA_DIR = Path(
    os.environ.get("MORPHVQ_MANDIBLE_DIR", ROOT.parent / "shared" / "data" / "mouse_mandible")
)

sys.path.insert(0, str(ROOT / "src"))


def commit() -> str:
    """Current commit, with a '+dirty' mark when the tree has uncommitted changes."""
    try:
        head = subprocess.check_output(
            ["git", "rev-parse", "--short", "HEAD"], cwd=ROOT, text=True
        ).strip()
        dirty = subprocess.call(["git", "diff", "--quiet", "HEAD", "--", "src"], cwd=ROOT) != 0
        return head + ("+dirty" if dirty else "")
    except (OSError, subprocess.CalledProcessError):
        return "unknown"


def machine() -> str:
    cpu = platform.processor() or platform.machine()
    try:
        for line in Path("/proc/cpuinfo").read_text().splitlines():
            if line.startswith("model name"):
                cpu = line.split(":", 1)[1].strip()
                break
    except OSError:
        pass
    return f"{os.cpu_count()} cores, {cpu}, Python {platform.python_version()}"


def peak_rss_mb(include_children: bool = True) -> float:
    own = resource.getrusage(resource.RUSAGE_SELF).ru_maxrss / 1024
    if include_children:
        return max(own, resource.getrusage(resource.RUSAGE_CHILDREN).ru_maxrss / 1024)
    return own


def write_json(name: str, payload: dict) -> Path:
    from morphvq.atomic import write_text_atomic

    path = RESULTS_DIR / f"{name}.json"
    write_text_atomic(path, json.dumps(payload, indent=2) + "\n")
    return path


def update_results_section(name: str, markdown: str) -> None:
    """Replace (or append) the section of RESULTS.md between markers for ``name``."""
    from morphvq.atomic import write_text_atomic

    begin, end = f"<!-- begin {name} -->", f"<!-- end {name} -->"
    text = RESULTS_MD.read_text() if RESULTS_MD.exists() else "# Benchmark results\n"
    block = f"{begin}\n{markdown.rstrip()}\n{end}"
    if begin in text and end in text:
        head, rest = text.split(begin, 1)
        _, tail = rest.split(end, 1)
        text = head + block + tail
    else:
        text = text.rstrip() + "\n\n" + block + "\n"
    write_text_atomic(RESULTS_MD, text)


def require_data() -> Path:
    if not (DATA_DIR / "test103").is_dir():
        print(f"real data not found at {DATA_DIR}; skipping")
        raise SystemExit(0)
    return DATA_DIR
