"""The landmark output folder: one subfolder per format, and older flat folders still work."""

from __future__ import annotations

import json
import shutil
from pathlib import Path

import numpy as np
import pytest

from morphvq.config import LandmarkConfig
from morphvq.geometry.synthetic import write_synthetic_dataset
from morphvq.io.landmark_tables import read_landmark_csv, read_morphologika, read_tps
from morphvq.io.landmarks import read_landmarks
from morphvq.workflow.evaluate import evaluate_folder, load_predictions
from morphvq.workflow.landmark import landmark_workdir
from morphvq.workflow.prepare import prepare_folder

FAST = LandmarkConfig(zoomout_to=60, zoomout_samples=500, n_jobs=1)
TABLES = {"landmarks.csv", "landmarks.tps", "landmarks_morphologika.txt"}


@pytest.fixture(scope="module")
def data(tmp_path_factory):
    root = tmp_path_factory.mktemp("layout")
    dataset = write_synthetic_dataset(root / "data", 4, n_vertices=600, random_state=5)
    assert not prepare_folder(dataset.mesh_dir, root / "work", n_jobs=1).failed
    return root / "work", dataset


@pytest.fixture(scope="module")
def out(data, tmp_path_factory):
    work, dataset = data
    folder = tmp_path_factory.mktemp("landmarked") / "out"
    summary = landmark_workdir(work, dataset.landmark_dir, folder, config=FAST)
    assert summary.targets == tuple(sorted(dataset.names))
    return folder


def _read_mrk_folder(folder: Path) -> dict:
    return {p.name.removesuffix(".mrk.json"): read_landmarks(p) for p in sorted(folder.iterdir())}


def _same_sets(left: dict, right: dict) -> None:
    assert left.keys() == right.keys()
    for sid in left:
        np.testing.assert_array_equal(left[sid].points, right[sid].points)
        assert left[sid].labels == right[sid].labels
        assert left[sid].coordinate_system == right[sid].coordinate_system


def _flatten(out: Path, flat: Path) -> Path:
    """``out`` as an older morphvq version laid it out: every file flat on top."""
    shutil.copytree(out, flat)
    for sub in ("mrk", "fcsv", "tables"):
        for path in (flat / sub).iterdir():
            path.rename(flat / path.name)
        (flat / sub).rmdir()
    return flat


def test_each_format_has_its_own_folder(out, data):
    _, dataset = data
    names = sorted(dataset.names)
    assert sorted(p.name for p in (out / "mrk").iterdir()) == [f"{n}.mrk.json" for n in names]
    assert sorted(p.name for p in (out / "fcsv").iterdir()) == [f"{n}.fcsv" for n in names]
    assert {p.name for p in (out / "tables").iterdir()} == TABLES
    assert sorted(read_tps(out / "tables" / "landmarks.tps")) == names
    assert sorted(read_morphologika(out / "tables" / "landmarks_morphologika.txt")) == names
    assert sorted(read_landmark_csv(out / "tables" / "landmarks.csv")) == names
    # Bookkeeping stays on top, and no landmark file or table is left there.
    for name in ("run.json", "flags.json", "estimates.npz"):
        assert (out / name).is_file()
    assert [p.relative_to(out) for p in out.rglob("run.json")] == [Path("run.json")]
    assert sorted(p.name for p in (out / "targets").iterdir()) == [f"{n}.npz" for n in names]
    top = {p.name for p in out.iterdir() if p.is_file()}
    assert not {n for n in top if n.endswith((".mrk.json", ".fcsv"))} and not top & TABLES


def test_load_predictions_reads_the_mrk_folder(out):
    predictions = load_predictions(out)
    _same_sets(predictions, _read_mrk_folder(out / "mrk"))
    fcsv = load_predictions(out / "fcsv")  # the .fcsv copies hold the same landmarks
    for sid, landmarks in predictions.items():
        np.testing.assert_allclose(fcsv[sid].points, landmarks.points, atol=1e-12)


def test_an_older_flat_folder_is_still_read_and_evaluated(out, data, tmp_path):
    _, dataset = data
    flat = _flatten(out, tmp_path / "flat")
    _same_sets(load_predictions(flat), _read_mrk_folder(out / "mrk"))
    summary = evaluate_folder(flat, dataset.landmark_dir, tmp_path / "report", shape_space=False)
    assert summary.results["morphvq"].n_specimens == len(dataset.names)
    # The flat landmarks.csv was found: its uncertainty went into the report.
    assert (tmp_path / "report" / "uncertainty.csv").is_file()


