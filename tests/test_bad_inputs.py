"""Bad inputs and faults through the command line, as a hostile but realistic user makes them.

Every case runs ``main([...])`` and asserts three things: the exit code (2 for a usage, config
or input error before any work; 1 when some specimens failed and the rest were done; 130 when
interrupted), one message that names the file or key and says the fix, and that nothing else
was lost (the other specimens are still prepared or landmarked, no partial table, no
traceback). Data are small synthetic specimens built once per module.
"""

from __future__ import annotations

import contextlib
import csv
import errno
import io
import logging
import os
import shutil
from dataclasses import dataclass
from pathlib import Path

import numpy as np
import pytest

from morphvq.cli.main import main
from morphvq.geometry.synthetic import write_synthetic_dataset
from morphvq.io.landmarks import read_landmarks, write_fcsv, write_mrk_json
from morphvq.io.meshes import read_mesh
from morphvq.workflow.workdir import WorkDir

FAST_LANDMARKS = "zoomout_to: 60\nzoomout_samples: 500\n"
TINY_TRAINING = """epochs: 1
batch_shapes: 2
steps_per_epoch: 2
n_soft_samples: 200
n_fmap_basis: 20
n_complex_fmap_basis: 10
network: {width: 16, n_blocks: 1, out_channels: 16, n_diffusion_basis: 32}
"""


@dataclass
class Result:
    code: int
    out: str
    err: str  # stderr and the package's log lines (warnings and errors)


class _Lines(logging.Handler):
    def __init__(self) -> None:
        super().__init__(logging.WARNING)
        self.lines: list[str] = []

    def emit(self, record: logging.LogRecord) -> None:
        self.lines.append(f"{record.levelname} {record.getMessage()}")


def cli(*argv: object) -> Result:
    """Run the CLI quietly; the output streams are captured here so module fixtures can use it."""
    out, err, handler = io.StringIO(), io.StringIO(), _Lines()
    logger = logging.getLogger("morphvq")
    logger.addHandler(handler)
    try:
        with contextlib.redirect_stdout(out), contextlib.redirect_stderr(err):
            code = main(["-q", *map(str, argv)])
    finally:
        logger.removeHandler(handler)
    result = Result(code, out.getvalue(), err.getvalue() + "\n".join(handler.lines))
    assert "Traceback" not in result.err
    return result


def error_line(result: Result) -> str:
    """The one ``error:`` line a failed command prints."""
    lines = [line for line in result.err.splitlines() if ": error: " in line]
    assert len(lines) == 1, result.err
    return lines[0]


# -- shared data --------------------------------------------------------------------------


@pytest.fixture(scope="module")
def root(tmp_path_factory) -> Path:
    return tmp_path_factory.mktemp("bad_inputs")


@pytest.fixture(scope="module")
def data(root):
    return write_synthetic_dataset(root / "data", 4, n_vertices=600, random_state=5)


@pytest.fixture(scope="module")
def fast(root) -> Path:
    path = root / "fast.yaml"
    path.write_text(FAST_LANDMARKS)
    return path


@pytest.fixture(scope="module")
def work(root, data) -> Path:
    result = cli("prepare", data.mesh_dir, "--work", root / "work", "--jobs", 1)
    assert result.code == 0, result.err
    return root / "work"


@pytest.fixture(scope="module")
def truth(data) -> dict:
    return {
        name: read_landmarks(data.landmark_dir / f"{name}_Landmarks_GT.fcsv", name=name)
        for name in data.names
    }


@pytest.fixture(scope="module")
def model(root, work) -> Path:
    config = root / "tiny_train.yaml"
    config.write_text(TINY_TRAINING)
    path = root / "model.pt"
    assert cli("train", work, "--model", path, "--config", config).code == 0
    return path


def templates(folder: Path, truth: dict, n: int = 3) -> Path:
    """A template folder with the first ``n`` specimens' ground truth as .fcsv files."""
    folder.mkdir(parents=True)
    for name in sorted(truth)[:n]:
        write_fcsv(folder / f"{name}.fcsv", truth[name])
    return folder


