"""End to end on synthetic specimens: prepare, train, landmark, evaluate, flags, CLI errors."""

from __future__ import annotations

import json
import shutil
from pathlib import Path

import jsonschema
import numpy as np
import pytest

from morphvq.cli.main import main
from morphvq.config import LandmarkConfig, NetworkConfig, TrainConfig
from morphvq.evaluation.metrics import evaluate_sets
from morphvq.geometry.synthetic import write_synthetic_dataset
from morphvq.io.landmark_tables import read_landmark_csv, read_morphologika, read_tps
from morphvq.io.landmarks import read_fcsv, read_landmarks, write_fcsv
from morphvq.io.meshes import read_mesh, write_mesh
from morphvq.workflow.evaluate import evaluate_folder, load_predictions
from morphvq.workflow.landmark import landmark_workdir
from morphvq.workflow.prepare import prepare_folder
from morphvq.workflow.train import train_workdir
from morphvq.workflow.workdir import WorkDir

SCHEMA = json.loads(
    (
        Path(__file__).resolve().parents[2] / "src/morphvq/io/schemas/markups-schema-subset.json"
    ).read_text()
)
N_SPECIMENS = 6
# Synthetic shapes are about 12 mm long; the WKS baseline measured 0.04 mm RMSE on 8 of them.
TOLERANCE_RMSE_MM = 0.25
TINY_TRAINING = TrainConfig(
    epochs=2,
    batch_shapes=3,
    steps_per_epoch=3,
    n_soft_samples=300,
    n_fmap_basis=30,
    n_complex_fmap_basis=20,
    network=NetworkConfig(width=32, n_blocks=2, out_channels=32),
)
FAST_LANDMARKS = LandmarkConfig(zoomout_to=60, zoomout_samples=500, n_jobs=1)


@pytest.fixture(scope="module")
def dataset(tmp_path_factory):
    root = tmp_path_factory.mktemp("synthetic")
    return write_synthetic_dataset(root / "data", N_SPECIMENS, n_vertices=1200, random_state=3)


@pytest.fixture(scope="module")
def prepared(dataset, tmp_path_factory):
    work = tmp_path_factory.mktemp("work")
    summary = prepare_folder(dataset.mesh_dir, work, n_jobs=1)
    assert not summary.failed
    return work


@pytest.fixture(scope="module")
def model(prepared, tmp_path_factory):
    path = tmp_path_factory.mktemp("model") / "model.pt"
    train_workdir(prepared, path, TINY_TRAINING)
    return path


def test_prepare_records_every_specimen_and_resumes(dataset, prepared):
    work = WorkDir(prepared).load()
    assert work.specimen_ids() == sorted(dataset.names)
    again = prepare_folder(dataset.mesh_dir, prepared, n_jobs=1)
    assert sorted(again.reused) == sorted(dataset.names) and not again.prepared
    report = (prepared / "prepare_report.csv").read_text().splitlines()
    assert len(report) == N_SPECIMENS + 1


@pytest.mark.parametrize("use_model", [False, True], ids=["wks", "learned"])
def test_landmarks_land_near_truth_and_outputs_open(dataset, prepared, model, tmp_path, use_model):
    out = tmp_path / "out"
    summary = landmark_workdir(
        prepared,
        dataset.landmark_dir,
        out,
        model_path=model if use_model else None,
        config=FAST_LANDMARKS,
    )
    assert summary.targets == tuple(sorted(dataset.names))
    truth = {n: read_fcsv(dataset.landmark_dir / f"{n}_Landmarks_GT.fcsv") for n in dataset.names}
    predictions = load_predictions(out)
    result = evaluate_sets(predictions, truth)
    assert result.n_specimens == N_SPECIMENS
    assert result.mean_mm < TOLERANCE_RMSE_MM, result.per_landmark_mm
    for name in dataset.names:
        markups = json.loads((out / "mrk" / f"{name}.mrk.json").read_text())
        jsonschema.validate(markups, SCHEMA)
        fcsv = read_fcsv(out / "fcsv" / f"{name}.fcsv")
        np.testing.assert_allclose(fcsv.points, predictions[name].points, atol=1e-9)
        assert fcsv.labels == truth[name].labels
    tables = out / "tables"
    table = read_landmark_csv(tables / "landmarks.csv")
    assert sorted(table) == sorted(dataset.names)
    assert sorted(read_tps(tables / "landmarks.tps")) == sorted(dataset.names)
    assert sorted(read_morphologika(tables / "landmarks_morphologika.txt")) == sorted(dataset.names)
    run = json.loads((out / "run.json").read_text())
    assert run["config"]["zoomout_to"] == 60
    assert (out / "figures" / "correspondence.png").stat().st_size > 10_000


