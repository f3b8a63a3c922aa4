"""Scale out: the executor choices give identical landmarks; landmark streams and resumes."""

from __future__ import annotations

import json
import os
import signal
import subprocess
import sys
import textwrap
import time

import numpy as np
import pytest

from morphvq.atomic import folder_lock
from morphvq.config import LandmarkConfig
from morphvq.errors import ConfigError
from morphvq.executor import (
    ProcessExecutor,
    SerialExecutor,
    available_cpus,
    make_executor,
    resolve_jobs,
)
from morphvq.geometry.synthetic import write_synthetic_dataset
from morphvq.io.landmark_tables import read_landmark_csv
from morphvq.workflow.correspond import correspond_workdir
from morphvq.workflow.landmark import TARGETS_DIR, landmark_workdir
from morphvq.workflow.prepare import prepare_folder
from morphvq.workflow.workdir import WorkDir

N_SPECIMENS = 6
FAST = LandmarkConfig(zoomout_to=60, zoomout_samples=500, n_jobs=1)


@pytest.fixture(scope="module")
def dataset(tmp_path_factory):
    root = tmp_path_factory.mktemp("scale")
    return write_synthetic_dataset(root / "data", N_SPECIMENS, n_vertices=1200, random_state=5)


@pytest.fixture(scope="module")
def work(dataset, tmp_path_factory):
    folder = tmp_path_factory.mktemp("work")
    summary = prepare_folder(dataset.mesh_dir, folder, n_jobs=1)
    assert not summary.failed
    return folder


def _square(shared, item):
    return shared * item * item


def test_resolve_jobs_follows_scikit_learn():
    cpus = available_cpus()
    assert 1 <= cpus <= (os.cpu_count() or 1)
    assert resolve_jobs(-1) == cpus and resolve_jobs(3) == 3 and resolve_jobs(None) == 1
    assert resolve_jobs(-2) == max(1, cpus - 1)
    with pytest.raises(ConfigError, match="-1 for all cores"):
        resolve_jobs(0)
    assert isinstance(make_executor(1), SerialExecutor)


@pytest.mark.parametrize("executor", [SerialExecutor(), ProcessExecutor(2)], ids=["serial", "pool"])
def test_executors_return_every_result_once(executor):
    results = dict(executor.map_unordered(_square, range(9), 10))
    assert results == {i: 10 * i * i for i in range(9)}
    assert executor.map(_square, [3, 1], 2) == [18, 2]


def _landmarks(out):
    return read_landmark_csv(out / "tables" / "landmarks.csv")


def test_prepare_and_landmark_are_identical_on_every_executor(dataset, work, tmp_path):
    pytest.importorskip("distributed")
    from morphvq.executor import DaskExecutor

    serial = landmark_workdir(work, dataset.landmark_dir, tmp_path / "serial", config=FAST)
    with ProcessExecutor(2) as pool:
        landmark_workdir(work, dataset.landmark_dir, tmp_path / "pool", config=FAST, executor=pool)
    with DaskExecutor("local", 2) as dask:
        landmark_workdir(work, dataset.landmark_dir, tmp_path / "dask", config=FAST, executor=dask)
        prepared = prepare_folder(dataset.mesh_dir, tmp_path / "work_dask", executor=dask)
    reference = _landmarks(tmp_path / "serial")
    for name in ("pool", "dask"):
        other = _landmarks(tmp_path / name)
        assert other.keys() == reference.keys()
        for sid in reference:
            assert np.array_equal(other[sid].points, reference[sid].points), (name, sid)
    assert json.loads((tmp_path / "dask" / "run.json").read_text())["executor"].startswith("dask")
    assert len(serial.targets) == N_SPECIMENS and not prepared.failed
    ours = WorkDir(tmp_path / "work_dask").load()
    theirs = WorkDir(work).load()
    assert {s: ours.record(s).cache_key for s in ours.specimen_ids()} == {
        s: theirs.record(s).cache_key for s in theirs.specimen_ids()
    }