def test_a_plain_folder_of_landmark_files_is_still_read(data):
    _, dataset = data
    truth = load_predictions(dataset.landmark_dir)  # <id>_Landmarks_GT.fcsv, another tool's
    assert sorted(truth) == sorted(dataset.names)


def test_a_rerun_into_an_older_flat_folder_moves_it_and_resumes(out, data, tmp_path):
    work, dataset = data
    flat = _flatten(out, tmp_path / "flat")
    victim = sorted(dataset.names)[1]
    (flat / f"{victim}.fcsv").unlink()  # lost: rewritten from targets/ without recomputing
    summary = landmark_workdir(work, dataset.landmark_dir, flat, config=FAST)
    assert sorted(summary.reused) == sorted(dataset.names)  # nothing recomputed
    names = sorted(dataset.names)
    assert sorted(p.name for p in (flat / "mrk").iterdir()) == [f"{n}.mrk.json" for n in names]
    assert sorted(p.name for p in (flat / "fcsv").iterdir()) == [f"{n}.fcsv" for n in names]
    assert {p.name for p in (flat / "tables").iterdir()} == TABLES
    top = {p.name for p in flat.iterdir() if p.is_file()}
    assert not {n for n in top if n.endswith((".mrk.json", ".fcsv"))} and not top & TABLES
    _same_sets(load_predictions(flat), load_predictions(out))
    assert (flat / "fcsv" / f"{victim}.fcsv").read_text() == (
        out / "fcsv" / f"{victim}.fcsv"
    ).read_text()
    assert json.loads((flat / "run.json").read_text())["reused_targets"] == len(names)


def test_shape_space_and_fixed_semilandmarks_read_the_new_layout(out, data, tmp_path):
    from morphvq.workflow.semilandmarks import semilandmark_workdir
    from morphvq.workflow.shape_space import shape_space_folder

    work, dataset = data
    space = shape_space_folder(out, tmp_path / "space")
    assert sorted(space.fit.names) == sorted(dataset.names)
    reference = sorted(dataset.names)[0]
    # An earlier semilandmarks run of the older layout: tps/ and the CSV on top.
    old = tmp_path / "semi"
    (old / "tps").mkdir(parents=True)
    for stale in ("tps/landmarks.tps", "tps/curveslide.csv", "semilandmarks.csv"):
        (old / stale).write_text("old\n")
    (old / "semilandmarks.json").write_text("{}\n")
    semi = semilandmark_workdir(
        work,
        reference,
        tmp_path / "semi",
        n_points=8,
        fixed_dir=out,  # a landmark output folder: its mrk/ holds the fixed landmarks
        config=LandmarkConfig(zoomout_to=40, zoomout_samples=300),
        n_pictures=1,
    )
    fixed = load_predictions(out)
    for sid in semi.specimens:
        merged = read_landmarks(tmp_path / "semi" / "mrk" / f"{sid}.mrk.json")
        n_fixed = len(fixed[sid])
        assert merged.is_semilandmark.tolist() == [False] * n_fixed + [True] * 8
        np.testing.assert_allclose(
            merged.points[:n_fixed], fixed[sid].to_frame("LPS").points, atol=1e-9
        )
    assert {p.name for p in (old / "tables").iterdir()} == {
        "landmarks.tps",
        "surface_sliders.txt",
        "semilandmarks.csv",
    }
    assert not (old / "tps").exists() and not (old / "semilandmarks.csv").exists()


def test_flat_files_move_only_in_a_folder_a_landmark_run_wrote(out, tmp_path):
    from morphvq.workflow.layout import move_flat_layout, prediction_files

    mine = tmp_path / "mine"  # someone's own landmark files: never rearranged
    mine.mkdir()
    sample = next((out / "mrk").iterdir())
    shutil.copy(sample, mine / sample.name)
    assert move_flat_layout(mine) == [] and (mine / sample.name).is_file()
    # An atomic write's leftover temporary is not a specimen.
    (mine / f".{sample.name}.x1y2.mrk.json").write_text("{}")
    assert list(prediction_files(mine)) == [sample.name.removesuffix(".mrk.json")]