def test_landmarks_are_in_each_mesh_frame(dataset, prepared, tmp_path):
    """Predictions lie on the target surface, in the input mesh's own coordinates."""
    out = tmp_path / "out"
    landmark_workdir(prepared, dataset.landmark_dir, out, config=FAST_LANDMARKS)
    for name in dataset.names[:2]:
        mesh = read_mesh(dataset.mesh_dir / f"{name}_Model.ply")
        points = read_landmarks(out / "mrk" / f"{name}.mrk.json").points
        nearest = np.min(np.linalg.norm(points[:, None] - mesh.vertices[None], axis=2), axis=1)
        assert nearest.max() < 0.5  # mm; mean edge length of these meshes is about 0.3 mm


def test_planted_wrong_template_landmark_is_flagged(dataset, prepared, tmp_path):
    templates = tmp_path / "templates"
    shutil.copytree(dataset.landmark_dir, templates)
    victim = dataset.names[1]
    path = templates / f"{victim}_Landmarks_GT.fcsv"
    original = read_fcsv(path)
    points = original.points.copy()
    points[4] = points[0]  # landmark 5 placed on landmark 1: an annotation mistake
    write_fcsv(path, original.with_points(points))
    out = tmp_path / "out"
    summary = landmark_workdir(prepared, templates, out, config=FAST_LANDMARKS)
    assert victim in summary.suspicious_templates
    assert original.labels[4] in summary.suspicious_templates[victim]
    flags = json.loads((out / "flags.json").read_text())
    assert original.labels[4] in flags["suspicious_template_landmarks"][victim]


def test_evaluate_writes_report_with_pictures(dataset, prepared, tmp_path):
    out = tmp_path / "out"
    landmark_workdir(prepared, dataset.landmark_dir, out, config=FAST_LANDMARKS)
    summary = evaluate_folder(
        out, dataset.landmark_dir, tmp_path / "report", mesh_dir=prepared / "meshes"
    )
    html = summary.report_html.read_text()
    for picture in ("boxplot_rmse.png", "correspondence.png", "overlay_"):
        assert picture in html
    metrics = json.loads((tmp_path / "report" / "metrics.json").read_text())
    assert metrics


def test_cli_full_cycle_and_clear_errors(dataset, prepared, tmp_path, capsys):
    out = tmp_path / "cli_out"
    code = main(
        [
            "landmark",
            str(prepared),
            "--descriptors",
            "wks",
            "--templates",
            str(dataset.landmark_dir),
            "--out",
            str(out),
            "--targets",
            dataset.names[0],
            dataset.names[1],
        ]
    )
    assert code == 0
    assert "outputs:" in capsys.readouterr().out
    assert sorted(p.name for p in (out / "mrk").glob("*.mrk.json")) == [
        f"{n}.mrk.json" for n in dataset.names[:2]
    ]
    code = main(
        [
            "evaluate",
            str(out),
            "--truth",
            str(dataset.landmark_dir),
            "--report",
            str(tmp_path / "r"),
        ]
    )
    assert code == 0
    assert "mean RMSE" in capsys.readouterr().out
    code = main(
        [
            "landmark",
            str(tmp_path / "nowhere"),
            "--descriptors",
            "wks",
            "--templates",
            str(dataset.landmark_dir),
            "--out",
            str(out),
        ]
    )
    captured = capsys.readouterr()
    assert code == 2
    assert "not a prepared work directory" in captured.err and "morphvq prepare" in captured.err
    assert len(captured.err.strip().splitlines()) == 1


def test_prepare_reports_broken_mesh_and_continues(dataset, tmp_path, capsys):
    meshes = tmp_path / "meshes"
    meshes.mkdir()
    for name in dataset.names[:2]:
        shutil.copy(dataset.mesh_dir / f"{name}_Model.ply", meshes)
    good = read_mesh(meshes / f"{dataset.names[0]}_Model.ply")
    (meshes / "truncated_Model.ply").write_bytes(
        (meshes / f"{dataset.names[0]}_Model.ply").read_bytes()[:5000]
    )
    write_mesh(meshes / "tiny_Model.obj", good.vertices[:3], np.array([[0, 1, 2]]))
    code = main(["prepare", str(meshes), "--work", str(tmp_path / "work"), "--jobs", "1"])
    output = capsys.readouterr().out
    assert code == 1  # done, but some specimens failed
    assert "prepared 2 specimens" in output
    assert "FAILED truncated" in output and "FAILED tiny" in output
    failed_lines = [line for line in output.splitlines() if "FAILED" in line]
    assert all("truncated_Model.ply" in line or "tiny_Model.obj" in line for line in failed_lines)
    work = WorkDir(tmp_path / "work").load()
    assert work.specimen_ids() == sorted(dataset.names[:2])