def landmark(work, template_dir, out, fast, *extra):
    return cli(
        "landmark", work, "--descriptors", "wks", "--templates", template_dir, "--out", out,
        "--jobs", 1, "--config", fast, *extra,
    )  # fmt: skip


# -- meshes: one prepare over a folder of bad files next to good ones ---------------------


def _ascii_ply(vertices, faces, declared_faces=None) -> str:
    n_faces = len(faces) if declared_faces is None else declared_faces
    header = (
        f"ply\nformat ascii 1.0\nelement vertex {len(vertices)}\nproperty double x\n"
        f"property double y\nproperty double z\nelement face {n_faces}\n"
        "property list uchar int vertex_indices\nend_header\n"
    )
    body = "".join(f"{x!r} {y!r} {z!r}\n" for x, y, z in np.asarray(vertices).tolist())
    return header + body + "".join(f"3 {a} {b} {c}\n" for a, b, c in np.asarray(faces).tolist())


# file name -> words its one FAILED line must hold (besides the file's own path)
FAILING_MESHES = {
    "truncated.ply": "truncated or corrupt",
    "obj_text.ply": "looks like .obj text; rename it to obj_text.obj",
    "more_faces.ply": "more data row(s) than its header declares",
    "fewer_faces.ply": "faces but only",
    "empty.ply": "the file is empty (0 bytes); re-export",
    "cloud.ply": "no faces (a point cloud)",
    "out_of_range.ply": "face indices must lie in [0, 599]",
    "tiny.ply": "needs at least 256",
    "random.stl": "neither valid binary nor UTF-8 text",
    "garbage.obj": "no triangles could be read",
    "with space.ply": "contains a space",
}
# entries that are no mesh file at all: skipped, each with its reason
SKIPPED_ENTRIES = {
    "scan.glb": "not a mesh file (extension not one of .ply",
    "pipe.ply": "not a regular file (a pipe",
    "broken.ply": "a broken symbolic link",
    "loop_a.ply": "a broken symbolic link (or a link loop)",
}