def test_landmark_resumes_and_recomputes_only_what_changed(dataset, work, tmp_path):
    out = tmp_path / "out"
    first = landmark_workdir(work, dataset.landmark_dir, out, config=FAST)
    assert not first.reused and (out / TARGETS_DIR).is_dir()
    before = _landmarks(out)
    # An interrupted run: one target's result is gone (never written).
    victim = first.targets[2]
    (out / TARGETS_DIR / f"{victim}.npz").unlink()
    again = landmark_workdir(work, dataset.landmark_dir, out, config=FAST)
    assert set(again.reused) == set(first.targets) - {victim}
    assert again.seconds["n_pairs"] == N_SPECIMENS - 1  # only the victim's pairs were mapped
    after = _landmarks(out)
    for sid in before:
        assert np.array_equal(before[sid].points, after[sid].points)
    # Other settings: nothing is reused.
    changed = landmark_workdir(
        work,
        dataset.landmark_dir,
        out,
        config=LandmarkConfig(**{**FAST.__dict__, "zoomout_to": 50}),
    )
    assert not changed.reused


def test_two_runs_cannot_write_one_output_folder(tmp_path):
    with folder_lock(tmp_path, "output folder (--out)"):
        with pytest.raises(ConfigError, match=f"in use by morphvq pid {os.getpid()}"):
            with folder_lock(tmp_path, "output folder (--out)"):
                pass
    with folder_lock(tmp_path):  # released after the first holder is done
        pass


def test_correspond_streams_and_resumes(dataset, work, tmp_path):
    reference = dataset.names[0]
    out = correspond_workdir(work, reference, tmp_path / "maps", config=FAST)
    written = sorted(out.glob("*.npz"))
    assert len(written) == N_SPECIMENS - 1
    stamp = {p.name: p.stat().st_mtime_ns for p in written}
    correspond_workdir(work, reference, out, config=FAST)
    assert {p.name: p.stat().st_mtime_ns for p in out.glob("*.npz")} == stamp


def test_workdir_reads_one_record_without_scanning(work):
    folder = WorkDir(work).load()
    sid = folder.specimen_ids()[0]
    fresh = WorkDir(work).load()
    assert fresh.record(sid).cache_key == folder.record(sid).cache_key
    assert fresh._records is None  # one file read, the records folder never listed
    assert (work / "specimens" / f"{sid}.json").exists()
    assert "specimens" not in json.loads((work / "manifest.json").read_text())


def test_version_1_manifest_is_converted(work, tmp_path):
    import shutil
    from dataclasses import asdict

    copy = tmp_path / "old"
    shutil.copytree(work, copy)
    folder = WorkDir(copy).load()
    records = {sid: asdict(folder.record(sid)) for sid in folder.specimen_ids()}
    manifest = json.loads((copy / "manifest.json").read_text())
    manifest.update(version=1, specimens=records)
    (copy / "manifest.json").write_text(json.dumps(manifest))
    shutil.rmtree(copy / "specimens")
    converted = WorkDir(copy).load()
    assert converted.specimen_ids() == sorted(records)
    assert json.loads((copy / "manifest.json").read_text())["version"] == 2


def test_deleted_input_mesh_leaves_the_work_folder(dataset, tmp_path):
    import shutil

    meshes = tmp_path / "meshes"
    shutil.copytree(dataset.mesh_dir, meshes)
    prepare_folder(meshes, tmp_path / "work", n_jobs=1)
    gone = sorted(meshes.iterdir())[0]
    gone.unlink()
    summary = prepare_folder(meshes, tmp_path / "work", n_jobs=1)
    assert len(summary.removed) == 1
    assert len(WorkDir(tmp_path / "work").load().specimen_ids()) == N_SPECIMENS - 1


KILL_SCRIPT = textwrap.dedent(
    """
    import sys
    import time

    from morphvq.config import LandmarkConfig
    from morphvq.executor import ProcessExecutor
    from morphvq.matching.estimator import LandmarkTransfer
    from morphvq.workflow.landmark import landmark_workdir

    # Top level, so spawned workers (which import this file as __mp_main__) run it too:
    # each target takes at least 2 s, so the run can be killed half-way.
    _predict = LandmarkTransfer.predict

    def _slow_predict(self, *args, **kwargs):
        time.sleep(2.0)
        return _predict(self, *args, **kwargs)

    LandmarkTransfer.predict = _slow_predict

    if __name__ == "__main__":
        work, templates, out = sys.argv[1:4]
        config = LandmarkConfig(zoomout_to=60, zoomout_samples=500)
        with ProcessExecutor(2) as pool:
            landmark_workdir(work, templates, out, config=config, executor=pool)
    """
)