def test_learned_and_wks_descriptors_are_cached_per_model(dataset, prepared, model):
    from morphvq.workflow.descriptors import DescriptorSource

    work = WorkDir(prepared).load()
    source = DescriptorSource(work, model)
    first = source.get(dataset.names[0])
    assert (source.directory / f"{work.records[dataset.names[0]].cache_key}.npy").exists()
    np.testing.assert_array_equal(first, source.get(dataset.names[0]))
    assert first.shape == (work.records[dataset.names[0]].n_vertices, 32)


def test_cli_run_and_correspond(dataset, prepared, tmp_path, capsys):
    out = tmp_path / "run"
    code = main(
        [
            "run",
            str(dataset.mesh_dir),
            "--templates",
            str(dataset.landmark_dir),
            "--out",
            str(out),
            "--descriptors",
            "wks",
        ]
    )
    printed = capsys.readouterr().out
    assert code == 0, printed
    assert "report:" in printed
    assert len(list((out / "mrk").glob("*.mrk.json"))) == N_SPECIMENS
    assert (out / "report" / "report.html").exists()
    maps = tmp_path / "maps"
    code = main(
        [
            "correspond",
            str(prepared),
            "--descriptors",
            "wks",
            "--reference",
            dataset.names[0],
            "--out",
            str(maps),
        ]
    )
    assert code == 0
    stored = np.load(maps / f"{dataset.names[1]}.npz")
    n_target = WorkDir(prepared).load().records[dataset.names[1]].n_vertices
    p2p = stored["p2p_to_reference"]
    assert p2p.shape == (n_target,)
    assert p2p.min() >= 0 and p2p.max() < WorkDir(prepared).records[dataset.names[0]].n_vertices
    # A sensible map covers much of the reference, not one vertex.
    assert len(np.unique(p2p)) > 0.3 * n_target


def test_cli_train_reads_yaml_and_rejects_unknown_keys(prepared, tmp_path, capsys):
    config = tmp_path / "train.yaml"
    config.write_text(
        "epochs: 1\nbatch_shapes: 3\nsteps_per_epoch: 2\nn_soft_samples: 200\n"
        "n_fmap_basis: 20\nn_complex_fmap_basis: 10\n"
        "network:\n  width: 16\n  n_blocks: 1\n  out_channels: 16\n"
    )
    model = tmp_path / "model.pt"
    assert main(["train", str(prepared), "--model", str(model), "--config", str(config)]) == 0
    assert "model:" in capsys.readouterr().out and model.exists()
    bad = tmp_path / "bad.yaml"
    bad.write_text("epochs: 1\nlearning_rate: 0.1\n")
    code = main(["train", str(prepared), "--model", str(model), "--config", str(bad)])
    err = capsys.readouterr().err
    assert code == 2
    assert "learning_rate" in err and "unknown key" in err


def test_cli_mesh_from_labels_on_a_synthetic_volume(tmp_path, capsys):
    nibabel = pytest.importorskip("nibabel")
    grid = np.stack(np.meshgrid(*[np.arange(40)] * 3, indexing="ij"), axis=-1)
    labels = (np.linalg.norm(grid - 19.5, axis=-1) < 12).astype(np.uint8)
    affine = np.diag([0.5, 0.5, 0.5, 1.0])  # NIfTI (RAS) 0.5 mm voxels
    nibabel.save(nibabel.Nifti1Image(labels, affine), tmp_path / "ball.nii.gz")
    out = tmp_path / "ball.ply"
    code = main(
        ["mesh-from-labels", str(tmp_path / "ball.nii.gz"), "--out", str(out), "--vertices", "800"]
    )
    assert code == 0 and "wrote" in capsys.readouterr().out
    mesh = read_mesh(out)
    radius = np.linalg.norm(mesh.vertices - mesh.vertices.mean(axis=0), axis=1)
    assert abs(len(mesh.vertices) - 800) < 80
    assert radius.mean() == pytest.approx(6.0, abs=0.35)  # 12 voxels of 0.5 mm


def test_single_template_landmarks_the_others_not_itself(dataset, prepared, tmp_path):
    templates = tmp_path / "one"
    templates.mkdir()
    only = dataset.names[0]
    shutil.copy(dataset.landmark_dir / f"{only}_Landmarks_GT.fcsv", templates)
    summary = landmark_workdir(prepared, templates, tmp_path / "out", config=FAST_LANDMARKS)
    assert only not in summary.targets
    assert len(summary.targets) == N_SPECIMENS - 1