@pytest.fixture(scope="module")
def bad_meshes(root, data):
    folder = root / "bad_meshes"
    folder.mkdir()
    good = data.names[:2]
    for name in good:
        shutil.copy(data.mesh_dir / f"{name}_Model.ply", folder)
    source = data.mesh_dir / f"{data.names[0]}_Model.ply"
    mesh = read_mesh(source)
    vertices, faces = np.array(mesh.vertices), np.array(mesh.faces)
    with_nan = vertices.copy()
    with_nan[7] = np.nan
    (folder / "nan.ply").write_text(_ascii_ply(with_nan, faces))
    raw = source.read_bytes()
    (folder / "truncated.ply").write_bytes(raw[: len(raw) // 2])
    (folder / "obj_text.ply").write_text(
        "".join(f"v {x!r} {y!r} {z!r}\n" for x, y, z in vertices.tolist())
        + "".join(f"f {a + 1} {b + 1} {c + 1}\n" for a, b, c in faces.tolist())
    )
    (folder / "more_faces.ply").write_text(_ascii_ply(vertices, faces, len(faces) - 10))
    (folder / "fewer_faces.ply").write_text(_ascii_ply(vertices, faces, len(faces) + 10))
    (folder / "empty.ply").write_bytes(b"")
    (folder / "cloud.ply").write_text(_ascii_ply(vertices, faces[:0]))
    out_of_range = faces.copy()
    out_of_range[3, 1] = len(vertices) + 50
    (folder / "out_of_range.ply").write_text(_ascii_ply(vertices, out_of_range))
    tetrahedron = np.array([[0, 0, 0], [1, 0, 0], [0, 1, 0], [0, 0, 1.0]])
    (folder / "tiny.ply").write_text(
        _ascii_ply(tetrahedron, [[0, 2, 1], [0, 1, 3], [0, 3, 2], [1, 2, 3]])
    )
    (folder / "random.stl").write_bytes(np.random.default_rng(0).bytes(300))
    (folder / "garbage.obj").write_text("hello\nthis is no mesh\n")
    shutil.copy(source, folder / "with space.ply")
    (folder / "scan.glb").write_bytes(b"glTF\x02\x00\x00\x00")
    os.mkfifo(folder / "pipe.ply")
    os.symlink(folder / "nowhere.ply", folder / "broken.ply")
    os.symlink(folder / "loop_b.ply", folder / "loop_a.ply")
    os.symlink(folder / "loop_a.ply", folder / "loop_b.ply")
    result = cli("prepare", folder, "--work", root / "bad_work", "--jobs", 1)
    with open(root / "bad_work" / "prepare_report.csv", newline="") as handle:
        report = {row["specimen"]: row for row in csv.DictReader(handle)}
    return folder, result, report, WorkDir(root / "bad_work").load(), good


def test_bad_meshes_do_not_stop_the_good_ones(bad_meshes):
    folder, result, report, work, good = bad_meshes
    assert result.code == 1  # done, but some specimens failed
    assert work.specimen_ids() == sorted([*good, "nan"])
    assert f"prepared {len(good) + 1} specimens" in result.out


@pytest.mark.parametrize("name", sorted(FAILING_MESHES))
def test_each_bad_mesh_fails_alone_with_its_reason(bad_meshes, name):
    folder, result, report, work, good = bad_meshes
    specimen = name.rsplit(".", 1)[0]
    lines = [line for line in result.out.splitlines() if f"FAILED {specimen}:" in line]
    assert len(lines) == 1, result.out
    assert str(folder / name) in lines[0] and FAILING_MESHES[name] in lines[0]
    assert report[specimen]["status"] == "failed"
    assert FAILING_MESHES[name] in report[specimen]["error"]


@pytest.mark.parametrize("name", sorted(SKIPPED_ENTRIES))
def test_each_skipped_entry_is_named_with_its_reason(bad_meshes, name):
    folder, result, report, work, good = bad_meshes
    said = [line for line in result.err.splitlines() if f"{folder / name}: skipped" in line]
    assert len(said) == 1 and SKIPPED_ENTRIES[name] in said[0]  # once, not once per listing
    # ... and listed in the report as skipped, with the same reason (not as a specimen)
    assert report[name]["status"] == "skipped" and SKIPPED_ENTRIES[name] in report[name]["error"]


def test_nan_vertices_are_repaired_not_failed(bad_meshes):
    folder, result, report, work, good = bad_meshes
    assert report["nan"]["status"] == "ok"
    assert np.isfinite(work.mesh("nan").vertices).all()


def test_two_meshes_with_one_id_name_both_before_any_work(tmp_path, data):
    folder = tmp_path / "meshes"
    folder.mkdir()
    shutil.copy(data.mesh_dir / f"{data.names[0]}_Model.ply", folder / "a.ply")
    shutil.copy(data.mesh_dir / f"{data.names[0]}_Model.ply", folder / "a_Model.ply")
    result = cli("prepare", folder, "--work", tmp_path / "work", "--jobs", 1)
    line = error_line(result)
    assert result.code == 2 and "a.ply and" in line and "a_Model.ply both map to" in line
    assert "rename one" in line and not (tmp_path / "work" / "manifest.json").exists()


# -- landmarks ----------------------------------------------------------------------------


def test_wrong_landmark_count_among_templates_names_the_file(tmp_path, work, truth, fast):
    folder = templates(tmp_path / "t", truth)
    short = truth["synth_001"]
    write_fcsv(
        folder / "synth_001.fcsv",
        short.with_points(
            short.points[:-1], labels=short.labels[:-1], descriptions=short.descriptions[:-1]
        ),
    )
    result = landmark(work, folder, tmp_path / "out", fast)
    line = error_line(result)
    assert result.code == 2 and f"{folder / 'synth_001.fcsv'} (12)" in line
    assert "most have 13" in line and "add the missing landmarks" in line
    assert not (tmp_path / "out").exists()


def _edit_fcsv_row(path: Path, row: int, column: int, value: str) -> None:
    lines = path.read_text().splitlines()
    fields = lines[row].split(",")
    fields[column] = value
    lines[row] = ",".join(fields)
    path.write_text("\n".join(lines) + "\n")


def test_nan_coordinate_in_fcsv_names_the_line(tmp_path, work, truth, fast):
    folder = templates(tmp_path / "t", truth)
    _edit_fcsv_row(folder / "synth_001.fcsv", 4, 1, "nan")
    result = landmark(work, folder, tmp_path / "out", fast)
    line = error_line(result)
    assert result.code == 2 and f"{folder / 'synth_001.fcsv'} line 5" in line
    assert "never placed" in line and not (tmp_path / "out").exists()


def test_truncated_mrk_json_names_the_file(tmp_path, work, truth, fast):
    folder = templates(tmp_path / "t", truth)
    (folder / "synth_002.fcsv").unlink()
    path = write_mrk_json(folder / "synth_002.mrk.json", truth["synth_002"])
    path.write_text(path.read_text()[:300])
    result = landmark(work, folder, tmp_path / "out", fast)
    line = error_line(result)
    assert result.code == 2 and str(path) in line and "not valid JSON" in line
    assert "truncated or corrupt, save it again" in line and not (tmp_path / "out").exists()


def test_template_in_the_wrong_unit_fails_before_any_work(tmp_path, work, truth, fast):
    folder = templates(tmp_path / "t", truth)
    lm = truth["synth_001"]
    write_fcsv(folder / "synth_001.fcsv", lm.with_points(lm.points * 1000))
    result = landmark(work, folder, tmp_path / "out", fast)
    line = error_line(result)
    assert result.code == 2 and str(folder / "synth_001.fcsv") in line
    assert "another unit" in line and not (tmp_path / "out").exists()


def test_template_that_says_ras_but_is_lps_is_named_the_right_way(tmp_path, work, truth, fast):
    folder = templates(tmp_path / "t", truth)
    path = folder / "synth_001.fcsv"
    path.write_text(path.read_text().replace("CoordinateSystem = LPS", "CoordinateSystem = RAS"))
    result = landmark(work, folder, tmp_path / "out", fast)
    line = error_line(result)
    assert result.code == 2 and str(path) in line
    assert "the file says RAS but is really in LPS; fix its coordinate system" in line


def test_two_template_files_with_one_id_are_both_named(tmp_path, work, truth, fast):
    folder = templates(tmp_path / "t", truth)
    write_mrk_json(folder / "synth_001.mrk.json", truth["synth_001"])
    result = landmark(work, folder, tmp_path / "out", fast)
    line = error_line(result)
    assert result.code == 2 and "synth_001.fcsv and" in line and "synth_001.mrk.json" in line
    assert "both map to specimen id 'synth_001'" in line and not (tmp_path / "out").exists()


def test_templates_without_a_mesh_and_odd_files_are_listed_and_the_rest_is_done(
    tmp_path, work, truth, fast
):
    folder = templates(tmp_path / "t", truth)
    write_fcsv(folder / "ghost_999.fcsv", truth["synth_000"])
    (folder / "notes.txt").write_text("annotated by J.")
    os.mkfifo(folder / "pipe.fcsv")
    out = tmp_path / "out"
    result = landmark(work, folder, out, fast, "--targets", "synth_000", "synth_003")
    assert result.code == 0, result.err
    assert "templates without a prepared mesh (ignored): ghost_999" in result.out
    assert f"{folder / 'ghost_999.fcsv'} has no prepared mesh" in result.err
    assert f"{folder / 'notes.txt'}: skipped, not a landmark file" in result.err
    assert f"{folder / 'pipe.fcsv'}: skipped, not a regular file" in result.err
    assert sorted(p.name for p in (out / "mrk").glob("*.mrk.json")) == [
        "synth_000.mrk.json",
        "synth_003.mrk.json",
    ]
    assert (out / "run.json").exists() and (out / "tables" / "landmarks_morphologika.txt").exists()


def test_templates_that_pair_with_nothing_say_how_ids_are_made(tmp_path, work, truth, fast):
    folder = tmp_path / "t"
    folder.mkdir()
    write_fcsv(folder / "other_specimen.fcsv", truth["synth_000"])
    result = landmark(work, folder, tmp_path / "out", fast)
    line = error_line(result)
    assert result.code == 2 and "no landmark file pairs with a prepared specimen" in line
    assert "--id-pattern" in line


def test_missing_templates_folder(tmp_path, work, fast):
    result = landmark(work, tmp_path / "templtaes", tmp_path / "out", fast)
    line = error_line(result)
    assert result.code == 2 and f"{tmp_path / 'templtaes'}: landmark folder not found" in line


def test_unknown_target_is_named(tmp_path, work, data, fast):
    result = landmark(work, data.landmark_dir, tmp_path / "out", fast, "--targets", "nobody")
    line = error_line(result)
    assert result.code == 2 and "targets not prepared: nobody" in line
    assert not (tmp_path / "out").exists()


# -- models -------------------------------------------------------------------------------


def _with_model(work, data, out, model, fast=None):
    extra = ("--config", fast) if fast else ()
    return cli(
        "landmark", work, "--model", model, "--templates", data.landmark_dir, "--out", out,
        "--jobs", 1, *extra,
    )  # fmt: skip


def test_a_folder_as_model(tmp_path, work, data):
    result = _with_model(work, data, tmp_path / "out", tmp_path)
    line = error_line(result)
    assert result.code == 2 and f"{tmp_path}: --model is a folder; pass the model file" in line
    assert not (tmp_path / "out").exists()


def test_a_random_file_as_model_never_suggests_unsafe_loading(tmp_path, work, data):
    junk = tmp_path / "model.pt"
    junk.write_bytes(np.random.default_rng(1).bytes(2000))
    result = _with_model(work, data, tmp_path / "out", junk)
    line = error_line(result)
    assert result.code == 2 and f"{junk}: not a readable morphvq checkpoint" in line
    assert "weights_only" not in result.err and "morphvq train" in line
    assert not (tmp_path / "out").exists()


@pytest.mark.parametrize("keep", [0.1, 0.5, 0.9])
def test_a_truncated_checkpoint(tmp_path, work, data, model, keep):
    cut = tmp_path / "cut.pt"
    raw = model.read_bytes()
    cut.write_bytes(raw[: int(len(raw) * keep)])
    result = _with_model(work, data, tmp_path / "out", cut)
    line = error_line(result)
    assert result.code == 2 and str(cut) in line and "checkpoint" in line
    assert not (tmp_path / "out").exists()


def test_a_missing_model(tmp_path, work, data):
    result = _with_model(work, data, tmp_path / "out", tmp_path / "nope.pt")
    line = error_line(result)
    assert result.code == 2 and "model file not found; run `morphvq train`" in line


def test_correspond_with_a_bad_model_writes_nothing(tmp_path, work, data):
    junk = tmp_path / "model.pt"
    junk.write_bytes(b"PK\x03\x04 not really a zip")
    out = tmp_path / "maps"
    result = cli(
        "correspond", work, "--model", junk, "--reference", data.names[0], "--out", out,
        "--jobs", 1,
    )  # fmt: skip
    assert result.code == 2 and str(junk) in error_line(result) and not out.exists()


def test_resuming_training_from_a_random_file_is_named(tmp_path, work):
    junk = tmp_path / "model.pt"
    junk.write_bytes(np.random.default_rng(2).bytes(500))
    result = cli("train", work, "--model", junk, "--resume", "--epochs", 1)
    assert result.code == 2 and str(junk) in error_line(result)


def test_a_model_trained_with_other_settings_is_warned_about(root, tmp_path, data, model, fast):
    other = tmp_path / "other.yaml"
    other.write_text("n_basis: 80\nn_complex_basis: 40\nn_wks: 64\n")
    folder = tmp_path / "meshes"
    folder.mkdir()
    for name in data.names[:3]:
        shutil.copy(data.mesh_dir / f"{name}_Model.ply", folder)
    small = tmp_path / "work"
    assert cli("prepare", folder, "--work", small, "--config", other, "--jobs", 1).code == 0
    out = tmp_path / "out"
    result = _with_model(small, data, out, model, fast)
    assert result.code == 0, result.err
    warned = [line for line in result.err.splitlines() if "was trained with" in line]
    assert warned and str(model) in warned[0] and str(small) in warned[0]
    assert len(list((out / "mrk").glob("*.mrk.json"))) == 3


# -- configs ------------------------------------------------------------------------------


@pytest.mark.parametrize(
    "verb, text, words",
    [
        ("landmark", "zoomout_to: [60\n", "not valid YAML (line 2"),
        ("prepare", "n_basiss: 64\n", "unknown key(s) ['n_basiss'] for ShapeSettings"),
        ("landmark", "zoomout_to: '60'\n", "zoomout_to must be an integer, got '60'"),
        ("prepare", "n_basis: abc\n", "n_basis must be an integer, got 'abc'"),
        ("prepare", "n_basis: -5\n", "n_basis must be >= 1, got -5"),
        ("landmark", "zoomout_to: -5\n", "zoomout_to must be >= 0"),
        ("landmark", "- 1\n- 2\n", "expected a mapping for LandmarkConfig"),
        ("train", "epochs: 2.5\n", "epochs must be an integer, got 2.5"),
        ("train", "network: {width: wide}\n", "network: width must be an integer"),
    ],
)
def test_bad_config_files_name_the_file_and_key_before_any_work(
    tmp_path, work, data, verb, text, words
):
    config = tmp_path / "settings.yaml"
    config.write_text(text)
    out = tmp_path / "out"
    args = {
        "prepare": ("prepare", data.mesh_dir, "--work", out, "--jobs", 1),
        "train": ("train", work, "--model", out / "model.pt"),
        "landmark": (
            "landmark", work, "--descriptors", "wks", "--templates", data.landmark_dir,
            "--out", out, "--jobs", 1,
        ),
    }[verb]  # fmt: skip
    result = cli(*args, "--config", config)
    line = error_line(result)
    assert result.code == 2 and str(config) in line and words in line
    assert not out.exists()


def test_a_missing_config_file(tmp_path, work):
    result = cli("train", work, "--model", tmp_path / "m.pt", "--config", tmp_path / "nope.yaml")
    line = error_line(result)
    assert result.code == 2 and f"{tmp_path / 'nope.yaml'}: cannot read config" in line


@pytest.mark.parametrize(
    "argv, words",
    [
        (("prepare", "MESHES", "--work", "OUT", "--vertices", "-5"), "must be 0 or more, got -5"),
        (("train", "WORK", "--model", "OUT/m.pt", "--epochs", "0"), "must be 1 or more, got 0"),
        (("train", "WORK", "--model", "OUT/m.pt", "--epochs", "2.5"), "invalid"),
        (("run", "MESHES", "--templates", "T", "--out", "OUT", "--epochs", "-1"), "1 or more"),
    ],
)
def test_bad_numbers_on_the_command_line_are_usage_errors(tmp_path, work, data, argv, words):
    names = {"MESHES": data.mesh_dir, "WORK": work, "T": data.landmark_dir, "OUT": tmp_path / "o"}
    argv = [str(names.get(a, a)).replace("OUT", str(tmp_path / "o")) for a in argv]
    err = io.StringIO()
    with contextlib.redirect_stderr(err), pytest.raises(SystemExit) as caught:
        main(argv)
    assert caught.value.code == 2 and words in err.getvalue()
    assert "Traceback" not in err.getvalue() and not (tmp_path / "o").exists()


# -- paths --------------------------------------------------------------------------------


def test_out_that_is_a_file_is_refused_and_kept(tmp_path, work, data, fast):
    blocker = tmp_path / "results.csv"
    blocker.write_text("precious\n")
    result = landmark(work, data.landmark_dir, blocker, fast)
    line = error_line(result)
    assert result.code == 2 and f"{blocker} is a file; choose another path" in line
    assert blocker.read_text() == "precious\n"


def test_out_below_a_file_is_refused(tmp_path, work, data, fast):
    blocker = tmp_path / "results.csv"
    blocker.write_text("x")
    result = landmark(work, data.landmark_dir, blocker / "sub", fast)
    assert result.code == 2 and f"{blocker} is a file" in error_line(result)


def test_read_only_work_folder_fails_before_any_mesh_is_read(tmp_path, data, monkeypatch):
    import tempfile

    work = tmp_path / "work"
    real = tempfile.mkstemp

    def denied(*args, dir=None, **kwargs):  # what a read-only folder (even as root) answers
        if dir is not None and Path(dir) == work:
            raise PermissionError(errno.EACCES, "Permission denied")
        return real(*args, dir=dir, **kwargs)

    monkeypatch.setattr(tempfile, "mkstemp", denied)
    result = cli("prepare", data.mesh_dir, "--work", work, "--jobs", 1)
    line = error_line(result)
    assert result.code == 2 and f"{work}: the work folder (--work) is not writable" in line
    assert "Permission denied" in line and not (work / "manifest.json").exists()


def test_missing_mesh_folder(tmp_path):
    result = cli("prepare", tmp_path / "mehses", "--work", tmp_path / "w", "--jobs", 1)
    line = error_line(result)
    assert result.code == 2 and f"{tmp_path / 'mehses'}: mesh folder not found" in line
    assert not (tmp_path / "w").exists()


def test_mesh_folder_without_meshes(tmp_path, data):
    result = cli("prepare", data.landmark_dir, "--work", tmp_path / "w", "--jobs", 1)
    assert result.code == 2 and "no mesh files found" in error_line(result)


def test_missing_work_folder_says_run_prepare(tmp_path):
    result = cli("train", tmp_path / "nowork", "--model", tmp_path / "m.pt")
    line = error_line(result)
    assert result.code == 2 and "not a prepared work directory" in line
    assert "morphvq prepare" in line


def test_truncated_manifest_says_how_to_recover(tmp_path, work):
    copy = tmp_path / "work"
    shutil.copytree(work, copy)
    manifest = copy / "manifest.json"
    manifest.write_text(manifest.read_text()[:20])
    result = cli("train", copy, "--model", tmp_path / "m.pt")
    line = error_line(result)
    assert result.code == 2 and str(manifest) in line and "morphvq prepare" in line


@pytest.mark.parametrize("typo", ["--templates", "--truth", "--compare"])
def test_run_checks_its_folders_before_prepare(tmp_path, data, typo):
    folders = {"--templates": data.landmark_dir, "--truth": None, "--compare": None}
    folders[typo] = tmp_path / "landmraks"
    extra = [item for key, value in folders.items() if value for item in (key, value)]
    out = tmp_path / "out"
    result = cli("run", data.mesh_dir, "--out", out, "--jobs", 1, *extra)
    line = error_line(result)
    assert result.code == 2 and f"{tmp_path / 'landmraks'}: the {typo} folder" in line
    assert not (out / "work").exists()


def test_run_with_an_empty_templates_folder_fails_before_prepare(tmp_path, data):
    empty = tmp_path / "templates"
    empty.mkdir()
    result = cli("run", data.mesh_dir, "--templates", empty, "--out", tmp_path / "o", "--jobs", 1)
    assert result.code == 2 and "no landmark files" in error_line(result)
    assert not (tmp_path / "o" / "work").exists()


def test_evaluate_without_predictions(tmp_path, data):
    result = cli(
        "evaluate", tmp_path / "nothing", "--truth", data.landmark_dir, "--report", tmp_path / "r"
    )
    assert result.code == 2 and "landmark folder not found" in error_line(result)


# -- faults -------------------------------------------------------------------------------


def _disk_full_on(monkeypatch, name: str, calls: list) -> None:
    """``os.replace`` onto a file called ``name`` fails as on a full disk (ENOSPC)."""
    real = os.replace

    def replace(src, dst, *args, **kwargs):
        if Path(dst).name == name:
            calls.append(dst)
            raise OSError(errno.ENOSPC, "No space left on device")
        return real(src, dst, *args, **kwargs)

    monkeypatch.setattr(os, "replace", replace)


def test_disk_full_in_landmark_leaves_no_partial_table_and_resumes(
    tmp_path, work, data, fast, monkeypatch
):
    out = tmp_path / "out"
    calls: list = []
    _disk_full_on(monkeypatch, "landmarks.tps", calls)
    result = landmark(work, data.landmark_dir, out, fast)
    line = error_line(result)
    assert result.code == 2 and calls
    tps = out / "tables" / "landmarks.tps"
    assert f"{tps}: the disk is full" in line and "re-run the same" in line
    assert not tps.exists() and not (out / "run.json").exists()
    assert not list(tps.parent.glob(".landmarks.tps.*"))  # no temporary left behind
    monkeypatch.undo()
    again = landmark(work, data.landmark_dir, out, fast)
    assert again.code == 0 and "reused from a previous run" in again.out
    assert (out / "run.json").exists() and len(list((out / "fcsv").glob("*.fcsv"))) == len(
        data.names
    )


def test_disk_full_in_prepare_names_the_file_and_resumes(tmp_path, data, monkeypatch):
    work = tmp_path / "work"
    calls: list = []
    _disk_full_on(monkeypatch, f"{data.names[2]}.ply", calls)
    result = cli("prepare", data.mesh_dir, "--work", work, "--jobs", 1)
    line = error_line(result)
    assert result.code == 2 and calls and "the disk is full" in line
    assert str(work / "meshes" / f"{data.names[2]}.ply") in line
    monkeypatch.undo()
    again = cli("prepare", data.mesh_dir, "--work", work, "--jobs", 1)
    assert again.code == 0 and "(2 reused)" in again.out
    assert WorkDir(work).load().specimen_ids() == sorted(data.names)


def test_a_second_run_into_a_locked_out_is_refused(tmp_path, work, data, fast):
    from morphvq.atomic import folder_lock

    out = tmp_path / "out"
    with folder_lock(out, "output folder (--out)"):
        result = landmark(work, data.landmark_dir, out, fast)
    line = error_line(result)
    assert result.code == 2 and f"in use by morphvq pid {os.getpid()}" in line
    assert "choose another folder" in line
    assert [p.name for p in out.iterdir()] == [".morphvq.lock"]


def test_interrupted_landmark_exits_130_without_a_summary(tmp_path, work, data, fast, monkeypatch):
    from morphvq.workflow import landmark as landmark_module

    def interrupted(job, specimen):
        raise KeyboardInterrupt

    monkeypatch.setattr(landmark_module, "landmark_target", interrupted)
    out = tmp_path / "out"
    result = landmark(work, data.landmark_dir, out, fast)
    assert result.code == 130 and "re-run the same command to resume" in result.err
    assert not (out / "run.json").exists() and not (out / "tables" / "landmarks.csv").exists()


def test_specimen_id_with_spaces_in_an_old_work_folder_is_refused_before_any_work(
    tmp_path, work, data, fast
):
    copy = tmp_path / "work"
    shutil.copytree(work, copy)
    records = copy / "specimens"
    old = next(records.glob(f"{data.names[3]}*"))
    text = old.read_text().replace(f'"{data.names[3]}"', '"synth 003"')
    old.unlink()
    (records / old.name.replace(data.names[3], "synth 003")).write_text(text)
    result = landmark(copy, data.landmark_dir, tmp_path / "out", fast)
    line = error_line(result)
    assert result.code == 2 and "['synth 003'] contain a space" in line
    assert "rename their mesh files" in line and not (tmp_path / "out").exists()


def test_run_with_too_few_specimens_to_train_fails_before_prepare(tmp_path, data):
    import shutil

    meshes = tmp_path / "meshes"
    meshes.mkdir()
    for path in sorted(data.mesh_dir.iterdir())[:2]:
        shutil.copy(path, meshes / path.name)
    out = tmp_path / "o"
    result = cli("run", meshes, "--templates", data.landmark_dir, "--out", out, "--jobs", 1)
    line = error_line(result)
    assert result.code == 2 and "training needs at least 4" in line and "--descriptors wks" in line
    assert not (out / "work").exists()