@pytest.mark.skipif(not sys.platform.startswith("linux"), reason="uses /proc")
def test_killed_landmark_leaves_no_worker_and_resumes(dataset, work, tmp_path):
    script = tmp_path / "run.py"
    script.write_text(KILL_SCRIPT)
    out = tmp_path / "out"
    parent = subprocess.Popen(
        [sys.executable, str(script), str(work), str(dataset.landmark_dir), str(out)]
    )
    deadline = time.time() + 120
    while time.time() < deadline and not list((out / TARGETS_DIR).glob("*.npz")):
        time.sleep(0.1)
    assert parent.poll() is None, "the run ended before it could be killed"
    children = [
        int(line.split()[0])
        for line in subprocess.run(
            ["ps", "-o", "pid=,ppid="], capture_output=True, text=True
        ).stdout.splitlines()
        if int(line.split()[1]) == parent.pid
    ]
    parent.send_signal(signal.SIGKILL)
    parent.wait()

    def alive() -> list[int]:
        running = []
        for pid in children:
            try:
                with open(f"/proc/{pid}/stat") as handle:
                    if handle.read().split()[2] != "Z":
                        running.append(pid)
            except OSError:
                pass
        return running

    # Workers die at once (PR_SET_PDEATHSIG) or within a second (parent watch); a loaded CI
    # machine may take a few seconds to reap them and the resource tracker.
    deadline = time.time() + 30
    while time.time() < deadline and alive():
        time.sleep(0.2)
    assert not alive(), f"workers {alive()} outlived the killed run"
    done = len(list((out / TARGETS_DIR).glob("*.npz")))
    summary = landmark_workdir(work, dataset.landmark_dir, out, config=FAST)
    assert len(summary.reused) >= done >= 1
    assert len(_landmarks(out)) == N_SPECIMENS


def test_disk_full_is_one_clear_error_and_the_run_resumes(dataset, work, tmp_path, monkeypatch):
    import errno

    from morphvq.errors import OutputError
    from morphvq.workflow import landmark as landmark_module

    out = tmp_path / "out"
    original = landmark_module.write_fcsv
    calls = {"n": 0}

    def full_disk(path, points):
        calls["n"] += 1
        if calls["n"] == 3:  # the third target finds the disk full
            raise OSError(errno.ENOSPC, "No space left on device")
        return original(path, points)

    monkeypatch.setattr(landmark_module, "write_fcsv", full_disk)
    with pytest.raises(OSError, match="No space left"):
        landmark_workdir(work, dataset.landmark_dir, out, config=FAST)
    assert not (out / "run.json").exists()  # no summary of an unfinished run
    monkeypatch.setattr(landmark_module, "write_fcsv", original)
    summary = landmark_workdir(work, dataset.landmark_dir, out, config=FAST)
    assert len(summary.reused) == 2 and len(_landmarks(out)) == N_SPECIMENS

    from morphvq.atomic import atomic_path

    with pytest.raises(OutputError, match="disk is full.*re-run the same command"):
        with atomic_path(tmp_path / "x.txt") as tmp:
            tmp.write_text("partial")
            raise OSError(errno.ENOSPC, "No space left on device")
    assert not (tmp_path / "x.txt").exists() and not list(tmp_path.glob(".x.txt.*"))


def _blas_threads(shared, item):
    import scipy.linalg  # noqa: F401  (loads scipy's own BLAS inside the task)
    from threadpoolctl import threadpool_info

    return [info["num_threads"] for info in threadpool_info()]


def test_pool_workers_run_single_threaded_blas():
    """Workers spawn lazily: every BLAS they load must start with one thread."""
    threads = ProcessExecutor(2).map(_blas_threads, [0, 1, 2])
    assert threads and all(counts and set(counts) == {1} for counts in threads), threads
