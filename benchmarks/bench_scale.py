"""Scale benchmark: cost per specimen and peak memory of prepare + landmark as n grows.

Usage: python benchmarks/bench_scale.py [--sizes 100 300 1000] [--dask-size 100] [--report-only]

For each n, generates n synthetic specimens (2,000 vertices; the package's generator), then
runs exactly what a user types, `morphvq prepare` and `morphvq landmark --descriptors wks`
with 10 templates, with the CLI's defaults (all cores). Each command runs in its own process;
a sampler records the resident memory of that process and of every worker it starts, and
the peak of any one of them is reported. n = --dask-size is repeated with
`--cluster local` and its landmarks compared with the default run's.
Each finished case is appended to benchmarks/results/scale_cases.jsonl at once (a long run
that is stopped keeps its finished sizes); benchmarks/results/scale.json and the "scale"
section of RESULTS.md are written from the cases of the current commit (``--report-only``
writes them without running anything).
"""

from __future__ import annotations

import argparse
import json
import shutil
import subprocess
import sys
import threading
import time
from pathlib import Path

from _common import RESULTS_DIR, ROOT, commit, machine, update_results_section, write_json

CACHE = ROOT / "benchmarks" / "cache" / "scale"
N_TEMPLATES = 10
MORPHVQ = [sys.executable, "-m", "morphvq.cli.main"]


def _run_sampled(command: list[str], log: Path) -> tuple[float, float]:
    """Run ``command``; return (seconds, peak RSS in MB of the process or any descendant)."""
    import psutil

    started = time.perf_counter()
    with open(log, "a") as handle:
        process = subprocess.Popen(command, stdout=handle, stderr=subprocess.STDOUT)
        peak = [0.0]
        done = threading.Event()

        def sample() -> None:
            root = psutil.Process(process.pid)
            while not done.is_set():
                try:
                    family = [root, *root.children(recursive=True)]
                except psutil.NoSuchProcess:
                    break
                for member in family:
                    try:
                        peak[0] = max(peak[0], member.memory_info().rss / 2**20)
                    except psutil.NoSuchProcess:
                        pass
                time.sleep(0.2)

        sampler = threading.Thread(target=sample, daemon=True)
        sampler.start()
        code = process.wait()
        done.set()
        sampler.join()
    if code != 0:
        raise SystemExit(f"{' '.join(command)} exited {code}; see {log}")
    return time.perf_counter() - started, peak[0]


def _dataset(n: int) -> Path:
    from morphvq.geometry.synthetic import write_synthetic_dataset

    folder = CACHE / f"data{n}"
    if not (folder / "meshes").is_dir() or len(list((folder / "meshes").iterdir())) != n:
        shutil.rmtree(folder, ignore_errors=True)
        write_synthetic_dataset(folder, n, n_vertices=2000, random_state=n)
        templates = folder / "templates"
        templates.mkdir()
        for path in sorted((folder / "landmarks").iterdir())[:N_TEMPLATES]:
            shutil.copy(path, templates / path.name)
    return folder


def _case(n: int, cluster: str | None, log: Path) -> dict:
    data = _dataset(n)
    tag = f"n{n}" + ("_dask" if cluster else "")
    work, out = CACHE / f"work_{tag}", CACHE / f"out_{tag}"
    shutil.rmtree(work, ignore_errors=True)
    shutil.rmtree(out, ignore_errors=True)
    extra = ["--cluster", cluster] if cluster else []
    prepare = [*MORPHVQ, "-q", "prepare", str(data / "meshes"), "--work", str(work), *extra]
    landmark = [
        *MORPHVQ,
        "-q",
        "landmark",
        str(work),
        "--descriptors",
        "wks",
        "--templates",
        str(data / "templates"),
        "--out",
        str(out),
        *extra,
    ]
    prepare_s, prepare_mb = _run_sampled(prepare, log)
    landmark_s, landmark_mb = _run_sampled(landmark, log)
    print(
        f"{tag}: prepare {prepare_s:.1f} s ({prepare_mb:.0f} MB), landmark {landmark_s:.1f} s "
        f"({landmark_mb:.0f} MB)",
        flush=True,
    )
    return {
        "n": n,
        "cluster": cluster,
        "prepare_seconds": prepare_s,
        "landmark_seconds": landmark_s,
        "seconds_per_specimen": (prepare_s + landmark_s) / n,
        "prepare_seconds_per_specimen": prepare_s / n,
        "landmark_seconds_per_specimen": landmark_s / n,
        "peak_rss_mb": max(prepare_mb, landmark_mb),
        "prepare_peak_rss_mb": prepare_mb,
        "landmark_peak_rss_mb": landmark_mb,
        "commands": [" ".join(prepare[2:]), " ".join(landmark[2:])],
    }


def _identical(a: Path, b: Path) -> bool:
    from morphvq.io.landmark_tables import read_landmark_csv
    from morphvq.workflow.layout import PREDICTIONS_CSV, OutputLayout

    left, right = (read_landmark_csv(OutputLayout(d).table(PREDICTIONS_CSV)) for d in (a, b))
    return left.keys() == right.keys() and all(
        (left[k].points == right[k].points).all() for k in left
    )


def main() -> None:
    parser = argparse.ArgumentParser(description=__doc__)
    parser.add_argument("--sizes", type=int, nargs="+", default=[100, 300, 1000])
    parser.add_argument("--dask-size", type=int, default=100, help="0: no Dask case")
    parser.add_argument("--report-only", action="store_true")
    args = parser.parse_args()
    CACHE.mkdir(parents=True, exist_ok=True)
    log = ROOT / "benchmarks" / "logs" / "scale_commands.log"
    log.parent.mkdir(parents=True, exist_ok=True)
    journal = RESULTS_DIR / "scale_cases.jsonl"
    if not args.report_only:
        runs = [(n, None) for n in args.sizes]
        if args.dask_size:
            runs.insert(1 if len(runs) > 1 else len(runs), (args.dask_size, "local"))
        for n, cluster in runs:
            case = _case(n, cluster, log)
            if cluster:
                case["identical"] = _identical(CACHE / f"out_n{n}", CACHE / f"out_n{n}_dask")
            case["commit"] = commit()
            with open(journal, "a") as handle:
                handle.write(json.dumps(case) + "\n")
    head = commit()
    recorded = [json.loads(line) for line in journal.read_text().splitlines() if line.strip()]
    latest = {}
    for case in recorded:
        if case["commit"] == head:
            latest[(case["n"], case["cluster"])] = case
    order = sorted(latest, key=lambda k: (k[0], k[1] or ""))
    cases = [latest[k] for k in order if k[1] is None]
    dask_cases = [latest[k] for k in order if k[1] is not None]
    if not cases:
        raise SystemExit(f"no scale case recorded at {head}")
    dask = dask_cases[0] if dask_cases else None
    identical = bool(dask and dask.get("identical"))
    payload = {
        "n_specimens": [c["n"] for c in cases],
        "seconds_per_specimen": [c["seconds_per_specimen"] for c in cases],
        "peak_rss_mb": [c["peak_rss_mb"] for c in cases],
        "dask_seconds_per_specimen": dask["seconds_per_specimen"] if dask else None,
        "dask_identical": identical,
        "cases": [*cases, *dask_cases],
        "commit": commit(),
        "machine": machine(),
        "command": "python benchmarks/bench_scale.py " + " ".join(sys.argv[1:]),
    }
    write_json("scale", payload)
    rows = "\n".join(
        f"| {c['n']}{' (dask local)' if c['cluster'] else ''} | "
        f"{c['prepare_seconds_per_specimen']:.3f} | {c['landmark_seconds_per_specimen']:.3f} | "
        f"{c['seconds_per_specimen']:.3f} | {c['prepare_peak_rss_mb']:.0f} | "
        f"{c['landmark_peak_rss_mb']:.0f} |"
        for c in [*cases, *dask_cases]
    )
    first, last = cases[0], cases[-1]
    if dask is None:
        dask_text = "No `--cluster local` case was run."
    else:
        same = "identical" if identical else "DIFFERENT"
        dask_text = f"`--cluster local` at n = {dask['n']} gives {same} landmarks."
    update_results_section(
        "scale",
        f"""## Scale: cost per specimen and memory as n grows

`{payload["command"]}` at `{payload["commit"]}` on {payload["machine"]}: synthetic
specimens (2,000 vertices), `morphvq prepare` then `morphvq landmark --descriptors wks` with
{N_TEMPLATES} templates, CLI defaults (all cores). Peak RSS is the largest resident memory of
the command's process or any of its workers (sampled every 0.2 s).

| n | prepare s/specimen | landmark s/specimen | total s/specimen | prepare peak MB | landmark peak MB |
| ---: | ---: | ---: | ---: | ---: | ---: |
{rows}

Seconds per specimen at n = {last["n"]} are {last["seconds_per_specimen"] / first["seconds_per_specimen"]:.2f}x
those at n = {first["n"]} (target 1.2x); peak RSS {last["peak_rss_mb"] / first["peak_rss_mb"]:.2f}x
(target 1.2x). {dask_text}
""",
    )
    print("wrote benchmarks/results/scale.json", flush=True)


if __name__ == "__main__":
    main()
